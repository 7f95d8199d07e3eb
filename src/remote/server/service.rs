//! The gRPC service: each `Process` stream a session on its own task, behind the bearer-token
//! check, served on a listener.

use super::config::{ServeConfig, MAX_MESSAGE_BYTES};
use super::session::Session;
#[cfg(test)]
use super::world::lock;
use super::world::Worlds;
use crate::remote::proto::environment_server::{Environment, EnvironmentServer};
use crate::remote::proto::*;
use std::sync::Arc;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

/// The gRPC service.
pub struct Service {
    worlds: Arc<Worlds>,
    cfg: Arc<ServeConfig>,
}

impl Service {
    pub fn new(cfg: ServeConfig) -> Self {
        Service {
            worlds: Arc::default(),
            cfg: Arc::new(cfg),
        }
    }

    /// Worlds alive now (for tests: a vanished client's worlds are gone).
    #[cfg(test)]
    fn world_count(&self) -> usize {
        lock(&self.worlds.map).len()
    }
}

#[tonic::async_trait]
impl Environment for Service {
    type ProcessStream = ReceiverStream<Result<EnvironmentResponse, Status>>;

    async fn process(
        &self,
        request: Request<tonic::Streaming<EnvironmentRequest>>,
    ) -> Result<Response<Self::ProcessStream>, Status> {
        let mut inbound = request.into_inner();
        let (tx, rx) = mpsc::channel(64);
        let mut session = Session {
            worlds: self.worlds.clone(),
            cfg: self.cfg.clone(),
            joined: None,
            created: vec![],
        };
        tokio::spawn(async move {
            loop {
                match inbound.message().await {
                    Ok(Some(req)) => {
                        let resp = session.handle(req);
                        if tx.send(Ok(resp)).await.is_err() {
                            break;
                        }
                    }
                    Ok(None) => break,
                    // Undecodable or oversized: end this stream with the status; the session
                    // (dropped here) frees its worlds, and other streams go on.
                    Err(status) => {
                        let _ = tx.send(Err(status)).await;
                        break;
                    }
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}

/// The bearer-token check, applied to every stream before it reaches the service.
fn check_token(token: Option<Arc<str>>) -> impl tonic::service::Interceptor + Clone {
    move |req: Request<()>| -> Result<Request<()>, Status> {
        let Some(token) = &token else {
            return Ok(req);
        };
        let given = req
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        // Constant-time in the token's content: compare every byte.
        let ok = given.is_some_and(|g| {
            g.len() == token.len()
                && g.bytes()
                    .zip(token.bytes())
                    .fold(0u8, |acc, (a, b)| acc | (a ^ b))
                    == 0
        });
        if ok {
            Ok(req)
        } else {
            Err(Status::unauthenticated(
                "missing or wrong bearer token (metadata `authorization: Bearer <token>`)",
            ))
        }
    }
}

/// Serves on `listener` until `shutdown` completes.
pub async fn serve(
    listener: tokio::net::TcpListener,
    cfg: ServeConfig,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), tonic::transport::Error> {
    use tokio_stream::StreamExt;
    let token: Option<Arc<str>> = cfg.token.as_deref().map(Arc::from);
    let service =
        EnvironmentServer::new(Service::new(cfg)).max_decoding_message_size(MAX_MESSAGE_BYTES);
    let service = tonic::service::interceptor::InterceptedService::new(service, check_token(token));
    // Lock-step request/response: Nagle's algorithm would hold each small frame back.
    let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener).map(|s| {
        s.inspect(|s| {
            let _ = s.set_nodelay(true);
        })
    });
    tonic::transport::Server::builder()
        .add_service(service)
        .serve_with_incoming_shutdown(incoming, shutdown)
        .await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::params::EnvParams;
    use crate::env::perturb::Perturbations;
    use crate::remote::proto::environment_request::Payload as Req;
    use crate::remote::proto::environment_response::Payload as Resp;
    use crate::remote::tensors;
    use std::collections::HashMap;

    fn service() -> Service {
        Service::new(ServeConfig {
            env: "pendulum-v1".into(),
            physics: EnvParams::new(),
            perturb: Perturbations::default(),
            difficulty: 0.1,
            token: None,
        })
    }

    fn session(s: &Service) -> Session {
        Session {
            worlds: s.worlds.clone(),
            cfg: s.cfg.clone(),
            joined: None,
            created: vec![],
        }
    }

    fn send(s: &mut Session, p: Req) -> Resp {
        s.handle(EnvironmentRequest { payload: Some(p) })
            .payload
            .unwrap()
    }

    fn error(r: &Resp) -> Option<&str> {
        match r {
            Resp::Error(e) => Some(&e.message),
            _ => None,
        }
    }

    #[test]
    fn a_dropped_session_frees_its_worlds_and_bad_settings_are_named() {
        let svc = service();
        let mut s = session(&svc);
        let r = send(
            &mut s,
            Req::CreateWorld(CreateWorldRequest {
                settings: HashMap::from([("gravity".into(), tensors::scalar(9.8))]),
            }),
        );
        assert!(error(&r).unwrap().contains("gravity"), "{r:?}");
        let r = send(
            &mut s,
            Req::CreateWorld(CreateWorldRequest {
                settings: HashMap::from([("m".into(), tensors::scalar(-1.0))]),
            }),
        );
        assert!(error(&r).unwrap().contains("`m`"), "{r:?}");
        let r = send(
            &mut s,
            Req::CreateWorld(CreateWorldRequest {
                settings: HashMap::from([
                    ("m".into(), tensors::scalar(1.5)),
                    ("impact".into(), tensors::string("6@10:5")),
                    ("seed".into(), tensors::scalar_u64(3)),
                ]),
            }),
        );
        assert!(error(&r).is_none(), "{r:?}");
        assert_eq!(svc.world_count(), 1);
        drop(s);
        assert_eq!(svc.world_count(), 0);
    }
}
