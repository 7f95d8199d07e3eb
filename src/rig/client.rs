//! [`RigEnv`]: an [`Env`] that drives a rig (or its twin) through rosbridge.
//!
//! A rig measures; it does not know about learning. So the trainer side computes what an `Env`
//! returns from what the rig reports, with the model the URL names (`env=`, a registered
//! environment): the observation is the model's for the measured state
//! (`set_state(measured)`), and the reward is the model's for the transition — the model set
//! to the previous measured state and stepped with the currents the rig *reports it applied*
//! (after its clamp, watchdog and stops), so the reward is about what happened, not about
//! what was asked. Against a twin serving the same model in lock-step this is the local
//! environment (to rounding in the mA conversion; `tests/rig.rs`).
//!
//! Episodes are the trainer's: the time limit is counted here; a rig that reports `overspeed`
//! (or `cooling`) ends the episode (truncated: the state is not terminal in the task),
//! `terminated` ends it as terminal; a reset refused because the rig is `cooling` (a motor's
//! thermal budget is spent) is waited through — the status says how long — and tried again, and a latched emergency stop is an [`EnvError::Connection`] (training must not
//! go on; the run stops with its checkpoint after the worker's retries). `reset(seed)` ignores
//! the seed: the rig starts at rest at the bottom.
//!
//! Why a runtime per environment: as for the dm_env_rpc client, the `Env` trait is synchronous
//! and each worker owns its environment, so each `RigEnv` owns one WebSocket and a
//! current-thread tokio runtime that runs only inside its calls.
//!
//! Failures: a connection that drops, or a rig that does not answer within `timeout_ms`, makes
//! `step`/`reset` return [`EnvError::Connection`]; the next `reset` reconnects.

use super::protocol::{self, Reading, RigState};
use super::{Contract, RigUrl, MAX_CURRENT_MA};
use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::Step;
use crate::env::{check_action, check_difficulty, check_step, registry, Env, EnvError, EnvSpec};
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::time::Duration;
use tokio::time::Instant;
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Connection attempts per (re)connect; the waits between them double from 100 ms.
pub const CONNECT_ATTEMPTS: u32 = 4;

/// What a read from the rig produced (status updates are absorbed on the way).
enum Got {
    Joint(Reading),
    /// The rig's status changed (already absorbed into the link).
    Status,
    Response {
        id: Option<Value>,
        success: bool,
        message: String,
    },
}

/// One open rosbridge connection and the rig's last reported status.
struct Link {
    ws: Ws,
    state: RigState,
    message: String,
    hardware_id: Option<String>,
    /// While the rig cools down: the seconds left when its status said so.
    cooldown_left: Option<f64>,
    /// Cool-downs this connection has seen begin, and their announced seconds.
    pauses: u64,
    paused_s: f64,
}

impl Link {
    async fn send(&mut self, v: Value) -> Result<(), String> {
        self.ws
            .send(Message::text(v.to_string()))
            .await
            .map_err(|e| format!("cannot send to the rig: {}", super::one_line(e)))
    }

    /// Reads one message, or `None` if `deadline` passes first (`None`: only what has
    /// already arrived, without waiting: a timer at "now" would cost a tick of tokio's 1 ms
    /// timer wheel per call).
    async fn read(
        &mut self,
        c: &Contract,
        deadline: Option<Instant>,
    ) -> Result<Option<Got>, String> {
        use futures_util::FutureExt;
        loop {
            let m = match deadline {
                Some(d) => match tokio::time::timeout_at(d, self.ws.next()).await {
                    Err(_) => return Ok(None),
                    Ok(m) => m,
                },
                // `next` is cancel-safe: dropping it unpolled-to-completion loses nothing.
                None => match self.ws.next().now_or_never() {
                    None => return Ok(None),
                    Some(m) => m,
                },
            };
            let text = match m {
                Some(Ok(Message::Text(t))) => t,
                Some(Ok(Message::Close(_))) | None => {
                    return Err("the rig closed the connection".into())
                }
                Some(Err(e)) => return Err(format!("connection lost: {}", super::one_line(e))),
                Some(Ok(_)) => continue,
            };
            let v: Value = serde_json::from_str(&text)
                .map_err(|e| format!("the rig sent non-JSON: {}", super::one_line(e)))?;
            let op = v.get("op").and_then(Value::as_str).unwrap_or("");
            match op {
                "publish" => {
                    let topic = v.get("topic").and_then(Value::as_str).unwrap_or("");
                    let msg = v.get("msg").unwrap_or(&Value::Null);
                    if topic == c.joint_state_topic {
                        return protocol::read_joint_state(c, msg).map(|r| Some(Got::Joint(r)));
                    }
                    if topic == c.status_topic {
                        let (state, message, hw) = protocol::read_diagnostic(msg)?;
                        self.cooldown_left = (state == RigState::Cooling).then(|| {
                            protocol::diagnostic_value(msg, "cooldown_remaining_s")
                                .and_then(|v| v.parse::<f64>().ok())
                                .filter(|v| v.is_finite() && *v >= 0.0)
                                .unwrap_or(0.0)
                        });
                        if state == RigState::Cooling && self.state != RigState::Cooling {
                            self.pauses += 1;
                            self.paused_s += self.cooldown_left.unwrap_or(0.0);
                        }
                        self.state = state;
                        self.message = message;
                        self.hardware_id = Some(hw);
                        return Ok(Some(Got::Status));
                    }
                }
                // Warnings (a clamped command) and info are the rig's to log, not failures.
                "status" if v.get("level").and_then(Value::as_str) == Some("error") => {
                    let msg = v.get("msg").and_then(Value::as_str).unwrap_or("?");
                    return Err(format!("the rig refused a message: {msg}"));
                }
                "service_response" => {
                    let values = v.get("values");
                    let result = v.get("result").and_then(Value::as_bool).unwrap_or(false);
                    let success = result
                        && values
                            .and_then(|x| x.get("success"))
                            .and_then(Value::as_bool)
                            .unwrap_or(false);
                    let message = values
                        .and_then(|x| x.get("message").or(Some(x)))
                        .map(|m| m.as_str().map_or(m.to_string(), String::from))
                        .unwrap_or_default();
                    return Ok(Some(Got::Response {
                        id: v.get("id").cloned(),
                        success,
                        message,
                    }));
                }
                _ => {}
            }
        }
    }

    /// Reads what is already waiting (status updates, stale joint states) without blocking.
    async fn drain(&mut self, c: &Contract) -> Result<(), String> {
        while self.read(c, None).await?.is_some() {}
        Ok(())
    }
}

/// A rig reached through rosbridge (see the module docs).
pub struct RigEnv {
    url: RigUrl,
    contract: Contract,
    rt: tokio::runtime::Runtime,
    link: Option<Link>,
    spec: EnvSpec,
    /// The model that turns measurements into observations and rewards.
    model: Box<dyn Env>,
    /// Model torque per mA.
    scale: f64,
    /// The adversary's bound at difficulty 1 (the full motor).
    adversary_max: f64,
    theta_i: usize,
    thetadot_i: usize,
    external: f64,
    started: bool,
    done: bool,
    steps: usize,
    calls: u64,
    /// Thermal cool-downs waited through (or, in lock-step, passed in simulated time) and their
    /// announced seconds, over every connection.
    pauses: u64,
    paused_s: f64,
    state: Vec<f64>,
    obs: Vec<f64>,
    applied_p: [f64; 1],
    applied_a: [f64; 1],
}

fn conn_err(url: &RigUrl, what: impl std::fmt::Display) -> EnvError {
    EnvError::Connection(format!("rig {}: {what}", url.ws))
}

impl RigEnv {
    /// Connects to the rig at `url` with the model's defaults.
    pub fn connect(url: &str) -> Result<RigEnv, EnvError> {
        Self::connect_with(url, &EnvParams::new())
    }

    /// Connects to the rig at `url`; the model's parameters are the URL's with `params` over
    /// them (so `[physics]` and the physics flags apply, e.g. recover's `time_limit`).
    pub fn connect_with(url: &str, params: &EnvParams) -> Result<RigEnv, EnvError> {
        let parsed = RigUrl::parse(url)?;
        let contract = match &parsed.contract {
            Some(p) => {
                Contract::load(std::path::Path::new(p)).map_err(|e| EnvError::InvalidParameter {
                    name: "env".into(),
                    reason: format!("{e:#}"),
                })?
            }
            None => Contract::default(),
        };
        let mut model_params = parsed.env_params()?;
        model_params.merge(params.0.clone());
        let model = registry::make(&parsed.env, &model_params, &Perturbations::default(), 1.0)?;
        let mut spec = model.spec().clone();
        super::twin::check_model(&spec).map_err(|reason| EnvError::InvalidParameter {
            name: "env".into(),
            reason,
        })?;
        let adversary_max = spec.adversary_bound;
        spec.name = url.to_string();
        spec.adversary_bound = 0.0;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| conn_err(&parsed, format!("cannot start a runtime: {e}")))?;
        let mut env = RigEnv {
            scale: super::units_per_ma(spec.action_bound()),
            theta_i: spec.state_index("theta").unwrap_or(0),
            thetadot_i: spec.state_index("thetadot").unwrap_or(1),
            state: model.state(),
            obs: vec![0.0; spec.obs_dim],
            url: parsed,
            contract,
            rt,
            link: None,
            spec,
            model,
            adversary_max,
            external: 0.0,
            started: false,
            done: false,
            steps: 0,
            calls: 0,
            pauses: 0,
            paused_s: 0.0,
            applied_p: [0.0],
            applied_a: [0.0],
        };
        env.open()?;
        Ok(env)
    }

    fn timeout(&self) -> Duration {
        Duration::from_millis(self.url.timeout_ms)
    }

    /// Connects (retrying with backoff), subscribes, advertises, and checks that the rig
    /// serves the model the URL names.
    fn open(&mut self) -> Result<(), EnvError> {
        let mut last = String::new();
        let mut wait = Duration::from_millis(100);
        for attempt in 0..CONNECT_ATTEMPTS {
            if attempt > 0 {
                std::thread::sleep(wait);
                wait *= 2;
            }
            match self
                .rt
                .block_on(Self::open_once(&self.url, &self.contract, self.timeout()))
            {
                Ok(link) => {
                    let hw = link.hardware_id.clone().unwrap_or_default();
                    if hw != self.url.env {
                        return Err(EnvError::InvalidParameter {
                            name: "env".into(),
                            reason: format!(
                                "the rig at {} is `{hw}`, but the URL's model is `{}` (set env={hw})",
                                self.url.ws, self.url.env
                            ),
                        });
                    }
                    self.link = Some(link);
                    return Ok(());
                }
                Err(e) => last = e,
            }
        }
        Err(conn_err(
            &self.url,
            format!("cannot connect after {CONNECT_ATTEMPTS} attempts: {last}"),
        ))
    }

    async fn open_once(url: &RigUrl, c: &Contract, timeout: Duration) -> Result<Link, String> {
        let (ws, _) = tokio::time::timeout(timeout, tokio_tungstenite::connect_async(&url.ws))
            .await
            .map_err(|_| format!("no WebSocket handshake within {} ms", timeout.as_millis()))?
            .map_err(super::one_line)?;
        if let tokio_tungstenite::MaybeTlsStream::Plain(s) = ws.get_ref() {
            let _ = s.set_nodelay(true);
        }
        let mut link = Link {
            ws,
            state: RigState::Running,
            message: String::new(),
            hardware_id: None,
            cooldown_left: None,
            pauses: 0,
            paused_s: 0.0,
        };
        for v in [
            json!({"op": "subscribe", "id": "ara3c-status", "topic": c.status_topic, "type": c.status_type}),
            json!({"op": "subscribe", "id": "ara3c-joints", "topic": c.joint_state_topic, "type": c.joint_state_type}),
            json!({"op": "advertise", "topic": c.protagonist_topic, "type": c.current_type}),
            json!({"op": "advertise", "topic": c.adversary_topic, "type": c.current_type}),
        ] {
            link.send(v).await?;
        }
        // The status topic is latched: its first message says which model the rig is.
        let deadline = Instant::now() + timeout;
        while link.hardware_id.is_none() {
            if link.read(c, Some(deadline)).await?.is_none() {
                return Err(format!(
                    "no status on {} within {} ms",
                    c.status_topic,
                    timeout.as_millis()
                ));
            }
        }
        Ok(link)
    }

    /// A failed exchange: the connection is dropped (the next reset reconnects).
    fn lost(&mut self, e: String) -> EnvError {
        if let Some(l) = self.link.take() {
            self.pauses += l.pauses;
            self.paused_s += l.paused_s;
        }
        self.started = false;
        conn_err(&self.url, e)
    }

    /// The model state with the measured angle and velocity.
    fn measured(&self, r: &Reading) -> Vec<f64> {
        let mut s = self.state.clone();
        s[self.theta_i] = r.theta;
        s[self.thetadot_i] = r.thetadot;
        s
    }

    fn estopped(&self) -> Option<EnvError> {
        let l = self.link.as_ref()?;
        (l.state == RigState::EStop).then(|| {
            conn_err(
                &self.url,
                format!(
                    "the rig's emergency stop is latched ({}); clear it on the rig ({}) to go on",
                    l.message, self.contract.clear_estop_service
                ),
            )
        })
    }

    /// Sends both current commands and waits for the rig's next joint state.
    fn exchange(&mut self, p_ma: f64, a_ma: f64) -> Result<Reading, EnvError> {
        let c = &self.contract;
        let deadline = Instant::now() + self.timeout();
        let timeout_ms = self.url.timeout_ms;
        let Some(link) = self.link.as_mut() else {
            return Err(conn_err(
                &self.url,
                "not connected: call reset to reconnect",
            ));
        };
        let res = self.rt.block_on(async {
            // Real time: joint states from before this command are not its answer.
            link.drain(c).await?;
            // The adversary first: in lock-step the protagonist's command is the step.
            link.send(json!({"op": "publish", "topic": c.adversary_topic, "msg": {"data": a_ma}}))
                .await?;
            link.send(
                json!({"op": "publish", "topic": c.protagonist_topic, "msg": {"data": p_ma}}),
            )
            .await?;
            loop {
                match link.read(c, Some(deadline)).await? {
                    Some(Got::Joint(r)) => return Ok(r),
                    Some(Got::Response { .. } | Got::Status) => continue,
                    None => return Err(format!("no joint state within {timeout_ms} ms")),
                }
            }
        });
        res.map_err(|e| self.lost(e))
    }

    /// The rig's last reported safety state, if connected.
    pub fn rig_state(&self) -> Option<RigState> {
        self.link.as_ref().map(|l| l.state)
    }

    /// Thermal cool-downs the rig has called for since this environment was built, and their
    /// seconds (real time: waited; lock-step: simulated).
    pub fn cooldowns(&self) -> (u64, f64) {
        let (p, s) = self
            .link
            .as_ref()
            .map_or((0, 0.0), |l| (l.pauses, l.paused_s));
        (self.pauses + p, self.paused_s + s)
    }

    /// One call of the reset service: (success, message, the last joint state before the answer).
    fn call_reset(&mut self) -> Result<(bool, String, Option<Reading>), EnvError> {
        self.calls += 1;
        let id = format!("ara3c-reset-{}", self.calls);
        let c = &self.contract;
        let deadline = Instant::now() + self.timeout();
        let timeout_ms = self.url.timeout_ms;
        let link = self.link.as_mut().expect("connected");
        let res = self.rt.block_on(async {
            link.send(
                json!({"op": "call_service", "id": id, "service": c.reset_service, "args": {}}),
            )
            .await?;
            let mut last = None;
            loop {
                match link.read(c, Some(deadline)).await? {
                    Some(Got::Joint(r)) => last = Some(r),
                    Some(Got::Response {
                        id: Some(Value::String(got)),
                        success,
                        message,
                    }) if got == id => return Ok((success, message, last)),
                    Some(Got::Response { .. } | Got::Status) => {}
                    None => return Err(format!("no answer to the reset within {timeout_ms} ms")),
                }
            }
        });
        res.map_err(|e| self.lost(e))
    }

    /// Waits while the rig says it is cooling down: until its status leaves `cooling`, for at
    /// most the seconds it announced plus the timeout (a rig that stays silent past that is a
    /// connection failure). Says once on stderr what it waits for: a real pause is minutes.
    fn wait_cooling(&mut self) -> Result<(), EnvError> {
        let c = &self.contract;
        let timeout = self.timeout();
        let url = self.url.ws.clone();
        let link = self.link.as_mut().expect("connected");
        let left = link.cooldown_left.unwrap_or(0.0);
        eprintln!(
            "rig {url}: {} — waiting {left:.1} s for the motors to cool down",
            link.message
        );
        let deadline = Instant::now() + Duration::from_secs_f64(left) + timeout;
        let res = self.rt.block_on(async {
            while link.state == RigState::Cooling {
                if link.read(c, Some(deadline)).await?.is_none() {
                    return Err(format!(
                        "the rig was still cooling down {} ms after the {left:.1} s it announced",
                        timeout.as_millis()
                    ));
                }
            }
            Ok(())
        });
        res.map_err(|e| self.lost(e))
    }
}

impl Env for RigEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, _seed: Option<u64>) -> Result<&[f64], EnvError> {
        self.started = false;
        if self.link.is_none() {
            self.open()?;
        }
        // No local e-stop check here: a stop cleared by another client may not have reached
        // this connection yet, and the rig itself refuses a reset while it is stopped.
        let (success, message, last) = self.call_reset()?;
        let (success, message, last) = if !success && self.rig_state() == Some(RigState::Cooling) {
            // A thermal pause is not a failure: wait it out, then reset again.
            self.wait_cooling()?;
            self.call_reset()?
        } else {
            // A pause that passed in the rig's own time (a lock-step twin) cost no waiting:
            // counted in `cooldowns`, not printed.
            (success, message, last)
        };
        if !success {
            return Err(conn_err(
                &self.url,
                format!("the rig refused the reset: {message}"),
            ));
        }
        let Some(r) = last else {
            return Err(self.lost("the rig answered the reset without a joint state".into()));
        };
        let s = self.measured(&r);
        let obs = self.model.set_measured_state(&s)?;
        self.obs.copy_from_slice(obs);
        self.state = s;
        self.steps = 0;
        self.external = 0.0;
        self.started = true;
        self.done = false;
        Ok(&self.obs)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_step(&self.spec, protagonist, adversary, self.started, self.done)?;
        if let Some(e) = self.estopped() {
            self.started = false;
            return Err(e);
        }
        let bound = self.spec.action_bound();
        let adv_bound = self.spec.adversary_bound;
        let p = protagonist[0].clamp(-bound, bound);
        let a = adversary
            .first()
            .map_or(0.0, |a| a.clamp(-adv_bound, adv_bound))
            + self.external;
        let ma = |x: f64| (x / self.scale).clamp(-MAX_CURRENT_MA, MAX_CURRENT_MA);
        let r = self.exchange(ma(p), ma(a))?;
        if let Some(e) = self.estopped() {
            self.started = false;
            return Err(e);
        }
        // The reward of the transition, as the model scores it, with the applied currents.
        let (ap, aa) = (r.currents[0] * self.scale, r.currents[1] * self.scale);
        self.model.set_measured_state(&self.state)?;
        let (reward, model_terminated) = {
            let s = self.model.step(&[ap], &[aa])?;
            (s.reward, s.terminated)
        };
        let next = self.measured(&r);
        let obs = self.model.set_measured_state(&next)?;
        self.obs.copy_from_slice(obs);
        self.state = next;
        self.steps += 1;
        self.applied_p = [ap];
        self.applied_a = [aa];
        let rig = self.rig_state().unwrap_or(RigState::Running);
        let terminated = model_terminated || rig == RigState::Terminated;
        let truncated = !terminated
            && (rig == RigState::Overspeed
                || rig == RigState::Cooling
                || (self.spec.time_limit > 0 && self.steps >= self.spec.time_limit));
        self.done = terminated || truncated;
        Ok(Step {
            obs: &self.obs,
            reward,
            terminated,
            truncated,
            applied_protagonist: &self.applied_p,
            applied_adversary: &self.applied_a,
        })
    }

    /// The last measured state (the model's state vector with the rig's angle and velocity).
    fn state(&self) -> Vec<f64> {
        self.state.clone()
    }

    fn set_state(&mut self, _state: &[f64]) -> Result<&[f64], EnvError> {
        Err(EnvError::InvalidState(
            "a rig's state cannot be set: reset brings the rod to rest at the bottom".into(),
        ))
    }

    /// Bounds the adversary motor to D × its full current (the rig itself allows ±3000 mA).
    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        check_difficulty(difficulty)?;
        self.spec.adversary_bound = difficulty * self.adversary_max;
        Ok(())
    }

    /// An impact on the rig is delivered by the adversary motor: the force (model torque) is
    /// added to its current, past the difficulty's bound but within the rig's ±3000 mA.
    fn set_external_force(&mut self, force: &[f64]) -> Result<(), EnvError> {
        check_action("external force", force, 1)?;
        self.external = force[0];
        Ok(())
    }
}
