//! `ara3c rig twin`: a registered environment served as a rig behind the rosbridge contract.
//!
//! One rig, many connections: the trainer, a monitor, an emergency-stop panel. The rig is one
//! task that owns the environment and the [`Safety`] layer; connection tasks parse and check
//! every message and hand the rig only well-formed events. Everything the rig says goes out on
//! one broadcast stream in order (joint states, status changes, service responses addressed to
//! one connection), so a client sees the joint state of a reset before the reset's response
//! and a status change before the joint state of the step that caused it.
//!
//! Pacing: in real time the rig steps every control period (the environment's
//! `seconds_per_step`: 30 Hz for the rig) with whatever the safety layer lets through; in
//! lock-step each protagonist command is one step (for tests and CI: fast and deterministic).
//!
//! The rig side never trusts the trainer ([`Safety`]): a motor whose last command is older than
//! two control periods gets zero current (the watchdog), currents are clamped to ±3000 mA,
//! a speed over the limit turns both motors off and ends the episode until a reset, NaN or
//! malformed commands are refused with a rosbridge `status` error and never applied, and an
//! emergency stop latches until an explicit `clear_estop` (the trainer's routine reset cannot
//! clear it).

use super::protocol::{self, Incoming, Reading, RigState};
use super::{Contract, MAX_CURRENT_MA};
use crate::env::params::EnvParams;
use crate::env::{registry, Env, EnvError, EnvSpec};
use anyhow::Result;
use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use std::collections::HashSet;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::TcpListener;
use tokio::sync::{broadcast, mpsc};
use tokio_tungstenite::tungstenite::Message;

/// How the twin advances time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pacing {
    /// One step every control period, in wall-clock time, commands or not.
    Realtime,
    /// One step per protagonist command (time stands still in between).
    Lockstep,
}

/// The rig's safety limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Commands are clamped to ±this (mA).
    pub max_current_ma: f64,
    /// |θ̇| above this (rad/s) turns the motors off and ends the episode.
    pub max_speed: f64,
    /// A motor's command expires after this many control periods (then: zero current).
    pub watchdog_periods: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_current_ma: MAX_CURRENT_MA,
            // The rig controller's speed soft-limit (issue 11, the paper's rig).
            max_speed: 10.0,
            watchdog_periods: 2.0,
        }
    }
}

/// What `ara3c rig twin` serves.
#[derive(Clone, Debug)]
pub struct TwinConfig {
    /// A registered environment whose state has `theta` and `thetadot`.
    pub env: String,
    pub physics: EnvParams,
    /// Perturbations of the model (e.g. actuator noise, an impact): a less ideal rig.
    pub perturb: crate::env::perturb::Perturbations,
    pub contract: Contract,
    pub pacing: Pacing,
    pub limits: Limits,
    /// The angle the reset brings the rod to rest at (the bottom: π in the pendulum's frame).
    pub rest_angle: f64,
}

impl TwinConfig {
    /// The pendulum model (until `rig-v0`), lock-step, default contract and limits.
    pub fn new(env: &str) -> TwinConfig {
        TwinConfig {
            env: env.to_string(),
            physics: EnvParams::new(),
            perturb: Default::default(),
            contract: Contract::default(),
            pacing: Pacing::Lockstep,
            limits: Limits::default(),
            rest_angle: std::f64::consts::PI,
        }
    }

    /// Checks everything a twin needs and returns the model's spec.
    pub fn validate(&self) -> Result<EnvSpec> {
        if crate::remote::is_remote(&self.env) || super::is_rig(&self.env) {
            anyhow::bail!(
                "the twin serves a registered environment, not `{}`",
                self.env
            );
        }
        let spec = registry::spec(&self.env, &self.physics)?;
        check_model(&spec).map_err(anyhow::Error::msg)?;
        // Checked here too (the model checks them when it is built, after the bind), so that
        // a bad one fails before the twin says it is listening.
        self.perturb.validate()?;
        self.contract.validate().map_err(anyhow::Error::msg)?;
        let l = &self.limits;
        for (name, v) in [
            ("max current", l.max_current_ma),
            ("max speed", l.max_speed),
            ("watchdog periods", l.watchdog_periods),
        ] {
            if !(v.is_finite() && v > 0.0) {
                anyhow::bail!("the twin's {name} must be a positive number, got {v}");
            }
        }
        if !self.rest_angle.is_finite() {
            anyhow::bail!("the rest angle must be finite");
        }
        if self.pacing == Pacing::Realtime && spec.seconds_per_step.is_none() {
            anyhow::bail!(
                "{} has no clock (seconds per step), so it cannot run in real time: use --lockstep",
                self.env
            );
        }
        Ok(spec)
    }
}

/// Whether a model fits the rig contract: a rod (`theta`, `thetadot` in its state) with one
/// protagonist and one adversary motor.
pub fn check_model(spec: &EnvSpec) -> Result<(), String> {
    if spec.state_index("theta").is_none() || spec.state_index("thetadot").is_none() {
        return Err(format!(
            "{} is not a rig model: its state has no `theta` and `thetadot` (state: {:?})",
            spec.name, spec.state_names
        ));
    }
    if spec.action_dim != 1 || spec.adversary_dim != 1 {
        return Err(format!(
            "{} is not a rig model: the rig has one protagonist and one adversary motor \
             (it has {} and {} action values)",
            spec.name, spec.action_dim, spec.adversary_dim
        ));
    }
    Ok(())
}

/// A command as the safety layer holds it: the clamped current and when it arrived.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Held {
    ma: f64,
    /// On the rig's clock, in control periods.
    at: f64,
}

/// The rig's safety layer: what current each motor may get, and the latched states. Pure (the
/// clock is passed in), so every rule is unit-tested without a network.
#[derive(Clone, Debug)]
pub struct Safety {
    limits: Limits,
    state: RigState,
    held: [Option<Held>; 2],
    /// While cooling: the clock (control periods) the cool-down ends at.
    cool_until: f64,
}

/// The protagonist motor's index in commands and currents.
pub const PROTAGONIST: usize = 0;
/// The adversary motor's index.
pub const ADVERSARY: usize = 1;

impl Safety {
    pub fn new(limits: Limits) -> Safety {
        Safety {
            limits,
            state: RigState::Running,
            held: [None, None],
            cool_until: 0.0,
        }
    }

    pub fn state(&self) -> RigState {
        self.state
    }

    /// Takes a command for `motor` at `clock` (control periods). A non-finite current is
    /// refused (and the motor's previous command left to expire); a finite one is clamped to
    /// the limit. Returns the current held and whether it was clamped.
    pub fn command(&mut self, motor: usize, ma: f64, clock: f64) -> Result<(f64, bool), String> {
        if !ma.is_finite() {
            return Err(format!(
                "command rejected: current {ma} is not a finite number"
            ));
        }
        let max = self.limits.max_current_ma;
        let held = ma.clamp(-max, max);
        self.held[motor] = Some(Held {
            ma: held,
            at: clock,
        });
        Ok((held, held != ma))
    }

    /// The currents the motors get at `clock`: zero under any latched state, zero for a motor
    /// whose command is older than the watchdog's periods, else the held command.
    pub fn currents(&self, clock: f64) -> [f64; 2] {
        if self.state != RigState::Running {
            return [0.0, 0.0];
        }
        self.held.map(|h| match h {
            Some(h) if clock - h.at < self.limits.watchdog_periods => h.ma,
            _ => 0.0,
        })
    }

    /// After a step: a speed over the limit latches `Overspeed`. True when it just latched.
    pub fn check_speed(&mut self, thetadot: f64) -> bool {
        if self.state == RigState::Running && thetadot.abs() > self.limits.max_speed {
            self.state = RigState::Overspeed;
            self.held = [None, None];
            return true;
        }
        false
    }

    /// The model ended the episode: motors off until a reset.
    pub fn terminate(&mut self) {
        if self.state == RigState::Running {
            self.state = RigState::Terminated;
            self.held = [None, None];
        }
    }

    /// Emergency stop: motors off, latched until [`Safety::clear_estop`].
    pub fn estop(&mut self) {
        self.state = RigState::EStop;
        self.held = [None, None];
    }

    /// The explicit reset of an emergency stop; the rod stays where it is (call reset next).
    pub fn clear_estop(&mut self) {
        if self.state == RigState::EStop {
            // The episode it interrupted is over: motors stay off until a reset.
            self.state = RigState::Terminated;
        }
    }

    /// A motor's thermal budget is spent: motors off, resets refused, until `clock` reaches
    /// `until` (control periods) and [`Safety::finish_cooling`] sees it.
    pub fn cool(&mut self, until: f64) {
        if self.state != RigState::EStop {
            self.state = RigState::Cooling;
            self.cool_until = until;
            self.held = [None, None];
        }
    }

    /// Control periods of cool-down left at `clock` (None when not cooling).
    pub fn cooling_left(&self, clock: f64) -> Option<f64> {
        (self.state == RigState::Cooling).then(|| (self.cool_until - clock).max(0.0))
    }

    /// Ends a cool-down whose time is up: the motors stay off until a reset (`Terminated`).
    /// True when it just ended (the caller refills the thermal budget).
    pub fn finish_cooling(&mut self, clock: f64) -> bool {
        if self.state == RigState::Cooling && clock >= self.cool_until {
            self.state = RigState::Terminated;
            return true;
        }
        false
    }

    /// A new episode: clears `Overspeed`/`Terminated` and forgets old commands. Refused under
    /// an emergency stop, which only `clear_estop` ends, and during a cool-down.
    pub fn reset(&mut self) -> Result<(), String> {
        if self.state == RigState::EStop {
            return Err(
                "the emergency stop is latched: clear it explicitly (clear_estop) first".into(),
            );
        }
        if self.state == RigState::Cooling {
            return Err("the motors are cooling down (thermal budget spent): reset again when the status leaves `cooling`".into());
        }
        self.state = RigState::Running;
        self.held = [None, None];
        Ok(())
    }
}

/// What the rig sends: to every connection subscribed to `topic`, or to one connection.
#[derive(Clone, Debug)]
struct Out {
    to: Option<u64>,
    topic: Option<Arc<str>>,
    text: Arc<str>,
}

/// What a connection hands the rig (already checked).
enum Event {
    Command {
        motor: usize,
        ma: f64,
        conn: u64,
        id: Option<Value>,
    },
    EStop,
    Call {
        service: String,
        conn: u64,
        id: Option<Value>,
    },
    StatusTo(u64),
}

/// The rig: the model, the safety layer, the clock.
struct Rig {
    env: Box<dyn Env>,
    spec: EnvSpec,
    cfg: TwinConfig,
    safety: Safety,
    /// Model torque per mA.
    scale: f64,
    theta_i: usize,
    thetadot_i: usize,
    /// The model's own episode ended (time limit): the next step continues from its state.
    env_done: bool,
    /// The model's thermal budget (`motor_heat` in its state, ≥ 1 = spent) and the cool-down
    /// it calls for (s); 0 = the model has none.
    heat_i: Option<usize>,
    cooldown_s: f64,
    /// Control periods of simulated time that lock-step cool-downs added to the clock.
    paused_periods: f64,
    steps: u64,
    seq: u64,
    started: Instant,
    status_message: String,
    out: broadcast::Sender<Out>,
}

impl Rig {
    fn new(cfg: TwinConfig, out: broadcast::Sender<Out>) -> Result<Rig> {
        let spec = cfg.validate()?;
        // The adversary motor is a full motor: the trainer bounds it (D·max), the rig does not.
        let env = registry::make(&cfg.env, &cfg.physics, &cfg.perturb, 1.0)?;
        let resolved = registry::resolve(&cfg.env, &cfg.physics)?;
        let number = |k: &str| {
            resolved
                .get(k)
                .and_then(|v| v.as_float().or(v.as_integer().map(|i| i as f64)))
        };
        let thermal = number("thermal_limit_s").unwrap_or(0.0) > 0.0;
        let cooldown_s = if thermal {
            number("cooldown_s").unwrap_or(0.0)
        } else {
            0.0
        };
        let mut rig = Rig {
            heat_i: spec.state_index("motor_heat"),
            cooldown_s,
            paused_periods: 0.0,
            scale: super::units_per_ma(spec.action_bound),
            theta_i: spec.state_index("theta").unwrap_or(0),
            thetadot_i: spec.state_index("thetadot").unwrap_or(1),
            env,
            safety: Safety::new(cfg.limits),
            spec,
            cfg,
            env_done: false,
            steps: 0,
            seq: 0,
            started: Instant::now(),
            status_message: "ready".into(),
            out,
        };
        rig.env.reset(Some(0))?;
        rig.rest()?;
        Ok(rig)
    }

    fn period(&self) -> f64 {
        self.spec.seconds_per_step.unwrap_or(1.0)
    }

    /// The rig's clock in control periods: wall time in real time, steps in lock-step.
    fn clock(&self) -> f64 {
        match self.cfg.pacing {
            Pacing::Realtime => self.started.elapsed().as_secs_f64() / self.period(),
            Pacing::Lockstep => self.steps as f64 + self.paused_periods,
        }
    }

    /// The stamp: wall-clock time in real time, simulated time in lock-step.
    fn stamp(&self) -> f64 {
        match self.cfg.pacing {
            Pacing::Realtime => std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            Pacing::Lockstep => (self.steps as f64 + self.paused_periods) * self.period(),
        }
    }

    fn send(&self, to: Option<u64>, topic: Option<&str>, text: String) {
        // No receiver (no connection yet) is fine: the rig runs regardless.
        let _ = self.out.send(Out {
            to,
            topic: topic.map(Arc::from),
            text: Arc::from(text),
        });
    }

    fn status_text(&self) -> String {
        protocol::publish(
            &self.cfg.contract.status_topic,
            protocol::diagnostic(
                self.safety.state(),
                &self.status_message,
                &self.cfg.env,
                &self.status_values(),
            ),
        )
    }

    /// The thermal state in the status: the budget used, and while cooling the time left.
    fn status_values(&self) -> Vec<(&'static str, String)> {
        let mut v = vec![];
        if let Some(i) = self.heat_i {
            v.push(("motor_heat", format!("{:.4}", self.env.state()[i])));
        }
        if let Some(left) = self.safety.cooling_left(self.clock()) {
            v.push((
                "cooldown_remaining_s",
                format!("{:.3}", left * self.period()),
            ));
        }
        v
    }

    /// Whether a motor's thermal budget is spent (the model's `motor_heat` ≥ 1).
    fn budget_spent(&self) -> bool {
        self.cooldown_s > 0.0 && self.heat_i.is_some_and(|i| self.env.state()[i] >= 1.0)
    }

    /// Ends a cool-down whose time is up: the budget is refilled, motors off until a reset.
    fn end_cooling(&mut self) {
        if !self.safety.finish_cooling(self.clock()) {
            return;
        }
        if let Some(i) = self.heat_i {
            let mut s = self.env.state();
            s[i] = 0.0;
            if let Err(e) = self.env.set_state(&s) {
                return self.fault(e);
            }
        }
        self.set_status(
            "cooled down: the thermal budget is refilled; reset to start an episode".into(),
        );
    }

    /// The reset service: a cool-down first if a motor's budget is spent (real time: the reset
    /// is refused until it is over; lock-step: it passes at once in simulated time), then the
    /// rod at rest at the bottom and a new episode.
    fn reset_service(&mut self) -> (bool, String) {
        let state = self.safety.state();
        let mut cooled = String::new();
        if state != RigState::EStop && state != RigState::Cooling && self.budget_spent() {
            if let Err(e) = self.rest() {
                self.fault(e.clone());
                return (false, format!("model fault: {e}"));
            }
            let periods = self.cooldown_s / self.period();
            self.safety.cool(self.clock() + periods);
            self.set_status(format!(
                "cooling down: a motor's thermal budget is spent; motors off for {:.1} s",
                self.cooldown_s
            ));
            if self.cfg.pacing == Pacing::Realtime {
                return (
                    false,
                    format!(
                        "cooling down: {:.1} s left; reset again when the status leaves `cooling`",
                        self.cooldown_s
                    ),
                );
            }
            // Lock-step: time is the rig's, so the pause passes at once in simulated time
            // (the stamps jump by it).
            self.paused_periods += periods;
            self.end_cooling();
            cooled = format!(" after a cool-down of {:.1} s (simulated)", self.cooldown_s);
        }
        match self.safety.reset() {
            Ok(()) => match self.rest() {
                Ok(()) => {
                    self.set_status("running".into());
                    self.publish_state([0.0, 0.0]);
                    (true, format!("the rod is at rest at the bottom{cooled}"))
                }
                Err(e) => {
                    self.fault(e.clone());
                    (false, format!("model fault: {e}"))
                }
            },
            Err(why) => match self.safety.cooling_left(self.clock()) {
                Some(left) => (
                    false,
                    format!(
                        "cooling down: {:.1} s left; reset again when the status leaves `cooling`",
                        left * self.period()
                    ),
                ),
                None => (false, why),
            },
        }
    }

    fn publish_status(&self, to: Option<u64>) {
        let topic = self.cfg.contract.status_topic.clone();
        self.send(to, Some(&topic), self.status_text());
    }

    fn set_status(&mut self, message: String) {
        self.status_message = message;
        self.publish_status(None);
    }

    fn publish_state(&mut self, currents: [f64; 2]) {
        // What the rig's sensors read (the rig model: its encoder), as a real rig publishes.
        let s = self.env.measured_state();
        self.seq += 1;
        let r = Reading {
            seq: self.seq,
            time: self.stamp(),
            theta: s[self.theta_i],
            thetadot: s[self.thetadot_i],
            currents,
        };
        let c = &self.cfg.contract;
        let text = protocol::publish(&c.joint_state_topic, protocol::joint_state(c, &r));
        let topic = c.joint_state_topic.clone();
        self.send(None, Some(&topic), text);
    }

    /// The rod at rest at the bottom, a new episode of the model.
    fn rest(&mut self) -> Result<(), EnvError> {
        let mut s = self.env.state();
        s[self.theta_i] = self.cfg.rest_angle;
        s[self.thetadot_i] = 0.0;
        self.env.set_state(&s)?;
        self.env_done = false;
        Ok(())
    }

    /// One control period with the currents the safety layer allows.
    fn step(&mut self) {
        self.end_cooling();
        let currents = self.safety.currents(self.clock());
        if self.env_done {
            // The rig has no episodes: physics goes on past the model's time limit.
            let s = self.env.state();
            if let Err(e) = self.env.set_state(&s) {
                self.fault(e);
                return;
            }
            self.env_done = false;
        }
        let (p, a) = ([currents[0] * self.scale], [currents[1] * self.scale]);
        let (applied, terminated, truncated) = match self.env.step(&p, &a) {
            Ok(s) => (
                [
                    s.applied_protagonist[0] / self.scale,
                    s.applied_adversary.first().copied().unwrap_or(0.0) / self.scale,
                ],
                s.terminated,
                s.truncated,
            ),
            Err(e) => return self.fault(e),
        };
        self.steps += 1;
        self.env_done = terminated || truncated;
        let thetadot = self.env.state()[self.thetadot_i];
        if self.safety.check_speed(thetadot) {
            let max = self.cfg.limits.max_speed;
            self.set_status(format!(
                "overspeed: |thetadot| = {:.3} rad/s > {max} rad/s; motors off until reset",
                thetadot.abs()
            ));
        } else if terminated && self.safety.state() == RigState::Running {
            self.safety.terminate();
            self.set_status("the model ended the episode; motors off until reset".into());
        }
        self.publish_state(applied);
    }

    /// The model refused a step (it should not): motors off, said on the status topic.
    fn fault(&mut self, e: EnvError) {
        self.safety.terminate();
        self.set_status(format!("model fault: {e}; motors off until reset"));
    }

    fn handle(&mut self, e: Event) {
        match e {
            Event::Command {
                motor,
                ma,
                conn,
                id,
            } => {
                let clock = self.clock();
                match self.safety.command(motor, ma, clock) {
                    Ok((held, clamped)) => {
                        if clamped {
                            let max = self.cfg.limits.max_current_ma;
                            self.send(
                                Some(conn),
                                None,
                                protocol::status(
                                    "warning",
                                    &format!("current {ma} mA clamped to {held} mA (±{max} mA)"),
                                    &id,
                                ),
                            );
                        }
                        if self.cfg.pacing == Pacing::Lockstep && motor == PROTAGONIST {
                            self.step();
                        }
                    }
                    Err(why) => self.send(Some(conn), None, protocol::status("error", &why, &id)),
                }
            }
            Event::EStop => {
                if self.safety.state() != RigState::EStop {
                    self.safety.estop();
                    self.set_status("emergency stop: motors off until clear_estop".into());
                }
            }
            Event::StatusTo(conn) => self.publish_status(Some(conn)),
            Event::Call { service, conn, id } => {
                let c = &self.cfg.contract;
                let (ok, message) = if service == c.reset_service {
                    self.reset_service()
                } else {
                    // The connection only forwards the contract's two services.
                    if self.safety.state() == RigState::EStop {
                        self.safety.clear_estop();
                        let cleared = "emergency stop cleared: reset to start an episode";
                        self.set_status(cleared.into());
                        (true, cleared.to_string())
                    } else {
                        (true, "no emergency stop is latched".to_string())
                    }
                };
                let text = protocol::trigger_response(&service, ok, &message, &id);
                self.send(Some(conn), None, text);
            }
        }
    }
}

/// The rig's task: events from connections, and the control period's tick in real time.
async fn run_rig(mut rig: Rig, mut events: mpsc::Receiver<Event>) {
    let mut tick = tokio::time::interval(Duration::from_secs_f64(rig.period()));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let realtime = rig.cfg.pacing == Pacing::Realtime;
    loop {
        tokio::select! {
            e = events.recv() => match e {
                Some(e) => rig.handle(e),
                None => return,
            },
            _ = tick.tick(), if realtime => rig.step(),
        }
    }
}

/// One client: checks every message, forwards the rig's output it subscribed to.
async fn connection(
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
        self.0.url(&format!("{}ws://", super::SCHEME), query)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            max_current_ma: 3000.0,
            max_speed: 10.0,
            watchdog_periods: 2.0,
        }
    }

    #[test]
    fn commands_are_clamped_and_non_finite_ones_refused() {
        let mut s = Safety::new(limits());
        assert_eq!(s.command(PROTAGONIST, 5000.0, 0.0), Ok((3000.0, true)));
        assert_eq!(s.command(ADVERSARY, -1e9, 0.0), Ok((-3000.0, true)));
        assert_eq!(s.currents(0.5), [3000.0, -3000.0]);
        assert_eq!(s.command(PROTAGONIST, 1200.0, 1.0), Ok((1200.0, false)));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(s.command(PROTAGONIST, bad, 1.0).is_err());
        }
        // The refused command changed nothing.
        assert_eq!(s.currents(1.0)[PROTAGONIST], 1200.0);
    }

    #[test]
    fn the_watchdog_zeroes_a_motor_after_two_periods() {
        let mut s = Safety::new(limits());
        assert_eq!(s.currents(0.0), [0.0, 0.0], "no command yet: no current");
        s.command(PROTAGONIST, 1000.0, 10.0).unwrap();
        s.command(ADVERSARY, 500.0, 11.0).unwrap();
        assert_eq!(s.currents(11.9), [1000.0, 500.0]);
        assert_eq!(s.currents(12.0), [0.0, 500.0]);
        assert_eq!(s.currents(13.0), [0.0, 0.0]);
    }

    #[test]
    fn overspeed_and_estop_latch_and_only_the_right_reset_clears_them() {
        let mut s = Safety::new(limits());
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        assert!(!s.check_speed(9.9));
        assert!(s.check_speed(-10.1));
        assert!(!s.check_speed(11.0), "latched once");
        assert_eq!(s.state(), RigState::Overspeed);
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        assert_eq!(s.currents(0.0), [0.0, 0.0]);
        s.reset().unwrap();
        assert_eq!(s.state(), RigState::Running);
        assert_eq!(s.currents(0.0), [0.0, 0.0], "old commands are forgotten");

        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        s.estop();
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        assert_eq!(s.currents(0.0), [0.0, 0.0]);
        assert!(s.reset().unwrap_err().contains("clear_estop"));
        assert_eq!(s.state(), RigState::EStop);
        s.clear_estop();
        assert_ne!(
            s.state(),
            RigState::Running,
            "a cleared stop still needs a reset"
        );
        assert_eq!(s.currents(0.0), [0.0, 0.0]);
        s.reset().unwrap();
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        assert_eq!(s.currents(0.0), [1000.0, 0.0]);
    }

    #[test]
    fn a_cool_down_keeps_the_motors_off_and_refuses_resets_until_it_is_over() {
        let mut s = Safety::new(limits());
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        s.cool(30.0);
        assert_eq!(s.state(), RigState::Cooling);
        s.command(PROTAGONIST, 1000.0, 1.0).unwrap();
        assert_eq!(s.currents(1.0), [0.0, 0.0]);
        assert_eq!(s.cooling_left(10.0), Some(20.0));
        assert!(s.reset().unwrap_err().contains("cooling"));
        assert!(!s.finish_cooling(29.9));
        assert!(s.finish_cooling(30.0));
        assert!(!s.finish_cooling(31.0), "ends once");
        assert_eq!(s.state(), RigState::Terminated, "motors off until a reset");
        assert_eq!(s.cooling_left(31.0), None);
        s.reset().unwrap();
        s.command(PROTAGONIST, 1000.0, 31.0).unwrap();
        assert_eq!(s.currents(31.0), [1000.0, 0.0]);
        // An emergency stop wins over a cool-down.
        s.estop();
        s.cool(100.0);
        assert_eq!(s.state(), RigState::EStop);
    }

    #[test]
    fn models_without_a_rod_are_refused() {
        let spec = registry::spec("bandit", &EnvParams::new()).unwrap();
        assert!(check_model(&spec).unwrap_err().contains("theta"));
        let spec = registry::spec("pendulum-v0", &EnvParams::new()).unwrap();
        check_model(&spec).unwrap();
    }
}
