//! [`ServerHandle`]: a server on its own thread and runtime, for tests, benchmarks and
//! embedding.

use super::config::ServeConfig;
use super::service::serve;
use std::net::SocketAddr;

/// A server on its own thread and runtime, stopped (connections dropped at once, like a killed
/// process) when the handle is dropped. For tests, benchmarks and embedding.
pub struct ServerHandle(crate::background::Background);

impl ServerHandle {
    /// Binds `addr` (port 0 picks a free port) and starts serving.
    pub fn start(cfg: ServeConfig, addr: SocketAddr) -> anyhow::Result<ServerHandle> {
        cfg.validate()?;
        let handle = crate::background::Background::start(
            addr,
            "ara3c-serve",
            |listener, stopped| async move {
                tokio::select! {
                    _ = serve(listener, cfg, std::future::pending()) => {}
                    _ = stopped => {}
                }
            },
        )?;
        Ok(ServerHandle(handle))
    }

    pub fn addr(&self) -> SocketAddr {
        self.0.addr()
    }

    /// The `dm-env-rpc://` URL of this server, with `query` (may be empty) appended.
    pub fn url(&self, query: &str) -> String {
        self.0.url(crate::remote::SCHEME, query)
    }
}
