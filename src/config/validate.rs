//! [`TrainConfig::validate`]: every field checked, the first invalid one named with what is
//! allowed. The checks that need the world (the environment's spec, its parameter table, what
//! the planner can plan) ask [`crate::world`] and [`crate::planning`], both below this layer.

use super::{
    field_error, ActionRobust, AdversaryChoice, Algo, Curriculum, LrSchedule, SelectOn,
    TrainConfig, MAX_ADVERSARIES, MAX_HIDDEN_WEIGHTS,
};
use crate::checks;
use crate::world;
use anyhow::Result;

impl TrainConfig {
    /// Checks every field; the error names the first invalid one and says what is allowed.
    pub fn validate(&self) -> Result<()> {
        self.check_seed()?;
        world::check_name(&self.env).map_err(|e| field_error("env", e))?;
        // A missing or broken MuJoCo (library, model file) is not a fault of `[physics]`.
        let spec = world::spec(&self.env, &self.physics).map_err(|e| match e {
            e @ crate::env::EnvError::Mujoco(_) => anyhow::Error::new(e),
            e => field_error("physics", e),
        })?;
        if self.has_adversary()
            && self.action_robust == ActionRobust::None
            && spec.adversary_dim == 0
        {
            let (field, who) = match self.adversary {
                AdversaryChoice::Learned => ("adversary", "adversary = learned".to_string()),
                _ => ("algo", self.algo.to_string()),
            };
            return Err(field_error(
                field,
                format!("{who} trains an adversary, but {} has no adversary input (an external environment is protagonist-only): use algo = a3c and adversary = auto or none", self.env),
            ));
        }
        self.perturb
            .validate()
            .map_err(|e| field_error("perturb", e))?;
        // An impact must fit the task's external force (its dimension): checked by building a
        // local task with it, before any run directory exists (remote ones are asked when
        // they connect).
        if self.perturb.impact.is_some() && world::entry(&self.env).is_ok() {
            world::make(&self.env, &self.physics, &self.perturb, 0.0)
                .map_err(|e| field_error("perturb", e))?;
        }
        let positive_int = [
            ("episodes", self.episodes),
            ("workers", self.workers),
            ("envs_per_worker", self.envs_per_worker),
            ("t_max", self.t_max),
            ("alternate_every", self.alternate_every),
            ("difficulty_levels", self.difficulty_levels),
            ("checkpoint_every", self.checkpoint_every),
            ("max_env_failures", self.max_env_failures),
            ("adversaries", self.adversaries),
            ("obs_history", self.obs_history),
        ];
        for (name, v) in positive_int {
            if v == 0 {
                return Err(field_error(name, "must be at least 1"));
            }
        }
        if self.eval_every > 0 && self.eval_episodes == 0 {
            return Err(field_error(
                "eval_episodes",
                "must be at least 1 when eval_every is set",
            ));
        }
        if self.select_on == SelectOn::Adversary && !self.has_adversary() {
            return Err(field_error(
                "select_on",
                format!("`adversary` needs an adversary, but algo = {} trains none (use clean or random)", self.algo),
            ));
        }
        if self.select_on == SelectOn::Adversary && self.action_robust != ActionRobust::None {
            return Err(field_error(
                "select_on",
                format!("`adversary` plays the adversary through the environment, but under action_robust = {} it acts in the protagonist's action space (use clean or random)", self.action_robust),
            ));
        }
        if self.freeze_adversary && self.freeze_protagonist {
            return Err(field_error(
                "freeze_adversary",
                "with freeze_protagonist as well, no agent would learn",
            ));
        }
        if self.workers > 256 {
            return Err(field_error("workers", "at most 256 threads"));
        }
        if self.envs_per_worker > 1024 {
            return Err(field_error(
                "envs_per_worker",
                format!("at most 1024, got {}", self.envs_per_worker),
            ));
        }
        self.validate_methods()?;
        self.validate_budget()?;
        let positive = [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("init_std", self.init_std),
            ("reward_scale", self.reward_scale),
            ("rmsprop_eps", self.rmsprop_eps),
        ];
        if let Some((name, why)) = checks::first_not_positive(&positive) {
            return Err(field_error(name, why));
        }
        let non_negative = [
            ("entropy_beta", self.entropy_beta),
            ("max_grad_norm", self.max_grad_norm),
            ("difficulty", self.difficulty),
            ("difficulty_start", self.difficulty_start),
        ];
        if let Some((name, why)) = checks::first_negative(&non_negative) {
            return Err(field_error(name, why));
        }
        if !(self.gamma.is_finite() && (0.0..=1.0).contains(&self.gamma)) {
            return Err(field_error(
                "gamma",
                format!("must lie in [0, 1], got {}", self.gamma),
            ));
        }
        if !(self.rmsprop_decay.is_finite() && (0.0..1.0).contains(&self.rmsprop_decay)) {
            return Err(field_error(
                "rmsprop_decay",
                format!("must lie in [0, 1), got {}", self.rmsprop_decay),
            ));
        }
        if !self.reward_offset.is_finite() {
            return Err(field_error("reward_offset", "must be a finite number"));
        }
        for (name, layers) in [
            ("actor_hidden", &self.actor_hidden),
            ("critic_hidden", &self.critic_hidden),
        ] {
            if layers.iter().any(|&n| n == 0 || n > 65536) {
                return Err(field_error(
                    name,
                    format!("layer sizes must be 1..=65536, got {layers:?}"),
                ));
            }
            // Refused before anything is allocated: every worker holds a copy of each network
            // and its gradients, so a few wide layers would exhaust memory (an abort, not an
            // error) long before training starts.
            let weights: u128 = layers.windows(2).map(|w| w[0] as u128 * w[1] as u128).sum();
            if weights > MAX_HIDDEN_WEIGHTS {
                return Err(field_error(
                    name,
                    format!("{layers:?} has {weights} weights between its hidden layers: at most {MAX_HIDDEN_WEIGHTS} per network (each worker keeps its own copy and gradients)"),
                ));
            }
        }
        Ok(())
    }

    /// The steps budget and PPO's settings.
    fn validate_budget(&self) -> Result<()> {
        let budget = self.steps > 0 || self.algo == Algo::Ppo;
        if self.steps > 0 && self.algo != Algo::Ppo && self.lr_schedule == LrSchedule::Linear {
            return Err(field_error(
                "lr_schedule",
                format!("{} with a steps budget (steps = {}) needs lr_schedule = constant: the linear schedule runs over the episodes", self.algo, self.steps),
            ));
        }
        if budget && matches!(self.curriculum, Curriculum::Linear | Curriculum::Steps) {
            return Err(field_error(
                "curriculum",
                format!("the {} curriculum runs over the episodes, but this run trains by steps: use constant or adaptive", self.curriculum),
            ));
        }
        if self.algo != Algo::Ppo {
            return Ok(());
        }
        let envs = self.workers * self.envs_per_worker;
        if let Some(steps) = self.steps_budget().filter(|&s| s < self.ppo_rollout as u64) {
            return Err(field_error(
                "steps",
                format!("{steps} steps are less than one rollout (ppo_rollout = {}): PPO would never update", self.ppo_rollout),
            ));
        }
        if self.ppo_rollout == 0 || !self.ppo_rollout.is_multiple_of(envs) {
            return Err(field_error(
                "ppo_rollout",
                format!("{} steps per update cannot be shared by the {envs} environments (workers × envs_per_worker): use a positive multiple of {envs}", self.ppo_rollout),
            ));
        }
        if self.ppo_epochs == 0 {
            return Err(field_error("ppo_epochs", "must be at least 1"));
        }
        if self.ppo_minibatches == 0 || self.ppo_minibatches > self.ppo_rollout {
            return Err(field_error(
                "ppo_minibatches",
                format!(
                    "must be 1..={} (the rollout's steps; a minibatch holds at least one), got {}",
                    self.ppo_rollout, self.ppo_minibatches
                ),
            ));
        }
        let positive = [
            ("ppo_clip", self.ppo_clip),
            ("adam_eps", self.adam_eps),
            ("norm_clip", self.norm_clip),
        ];
        if let Some((name, why)) = checks::first_not_positive(&positive) {
            return Err(field_error(name, why));
        }
        if let Some((name, why)) = checks::first_negative(&[("value_coef", self.value_coef)]) {
            return Err(field_error(name, why));
        }
        if !(self.gae_lambda.is_finite() && (0.0..=1.0).contains(&self.gae_lambda)) {
            return Err(field_error(
                "gae_lambda",
                format!("must lie in [0, 1], got {}", self.gae_lambda),
            ));
        }
        if self.hogwild {
            return Err(field_error(
                "hogwild",
                "PPO updates once per rollout from one thread: there is nothing to share without locks",
            ));
        }
        if self.planned_adversary > 0.0 {
            return Err(field_error(
                "planned_adversary",
                "the planned adversary plans against A3C's actor: not available with algo = ppo",
            ));
        }
        Ok(())
    }

    /// The checks of the robust-training options (population, action-robust, adaptive
    /// curriculum, domain randomisation, observation history).
    fn validate_methods(&self) -> Result<()> {
        if self.adversaries > MAX_ADVERSARIES {
            return Err(field_error(
                "adversaries",
                format!("at most {MAX_ADVERSARIES}, got {}", self.adversaries),
            ));
        }
        // Two workers (or environments) on one rig would both command and reset one rod.
        if crate::rig::is_rig(&self.env) && self.workers * self.envs_per_worker > 1 {
            return Err(field_error(
                if self.workers > 1 { "workers" } else { "envs_per_worker" },
                format!(
                    "a rig is one physical system, driven by one worker: train on {} with --workers 1 and envs_per_worker = 1 (got {} × {})",
                    self.env, self.workers, self.envs_per_worker
                ),
            ));
        }
        if self.adversaries > 1
            && self.has_adversary()
            && self.envs_per_worker > 1
            && self.algo != Algo::Ppo
        {
            return Err(field_error(
                "envs_per_worker",
                format!(
                    "{} environments per worker act with one adversary's weights, but a population of {} adversaries draws one per episode (use envs_per_worker = 1 with adversaries > 1)",
                    self.envs_per_worker, self.adversaries
                ),
            ));
        }
        if self.adversaries > 1 && !self.has_adversary() {
            return Err(field_error(
                "adversaries",
                format!(
                    "a population of {} needs adversaries (algo = ar-a3c, or adversary = learned)",
                    self.adversaries
                ),
            ));
        }
        if self.obs_history > 64 {
            return Err(field_error(
                "obs_history",
                format!("at most 64 observations, got {}", self.obs_history),
            ));
        }
        if !(self.alpha.is_finite() && (0.0..=1.0).contains(&self.alpha)) {
            return Err(field_error(
                "alpha",
                format!("must lie in [0, 1], got {}", self.alpha),
            ));
        }
        if !(self.planned_adversary.is_finite() && (0.0..=1.0).contains(&self.planned_adversary)) {
            return Err(field_error(
                "planned_adversary",
                format!("must lie in [0, 1], got {}", self.planned_adversary),
            ));
        }
        if self.planned_adversary > 0.0 {
            if let Some(why) = self.planned_adversary_unavailable() {
                return Err(field_error("planned_adversary", why));
            }
            if !(self.planned_difficulty.is_finite() && self.planned_difficulty > 0.0) {
                return Err(field_error(
                    "planned_difficulty",
                    format!(
                        "the planned adversary pushes in ±D·max_torque: D must be above 0, got {}",
                        self.planned_difficulty
                    ),
                ));
            }
            if self.plan_every == 0 {
                return Err(field_error("plan_every", "must be at least 1".to_string()));
            }
        }
        match self.adaptive_band[..] {
            [low, high] if low.is_finite() && high.is_finite() && low < high => {}
            [low, high] if low.is_finite() && high.is_finite() => {
                return Err(field_error(
                    "adaptive_band",
                    format!(
                        "[{low}, {high}] cannot be met: it must be [low, high] with low < high"
                    ),
                ))
            }
            _ => {
                return Err(field_error(
                    "adaptive_band",
                    format!(
                        "must be two finite numbers [low, high], got {:?}",
                        self.adaptive_band
                    ),
                ))
            }
        }
        if let Some((name, why)) =
            checks::first_not_positive(&[("adaptive_step", self.adaptive_step)])
        {
            return Err(field_error(name, why));
        }
        if self.curriculum == Curriculum::Adaptive && self.difficulty_start > self.difficulty {
            return Err(field_error(
                "difficulty_start",
                format!(
                    "the adaptive curriculum keeps D in [difficulty_start, difficulty], but {} > {}",
                    self.difficulty_start, self.difficulty
                ),
            ));
        }
        if self.action_robust != ActionRobust::None {
            if !self.has_adversary() {
                return Err(field_error(
                    "action_robust",
                    format!(
                        "{} needs an adversary (algo = ar-a3c, or adversary = learned)",
                        self.action_robust
                    ),
                ));
            }
            if self.curriculum != Curriculum::Constant {
                return Err(field_error(
                    "curriculum",
                    format!(
                        "action_robust = {} sets the adversary's strength with alpha, not D: use curriculum = constant",
                        self.action_robust
                    ),
                ));
            }
        }
        world::check_randomize(&self.randomize, &self.env, &self.physics)
            .map_err(|e| field_error("randomize", e))?;
        Ok(())
    }
}
