//! Training configuration: one struct, the paper's and the original code's defaults, each with
//! its source. A TOML file sets any field; unknown keys and invalid values are errors that name
//! the field.
//!
//! Sources: [paper] = Gu, Jia, Choset, *Adversary A3C for Robust RL* (ICLR 2018 workshop);
//! [code] = the authors' repository guzhaoyuan/epos2 (2017); [A3C] = Mnih et al. 2016;
//! [TF1] = TensorFlow 1 defaults the code relied on. See `../shared/PAPER.md`.

use crate::checks;
use crate::env::pendulum::PendulumConfig;
use crate::env::registry;
use crate::nn::Activation;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

/// Which algorithm to train.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Protagonist and adversary actor-critics, the adversary learning on −r [paper].
    ArA3c,
    /// Plain A3C: AR-A3C with no adversary (D = 0; it never acts or learns) [A3C].
    A3c,
}

/// How protagonist and adversary take turns learning.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// Both agents update from every batch: the paper's Algorithm 1.
    Simultaneous,
    /// Only the protagonist updates for `alternate_every` episodes, then only the adversary:
    /// what the original code did (and RARL's scheme). Both act throughout.
    Alternating,
}

/// How the adversary's difficulty evolves over training ("multi-level training", the paper's
/// future work).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Curriculum {
    /// D = `difficulty` throughout.
    Constant,
    /// D rises linearly from `difficulty_start` to `difficulty` over the episodes.
    Linear,
    /// D rises in `difficulty_levels` equal steps from `difficulty_start` to `difficulty`.
    Steps,
}

/// What the time limit means to the learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Truncation {
    /// Bootstrap from V(s') at the time limit: the state is not terminal (correct).
    Bootstrap,
    /// Treat step 200 as terminal (no bootstrap), as the original code did.
    Terminal,
}

macro_rules! kebab_enum_text {
    ($t:ty { $($v:ident = $s:literal),+ $(,)? }) => {
        impl FromStr for $t {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($s => Ok(<$t>::$v),)+
                    _ => Err(format!("`{s}` is not one of: {}", [$($s),+].join(", "))),
                }
            }
        }
        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(match self { $(<$t>::$v => $s,)+ })
            }
        }
    };
}
kebab_enum_text!(Algo { ArA3c = "ar-a3c", A3c = "a3c" });
kebab_enum_text!(Schedule { Simultaneous = "simultaneous", Alternating = "alternating" });
kebab_enum_text!(Curriculum { Constant = "constant", Linear = "linear", Steps = "steps" });
kebab_enum_text!(Truncation { Bootstrap = "bootstrap", Terminal = "terminal" });

/// Everything a training run depends on. `config.toml` in a run directory is this, resolved.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// `ar-a3c` (default) or `a3c`.
    pub algo: Algo,
    /// Environment name (`ara3c env list`). Default `pendulum-v1`, today's Gymnasium task, which
    /// is what users compare against; the paper's `pendulum-v0` differs only in integration order.
    pub env: String,
    /// Seed of every random stream (weights, actions, resets). Same seed + one worker ⇒ the same
    /// run, bit for bit.
    pub seed: u64,
    /// Episodes to train, over all workers. The paper trained 1500 in simulation [paper §4.4],
    /// but with the paper's learning rates 1500 episodes leave a deterministic policy near −220
    /// (measured over 5 seeds); 10 000 reach ≥ −200 reliably, in about 2 s on 2 cores.
    pub episodes: usize,
    /// Worker threads. Two, to match the rig's two pendulums [paper §4.1, code].
    pub workers: usize,
    /// Steps between updates of the global network (n of the n-step return) [code: 10].
    pub t_max: usize,
    /// Discount factor [code: 0.9].
    pub gamma: f64,
    /// Entropy bonus β [code: 0.01; A3C].
    pub entropy_beta: f64,
    /// Actor learning rate [code: 1e-4].
    pub actor_lr: f64,
    /// Critic learning rate [code: 1e-3].
    pub critic_lr: f64,
    /// RMSProp decay [TF1: 0.9].
    pub rmsprop_decay: f64,
    /// RMSProp ε [TF1: 1e-10].
    pub rmsprop_eps: f64,
    /// Clip each agent's gradient to this L2 norm before the update; 0 disables [not in the
    /// code; off by default].
    pub max_grad_norm: f64,
    /// Standard deviation of the initial weights [code: N(0, 0.1)].
    pub init_std: f64,
    /// Actor hidden layers [paper: 1×200].
    pub actor_hidden: Vec<usize>,
    /// Critic hidden layers [paper: 1×100].
    pub critic_hidden: Vec<usize>,
    /// Hidden activation [code: ReLU6].
    pub activation: Activation,
    /// Rewards are scaled to (r + reward_offset) / reward_scale for learning [code: (r + 8)/8];
    /// the adversary gets the negation. Reported returns are always the raw environment's.
    pub reward_offset: f64,
    pub reward_scale: f64,
    /// Time-limit handling [correct: bootstrap; code: terminal].
    pub truncation: Truncation,
    /// Update schedule [paper: simultaneous; code: alternating].
    pub schedule: Schedule,
    /// Episodes per turn in the alternating schedule [code: 20].
    pub alternate_every: usize,
    /// Difficulty D: the adversary's torque is bounded by ±D·max_torque [code: last used 0.2].
    /// With a curriculum it is the final difficulty.
    pub difficulty: f64,
    pub curriculum: Curriculum,
    /// Starting difficulty D₀ of a curriculum.
    pub difficulty_start: f64,
    /// Number of levels of the `steps` curriculum.
    pub difficulty_levels: usize,
    /// Train only the adversary against a fixed protagonist that plays its mean action: the
    /// best-response attack of `ara3c attack` (not in the paper).
    pub freeze_protagonist: bool,
    /// Episodes between checkpoints.
    pub checkpoint_every: usize,
    /// Physics of the environment (see `ara3c env list`).
    pub physics: PendulumConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            algo: Algo::ArA3c,
            env: "pendulum-v1".to_string(),
            seed: 0,
            episodes: 10_000,
            workers: 2,
            t_max: 10,
            gamma: 0.9,
            entropy_beta: 0.01,
            actor_lr: 1e-4,
            critic_lr: 1e-3,
            rmsprop_decay: 0.9,
            rmsprop_eps: 1e-10,
            max_grad_norm: 0.0,
            init_std: 0.1,
            actor_hidden: vec![200],
            critic_hidden: vec![100],
            activation: Activation::Relu6,
            reward_offset: 8.0,
            reward_scale: 8.0,
            truncation: Truncation::Bootstrap,
            schedule: Schedule::Simultaneous,
            alternate_every: 20,
            difficulty: 0.2,
            curriculum: Curriculum::Constant,
            difficulty_start: 0.0,
            difficulty_levels: 5,
            freeze_protagonist: false,
            checkpoint_every: 100,
            physics: PendulumConfig::default(),
        }
    }
}

fn field_error(field: &str, why: impl fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("invalid config field `{field}`: {why}")
}

impl TrainConfig {
    /// Reads a TOML file over the defaults. Unknown keys are errors.
    pub fn from_toml_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        Self::from_toml_str(&text).with_context(|| format!("config {}", path.display()))
    }

    pub fn from_toml_str(text: &str) -> Result<Self> {
        // toml's messages name the key and line; keep only their first line.
        toml::from_str(text).map_err(|e| {
            let msg = e.message().to_string();
            match e.span() {
                Some(span) => {
                    let line = text[..span.start].matches('\n').count() + 1;
                    anyhow::anyhow!("line {line}: {msg}")
                }
                None => anyhow::anyhow!("{msg}"),
            }
        })
    }

    /// Reads a TOML file as changes to `base` (not to the defaults): keys it sets replace
    /// `base`'s, tables merge key by key; unknown keys are still errors.
    pub fn from_toml_file_over(base: &TrainConfig, path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        // Checked on its own first, so that errors name the file's own lines.
        Self::from_toml_str(&text).with_context(|| format!("config {}", path.display()))?;
        let overlay: toml::Table = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("config {}: {}", path.display(), e.message()))?;
        let mut merged = toml::Table::try_from(base).expect("a TrainConfig always serialises");
        fn merge(into: &mut toml::Table, from: toml::Table) {
            for (k, v) in from {
                match (into.get_mut(&k), v) {
                    (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
                    (_, v) => {
                        into.insert(k, v);
                    }
                }
            }
        }
        merge(&mut merged, overlay);
        Self::from_toml_str(&toml::to_string(&merged)?)
            .with_context(|| format!("config {}", path.display()))
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a TrainConfig always serialises")
    }

    /// Checks every field; the error names the first invalid one and says what is allowed.
    pub fn validate(&self) -> Result<()> {
        registry::check_name(&self.env).map_err(|e| field_error("env", e))?;
        self.physics
            .validate()
            .map_err(|e| field_error("physics", e))?;
        let positive_int = [
            ("episodes", self.episodes),
            ("workers", self.workers),
            ("t_max", self.t_max),
            ("alternate_every", self.alternate_every),
            ("difficulty_levels", self.difficulty_levels),
            ("checkpoint_every", self.checkpoint_every),
        ];
        for (name, v) in positive_int {
            if v == 0 {
                return Err(field_error(name, "must be at least 1"));
            }
        }
        if self.workers > 256 {
            return Err(field_error("workers", "at most 256 threads"));
        }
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
        }
        Ok(())
    }

    /// Whether an adversary acts and learns in this run.
    pub fn has_adversary(&self) -> bool {
        self.algo == Algo::ArA3c
    }

    /// Scaled reward the protagonist learns from; the adversary learns from its negation.
    pub fn scale_reward(&self, r: f64) -> f64 {
        (r + self.reward_offset) / self.reward_scale
    }
}

/// Checks that a resumed run keeps everything but its length: resuming with other settings
/// would silently produce a run no config describes.
pub fn check_resume_compatible(saved: &TrainConfig, requested: &TrainConfig) -> Result<()> {
    let mut a = saved.clone();
    a.episodes = requested.episodes;
    if &a != requested {
        bail!("the resumed run's settings differ from its config.toml; only --episodes may change on --resume");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip_through_toml() {
        let cfg = TrainConfig::default();
        cfg.validate().unwrap();
        let back = TrainConfig::from_toml_str(&cfg.to_toml()).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn a_file_over_a_base_changes_only_what_it_sets() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("over.toml");
        std::fs::write(&path, "difficulty = 0.4\n[physics]\nend_mass = 0.02\n").unwrap();
        let base = TrainConfig {
            env: "pendulum-v0".into(),
            gamma: 0.8,
            ..Default::default()
        };
        let cfg = TrainConfig::from_toml_file_over(&base, &path).unwrap();
        assert_eq!(
            (cfg.env.as_str(), cfg.gamma, cfg.difficulty),
            ("pendulum-v0", 0.8, 0.4)
        );
        assert_eq!((cfg.physics.end_mass, cfg.physics.m), (0.02, 1.0));
        std::fs::write(&path, "\nbogus = 1\n").unwrap();
        let err = format!(
            "{:#}",
            TrainConfig::from_toml_file_over(&base, &path).unwrap_err()
        );
        assert!(err.contains("line 2") && err.contains("bogus"), "{err}");
    }

    #[test]
    fn unknown_keys_and_bad_values_name_the_field() {
        let err = TrainConfig::from_toml_str("episodez = 3")
            .unwrap_err()
            .to_string();
        assert!(err.contains("episodez"), "{err}");
        let err = TrainConfig::from_toml_str("[physics]\nmass = 3")
            .unwrap_err()
            .to_string();
        assert!(err.contains("mass"), "{err}");
        for (toml, field) in [
            ("workers = 0", "workers"),
            ("actor_lr = -1e-4", "actor_lr"),
            ("gamma = 1.5", "gamma"),
            ("critic_lr = nan", "critic_lr"),
            ("difficulty = -0.1", "difficulty"),
            ("env = \"cartpole\"", "env"),
            ("actor_hidden = [200, 0]", "actor_hidden"),
            ("[physics]\nm = 0", "physics"),
        ] {
            let cfg = TrainConfig::from_toml_str(toml).unwrap();
            let err = cfg.validate().unwrap_err().to_string();
            assert!(err.contains(field), "{toml}: {err}");
        }
    }
}
