//! One connection to the twin: every rosbridge frame checked and handed to the rig task as an
//! event; the rig's output the client subscribed to sent back to it.

use super::rig_task::{Event, Out};
use super::safety::{ADVERSARY, PROTAGONIST};
use crate::rig::protocol::{self, Incoming};
use crate::rig::Contract;
use futures_util::{SinkExt, StreamExt};
use std::collections::HashSet;
use std::sync::Arc;
use tokio::sync::{broadcast, mpsc};
use tokio_tungstenite::tungstenite::Message;

/// One client: checks every message, forwards the rig's output it subscribed to.
pub(super) async fn connection(
    stream: tokio::net::TcpStream,
    conn: u64,
    contract: Arc<Contract>,
    events: mpsc::Sender<Event>,
    mut out: broadcast::Receiver<Out>,
) {
    let _ = stream.set_nodelay(true);
    let Ok(ws) = tokio_tungstenite::accept_async(stream).await else {
        return;
    };
    let (mut sink, mut stream) = ws.split();
    let mut subs: HashSet<String> = HashSet::new();
    loop {
        tokio::select! {
            m = stream.next() => {
                let text = match m {
                    Some(Ok(Message::Text(t))) => t.to_string(),
                    Some(Ok(Message::Binary(_))) => {
                        let e = protocol::status("error", "binary frames (CBOR) are not supported: send JSON text", &None);
                        if sink.send(Message::text(e)).await.is_err() { return; }
                        continue;
                    }
                    Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return,
                    Some(Ok(_)) => continue,
                };
                let replies = handle_frame(&text, conn, &contract, &events, &mut subs).await;
                for r in replies {
                    if sink.send(Message::text(r)).await.is_err() { return; }
                }
            }
            o = out.recv() => match o {
                Ok(o) => {
                    let mine = match (&o.to, &o.topic) {
                        (Some(to), _) => *to == conn,
                        (None, Some(t)) => subs.contains(&**t),
                        (None, None) => false,
                    };
                    if mine && sink.send(Message::text(o.text.to_string())).await.is_err() {
                        return;
                    }
                }
                // A client too slow for the rig's stream misses old messages, not new ones.
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => return,
            },
        }
    }
}

/// Checks one frame; forwards its event to the rig; returns direct replies (errors).
async fn handle_frame(
    text: &str,
    conn: u64,
    c: &Contract,
    events: &mpsc::Sender<Event>,
    subs: &mut HashSet<String>,
) -> Vec<String> {
    let env = match protocol::parse(text) {
        Ok(e) => e,
        Err(why) => return vec![protocol::status("error", &why, &None)],
    };
    let id = env.id;
    let body = match env.body {
        Ok(b) => b,
        Err(why) => return vec![protocol::status("error", &why, &id)],
    };
    let err = |why: String| vec![protocol::status("error", &why, &id)];
    let motor = |topic: &str| {
        if topic == c.protagonist_topic {
            Some(PROTAGONIST)
        } else if topic == c.adversary_topic {
            Some(ADVERSARY)
        } else {
            None
        }
    };
    let send = |e: Event| async move { events.send(e).await.is_ok() };
    match body {
        Incoming::Advertise { topic, kind } => {
            let want = if motor(&topic).is_some() {
                &c.current_type
            } else if topic == c.estop_topic {
                &c.estop_type
            } else {
                return err(format!(
                    "this rig takes {} and {} ({}) and {} ({}), not `{topic}`",
                    c.protagonist_topic,
                    c.adversary_topic,
                    c.current_type,
                    c.estop_topic,
                    c.estop_type
                ));
            };
            if kind != *want {
                return err(format!("`{topic}` has type {want}, not {kind}"));
            }
            vec![]
        }
        Incoming::Publish { topic, msg } => {
            if let Some(m) = motor(&topic) {
                match protocol::float64_data(&msg) {
                    Ok(ma) => {
                        send(Event::Command {
                            motor: m,
                            ma,
                            conn,
                            id,
                        })
                        .await;
                        vec![]
                    }
                    Err(why) => err(format!("command on {topic} rejected, not applied: {why}")),
                }
            } else if topic == c.estop_topic {
                match protocol::bool_data(&msg) {
                    Ok(true) => {
                        send(Event::EStop).await;
                        vec![]
                    }
                    Ok(false) => vec![protocol::status(
                        "info",
                        &format!(
                            "{topic}: false does nothing; clear a stop with {}",
                            c.clear_estop_service
                        ),
                        &id,
                    )],
                    Err(why) => err(format!("{topic}: {why}")),
                }
            } else {
                err(format!("this rig takes no messages on `{topic}`"))
            }
        }
        Incoming::Subscribe { topic, kind } => {
            let want = if topic == c.joint_state_topic {
                &c.joint_state_type
            } else if topic == c.status_topic {
                &c.status_type
            } else {
                return err(format!(
                    "this rig publishes {} and {}, not `{topic}`",
                    c.joint_state_topic, c.status_topic
                ));
            };
            if let Some(k) = kind.filter(|k| !k.is_empty() && k != want) {
                return err(format!("`{topic}` has type {want}, not {k}"));
            }
            let status = topic == c.status_topic;
            subs.insert(topic);
            if status {
                // Latched, as a ROS status topic would be: the new subscriber hears it now.
                send(Event::StatusTo(conn)).await;
            }
            vec![]
        }
        Incoming::Unsubscribe { topic } => {
            subs.remove(&topic);
            vec![]
        }
        Incoming::CallService { service } => {
            if service == c.reset_service || service == c.clear_estop_service {
                send(Event::Call { service, conn, id }).await;
                vec![]
            } else {
                let why = format!(
                    "this rig serves {} and {} ({}), not `{service}`",
                    c.reset_service, c.clear_estop_service, c.trigger_type
                );
                vec![
                    protocol::service_failure(&service, &why, &id),
                    protocol::status("error", &why, &id),
                ]
            }
        }
        Incoming::Unadvertise | Incoming::Ignored => vec![],
    }
}
