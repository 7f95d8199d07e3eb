//! One `Process` stream: its requests checked against the session's state (joined, created
//! worlds) and answered; what it held freed when it ends.

use super::config::{ServeConfig, MAX_WORLDS};
use super::fail::*;
use super::settings::{build, parse_settings};
use super::world::{lock, observation_bounds, Sequence, World, Worlds};
use crate::remote::proto::environment_request::Payload as Req;
use crate::remote::proto::environment_response::Payload as Resp;
use crate::remote::proto::google::rpc::Status as RpcStatus;
use crate::remote::proto::*;
use crate::remote::uid;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

/// One `Process` stream.
pub(super) struct Session {
    pub(super) worlds: Arc<Worlds>,
    pub(super) cfg: Arc<ServeConfig>,
    pub(super) joined: Option<(String, Arc<Mutex<World>>)>,
    pub(super) created: Vec<String>,
}

impl Session {
    pub(super) fn handle(&mut self, req: EnvironmentRequest) -> EnvironmentResponse {
        let reply = match req.payload {
            Some(Req::CreateWorld(r)) => self.create_world(r),
            Some(Req::JoinWorld(r)) => self.join_world(r),
            Some(Req::Step(r)) => self.step(r),
            Some(Req::Reset(r)) => self.reset(r),
            Some(Req::ResetWorld(r)) => self.reset_world(r),
            Some(Req::LeaveWorld(_)) => {
                self.leave();
                Ok(Resp::LeaveWorld(LeaveWorldResponse {}))
            }
            Some(Req::DestroyWorld(r)) => self.destroy_world(r),
            Some(Req::Extension(_)) => fail(UNIMPLEMENTED, "extension requests are not supported"),
            None => fail(INVALID_ARGUMENT, "the request has no payload"),
        };
        EnvironmentResponse {
            payload: Some(reply.unwrap_or_else(|Fail(code, message)| {
                Resp::Error(RpcStatus {
                    code,
                    message,
                    details: vec![],
                })
            })),
        }
    }

    fn world(&self, name: &str) -> Result<Arc<Mutex<World>>, Fail> {
        lock(&self.worlds.map)
            .get(name)
            .cloned()
            .ok_or_else(|| Fail(NOT_FOUND, format!("no world named `{name}`")))
    }

    fn create_world(&mut self, r: CreateWorldRequest) -> Reply {
        let s = parse_settings(&r.settings, true)?;
        let difficulty = s.difficulty.unwrap_or(self.cfg.difficulty);
        let (env, physics, perturb) = build(
            &self.cfg.env,
            (&self.cfg.physics, &self.cfg.perturb),
            (s.physics, s.perturb),
            difficulty,
        )?;
        let obs_bounds = observation_bounds(&self.cfg.env, env.spec(), &physics, &perturb);
        let world = World {
            env,
            physics,
            perturb,
            obs_bounds,
            difficulty,
            seed: s.seed,
            joined: false,
            sequence: Sequence::Pending,
            obs: vec![],
            reward: 0.0,
            discount: 1.0,
            applied_p: vec![],
            applied_a: vec![],
            act_p: vec![],
            act_a: vec![],
        };
        let mut map = lock(&self.worlds.map);
        if map.len() >= MAX_WORLDS {
            return fail(
                RESOURCE_EXHAUSTED,
                format!("the server holds {MAX_WORLDS} worlds already"),
            );
        }
        let name = format!("world-{}", self.worlds.next.fetch_add(1, Ordering::Relaxed));
        map.insert(name.clone(), Arc::new(Mutex::new(world)));
        self.created.push(name.clone());
        Ok(Resp::CreateWorld(CreateWorldResponse { world_name: name }))
    }

    fn join_world(&mut self, r: JoinWorldRequest) -> Reply {
        if let Some((name, _)) = &self.joined {
            return fail(
                FAILED_PRECONDITION,
                format!("already joined to world `{name}`: leave it first"),
            );
        }
        if let Some(k) = r.settings.keys().next() {
            return fail(
                INVALID_ARGUMENT,
                format!("unknown join setting `{k}` (JoinWorld takes no settings)"),
            );
        }
        let world = self.world(&r.world_name)?;
        let specs = {
            let mut w = lock(&world);
            if w.joined {
                return fail(
                    ALREADY_EXISTS,
                    format!(
                        "world `{}` already has an agent (one per world)",
                        r.world_name
                    ),
                );
            }
            w.joined = true;
            w.sequence = Sequence::Pending;
            w.specs()
        };
        self.joined = Some((r.world_name, world));
        Ok(Resp::JoinWorld(JoinWorldResponse { specs: Some(specs) }))
    }

    fn joined(&self, what: &str) -> Result<&Arc<Mutex<World>>, Fail> {
        self.joined.as_ref().map(|(_, w)| w).ok_or_else(|| {
            Fail(
                FAILED_PRECONDITION,
                format!("{what}: not joined to a world (send JoinWorld first)"),
            )
        })
    }

    fn step(&mut self, r: StepRequest) -> Reply {
        let world = self.joined("step")?;
        for &u in &r.requested_observations {
            if !(uid::OBSERVATION..=uid::TIME_LIMIT).contains(&u) {
                return fail(INVALID_ARGUMENT, format!("unknown observation uid {u}"));
            }
        }
        let mut w = lock(world);
        let state = match w.sequence {
            Sequence::Interrupted => {
                w.sequence = Sequence::Pending;
                EnvironmentStateType::Interrupted
            }
            Sequence::Pending => {
                w.start()?;
                EnvironmentStateType::Running
            }
            Sequence::Running => w.step(&r.actions)?,
        };
        let observations = r
            .requested_observations
            .iter()
            .map(|&u| (u, w.observation(u)))
            .collect();
        Ok(Resp::Step(StepResponse {
            state: state as i32,
            observations,
        }))
    }

    fn reset(&mut self, r: ResetRequest) -> Reply {
        let world = self.joined("reset")?;
        let s = parse_settings(&r.settings, false)?;
        let mut w = lock(world);
        if let Some(d) = s.difficulty {
            w.env
                .set_difficulty(d)
                .map_err(|e| Fail(INVALID_ARGUMENT, e.to_string()))?;
            w.difficulty = d;
        }
        if s.seed.is_some() {
            w.seed = s.seed;
        }
        w.sequence = Sequence::Pending;
        Ok(Resp::Reset(ResetResponse {
            specs: Some(w.specs()),
        }))
    }

    fn reset_world(&mut self, r: ResetWorldRequest) -> Reply {
        let world = self.world(&r.world_name)?;
        let s = parse_settings(&r.settings, true)?;
        let mut w = lock(&world);
        let difficulty = s.difficulty.unwrap_or(w.difficulty);
        if !s.physics.is_empty() || !s.perturb.is_empty() || s.difficulty.is_some() {
            let (env, physics, perturb) = build(
                &self.cfg.env,
                (&w.physics, &w.perturb),
                (s.physics, s.perturb),
                difficulty,
            )?;
            w.obs_bounds = observation_bounds(&self.cfg.env, env.spec(), &physics, &perturb);
            w.env = env;
            w.physics = physics;
            w.perturb = perturb;
            w.difficulty = difficulty;
        }
        if s.seed.is_some() {
            w.seed = s.seed;
        }
        if w.joined {
            w.sequence = Sequence::Interrupted;
        }
        Ok(Resp::ResetWorld(ResetWorldResponse {}))
    }

    fn destroy_world(&mut self, r: DestroyWorldRequest) -> Reply {
        let world = self.world(&r.world_name)?;
        if lock(&world).joined {
            return fail(
                FAILED_PRECONDITION,
                format!("world `{}` has an agent: it must leave first", r.world_name),
            );
        }
        lock(&self.worlds.map).remove(&r.world_name);
        self.created.retain(|n| n != &r.world_name);
        Ok(Resp::DestroyWorld(DestroyWorldResponse {}))
    }

    fn leave(&mut self) {
        if let Some((_, w)) = self.joined.take() {
            lock(&w).joined = false;
        }
    }
}

impl Drop for Session {
    /// The client is gone (or left): free what it held.
    fn drop(&mut self) {
        self.leave();
        let mut map = lock(&self.worlds.map);
        for name in self.created.drain(..) {
            map.remove(&name);
        }
    }
}
