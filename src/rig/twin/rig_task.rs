//! The rig task: the one owner of the model, the safety layer and the clock; it takes checked
//! events from the connections and says everything on one ordered broadcast.

use super::config::{Pacing, TwinConfig};
use super::safety::{Safety, PROTAGONIST};
use crate::env::{registry, Env, EnvError, EnvSpec};
use crate::rig::protocol::{self, Reading, RigState};
use anyhow::Result;
use serde_json::Value;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, mpsc};

/// What the rig sends: to every connection subscribed to `topic`, or to one connection.
#[derive(Clone, Debug)]
pub(super) struct Out {
    pub(super) to: Option<u64>,
    pub(super) topic: Option<Arc<str>>,
    pub(super) text: Arc<str>,
}

/// What a connection hands the rig (already checked).
pub(super) enum Event {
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
pub(super) struct Rig {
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
    pub(super) fn new(cfg: TwinConfig, out: broadcast::Sender<Out>) -> Result<Rig> {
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
            scale: crate::rig::units_per_ma(spec.action_bound()),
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
pub(super) async fn run_rig(mut rig: Rig, mut events: mpsc::Receiver<Event>) {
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
