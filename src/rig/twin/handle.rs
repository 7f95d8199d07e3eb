//! [`TwinHandle`]: a twin on its own thread and runtime, for tests, benchmarks and embedding.

use super::config::TwinConfig;
use super::serve::serve;
use anyhow::Result;
use std::net::SocketAddr;

/// A twin on its own thread and runtime; dropping the handle kills it (connections dropped at
/// once, like a killed process). For tests, benchmarks and embedding.
pub struct TwinHandle(crate::background::Background);

impl TwinHandle {
    /// Binds `addr` (port 0 picks a free one) and starts the twin.
    pub fn start(cfg: TwinConfig, addr: SocketAddr) -> Result<TwinHandle> {
        cfg.validate()?;
        let handle = crate::background::Background::start(
            addr,
            "ara3c-rig-twin",
            |listener, stopped| async move {
                let _ = serve(listener, cfg, async {
                    let _ = stopped.await;
                })
                .await;
            },
        )?;
        Ok(TwinHandle(handle))
    }

    pub fn addr(&self) -> SocketAddr {
        self.0.addr()
    }

    /// The `rig://ws://` URL of this twin, with `query` (may be empty) appended.
    pub fn url(&self, query: &str) -> String {
        self.0.url(&format!("{}ws://", crate::rig::SCHEME), query)
    }
}
