//! Serving the twin on a listener: the accept loop that starts the rig task and one task per
//! connection.

use super::config::TwinConfig;
use super::connection::connection;
use super::rig_task::{run_rig, Event, Out, Rig};
use anyhow::Result;
use std::sync::Arc;
use tokio::net::TcpListener;
use tokio::sync::{broadcast, mpsc};

/// Serves the twin on `listener` until `shutdown` completes.
pub async fn serve(
    listener: TcpListener,
    cfg: TwinConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<()> {
    let (out, _) = broadcast::channel::<Out>(4096);
    let contract = Arc::new(cfg.contract.clone());
    let rig = Rig::new(cfg, out.clone())?;
    let (events, rx) = mpsc::channel::<Event>(1024);
    let rig_task = tokio::spawn(run_rig(rig, rx));
    tokio::pin!(shutdown);
    let mut next = 0u64;
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            a = listener.accept() => {
                let Ok((stream, _)) = a else { continue };
                next += 1;
                tokio::spawn(connection(stream, next, contract.clone(), events.clone(), out.subscribe()));
            }
        }
    }
    rig_task.abort();
    Ok(())
}
