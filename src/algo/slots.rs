//! A worker's episode slots and how an episode starts in one: the claim, its difficulty, its
//! random streams, its disturbance (population member, planned coin, world), the learners'
//! turns, and the reset.
//!
//! Every random stream of an episode is derived from (seed, episode index) by
//! [`episode_rng`]: stream 0 the reset, 1 the protagonist's sampling noise, 2 the adversary's,
//! 3 the disturbers' ([`EPISODE_STREAM`]). No random state is carried across episodes, so one
//! worker with one seed is the same run bit for bit, and a run resumed at an episode boundary
//! continues exactly.

use super::agents::f32_into;
use super::failure::env_call;
use super::global::{Global, SharedAgent};
use super::ledger::Ledger;
use super::schedule::{difficulty_at, is_adaptive, learners_at, lr_scale_at};
use crate::algo::disturb::planned::{PlanCache, PlannedAdversary};
use crate::algo::disturb::{
    draw_adversary, population, Disturbance, MakeEnv, TrainingEnv, EPISODE_STREAM,
};
use crate::config::TrainConfig;
use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Random stream `stream` of episode `episode` (streams 0..4 are the episode's; weights use
/// the top of the range).
pub(super) fn episode_rng(seed: u64, episode: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(episode.wrapping_mul(4).wrapping_add(stream));
    rng
}

/// What the episode setup asks of a learner's local copy of an agent.
pub(super) trait LocalAgent {
    /// Copies the global agent's weights into the local copy (a population member drawn).
    fn pull(&mut self, global: &SharedAgent) -> Result<()>;
}

/// One of a worker's `envs_per_worker` environments and the episode it plays: that episode's
/// own random streams, difficulty and schedule, exactly as a worker with one environment has
/// them.
pub(super) struct Slot<'e> {
    pub env: Option<TrainingEnv<'e>>,
    /// The episode claimed (its index and the ledger's D at the claim), None when idle.
    pub episode: Option<(usize, f64)>,
    /// Whether the episode has been reset and is being played (false: to start or replay).
    pub playing: bool,
    pub difficulty: f64,
    pub p_learns: bool,
    pub a_learns: bool,
    pub lr_scale: Option<f64>,
    /// How the episode is disturbed, and the episode stream.
    pub disturb: Disturbance,
    pub p_rng: ChaCha8Rng,
    pub a_rng: ChaCha8Rng,
    pub ret: f64,
    pub steps: usize,
    pub obs: Vec<f32>,
    pub done: bool,
    pub terminated: bool,
}

/// What starting an episode reads, the same for every slot of a worker.
pub(super) struct Setup<'a> {
    pub cfg: &'a TrainConfig,
    pub ledger: &'a Ledger<'a>,
    pub global: &'a Global,
    pub plans: &'a PlanCache,
    pub make: &'a MakeEnv<'a>,
}

impl<'e> Slot<'e> {
    pub fn idle(obs_dim: usize) -> Self {
        let rng = || ChaCha8Rng::seed_from_u64(0);
        Slot {
            env: None,
            episode: None,
            playing: false,
            difficulty: 0.0,
            p_learns: false,
            a_learns: false,
            lr_scale: None,
            disturb: Disturbance {
                rng: rng(),
                member: 0,
                planned: false,
                adv_scale: 0.0,
            },
            p_rng: rng(),
            a_rng: rng(),
            ret: 0.0,
            steps: 0,
            obs: Vec::with_capacity(obs_dim),
            done: false,
            terminated: false,
        }
    }

    /// Starts (or replays) `episode`, claimed at the ledger's D `ledger_d`: its difficulty,
    /// its streams, the population member (pulled into `adversary`), the learners' turns, the
    /// planned coin, the episode's world, D set and the reset. `Ok(Err(text))`: the
    /// environment lost its connection.
    fn start<L: LocalAgent>(
        &mut self,
        (episode, ledger_d): (usize, f64),
        s: &Setup<'e>,
        adversary: Option<&mut L>,
        planned: &mut PlannedAdversary,
    ) -> Result<Result<(), String>> {
        let cfg = s.cfg;
        self.difficulty = if is_adaptive(cfg) && episode >= cfg.adversary_start {
            ledger_d
        } else {
            difficulty_at(cfg, episode)
        };
        let d = &mut self.disturb;
        d.rng = episode_rng(cfg.seed, episode as u64, EPISODE_STREAM);
        d.member = draw_adversary(cfg, &mut d.rng);
        let member = s.global.adversaries.get(d.member);
        if let (Some(adv), Some(g), true) = (adversary, member, population(cfg) > 1) {
            adv.pull(g)?;
        }
        (self.p_learns, self.a_learns) = learners_at(cfg, episode);
        (self.ret, self.steps) = (0.0, 0);
        (self.done, self.terminated) = (false, false);
        let envs = match self.env.as_mut() {
            Some(e) => e,
            None => self
                .env
                .insert(env_call!(return, TrainingEnv::new(cfg, s.make))),
        };
        let g = s.global;
        d.planned = planned.begin(
            cfg,
            episode,
            &mut d.rng,
            &g.protagonist,
            &g.protagonist_nets,
            s.plans,
        )?;
        // A plan is made for the nominal world, so a planned episode is played there: the same
        // pushes in a randomised world would be no best response.
        let env = env_call!(return, envs.for_episode(cfg, &mut d.rng, !d.planned));
        if d.planned {
            // It pushes at its own D; the learned adversary sits the episode out.
            self.difficulty = cfg.planned_difficulty;
            self.a_learns = false;
        }
        env_call!(return, env.set_difficulty(self.difficulty));
        d.adv_scale = env.spec().adversary_bound;
        self.lr_scale = lr_scale_at(cfg, episode);
        let mut reset_rng = episode_rng(cfg.seed, episode as u64, 0);
        self.p_rng = episode_rng(cfg.seed, episode as u64, 1);
        self.a_rng = episode_rng(cfg.seed, episode as u64, 2);
        self.obs.clear();
        f32_into(
            env_call!(return, env.reset(Some(reset_rng.random()))),
            &mut self.obs,
        );
        self.playing = true;
        Ok(Ok(()))
    }
}

/// Every idle slot claims an episode (while `claiming`: until the ledger has none left) and
/// every claimed episode not being played starts ([`Slot::start`]). `Ok(Err((i, text)))`:
/// slot i's environment lost its connection.
pub(super) fn start_episodes<'e, L: LocalAgent>(
    slots: &mut [Slot<'e>],
    claiming: &mut bool,
    s: &Setup<'e>,
    mut adversary: Option<&mut L>,
    planned: &mut PlannedAdversary,
) -> Result<Result<(), (usize, String)>> {
    for (i, slot) in slots.iter_mut().enumerate() {
        if slot.episode.is_none() && *claiming {
            slot.episode = s.ledger.claim();
            *claiming = slot.episode.is_some();
            slot.playing = false;
        }
        let Some(claim) = slot.episode else {
            continue;
        };
        if slot.playing {
            continue;
        }
        if let Err(text) = slot.start(claim, s, adversary.as_deref_mut(), planned)? {
            return Ok(Err((i, text)));
        }
    }
    Ok(Ok(()))
}
