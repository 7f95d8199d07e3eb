//! Training configuration: one struct, the paper's and the original code's defaults, each with
//! its source. A TOML file sets any field; unknown keys and invalid values are errors that name
//! the field.
//!
//! Sources: [paper] = Gu, Jia, Choset, *Adversary A3C for Robust RL* (ICLR 2018 workshop);
//! [code] = the authors' repository guzhaoyuan/epos2 (2017); [A3C] = Mnih et al. 2016;
//! [TF1] = TensorFlow 1 defaults the code relied on. See `../shared/PAPER.md`.

use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::randomize::Randomize;
use crate::fields::{self, Field, Kind};
use crate::nn::Activation;
use crate::world;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

mod validate;

/// Which algorithm to train.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Protagonist and adversary actor-critics, the adversary learning on −r [paper].
    ArA3c,
    /// Plain A3C: AR-A3C with no adversary (D = 0; it never acts or learns) [A3C].
    A3c,
    /// PPO with the clipped surrogate (Schulman et al. 2017), CleanRL's
    /// `ppo_continuous_action` settings; with `adversary = learned` the adversary learns by PPO
    /// on the same rollouts ("AR-PPO").
    Ppo,
}

/// Whether a learned adversary plays, apart from which learner trains: `auto` is the
/// algorithm's own (AR-A3C has one, A3C none); `learned` or `none` sets it for any algorithm,
/// so `algo = "a3c"` with `adversary = "learned"` is AR-A3C.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AdversaryChoice {
    Auto,
    Learned,
    None,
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
    /// D starts at `difficulty_start` and moves by `adaptive_step` after every episode: up while
    /// the moving average of the protagonist's return is above `adaptive_band`, down while it is
    /// below, clamped to [`difficulty_start`, `difficulty`] (see `algo::schedule::adapt`).
    Adaptive,
}

/// Action-robust training (Tessler, Efroni, Mannor 2019, "Action Robust Reinforcement Learning
/// and Applications in Continuous Control"): the adversary acts in the protagonist's action
/// space and its action is mixed into the one applied, instead of pushing through the
/// environment's adversary channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionRobust {
    /// The adversary (if any) pushes through the environment, bounded by D·max_torque.
    None,
    /// Probabilistic robust MDP: with probability `alpha` the adversary's action replaces the
    /// protagonist's on that step.
    Pr,
    /// Noisy robust MDP: the applied action is (1 − alpha)·a + alpha·ā on every step.
    Nr,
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

kebab_enum_text!(Algo { ArA3c = "ar-a3c", A3c = "a3c", Ppo = "ppo" });
kebab_enum_text!(AdversaryChoice { Auto = "auto", Learned = "learned", None = "none" });
kebab_enum_text!(Schedule { Simultaneous = "simultaneous", Alternating = "alternating" });
kebab_enum_text!(Curriculum {
    Constant = "constant",
    Linear = "linear",
    Steps = "steps",
    Adaptive = "adaptive"
});
kebab_enum_text!(ActionRobust { None = "none", Pr = "pr", Nr = "nr" });
kebab_enum_text!(Truncation { Bootstrap = "bootstrap", Terminal = "terminal" });
kebab_enum_text!(LrSchedule { Constant = "constant", Linear = "linear" });
kebab_enum_text!(SelectOn { Clean = "clean", Adversary = "adversary", Random = "random" });

/// How the learning rates of both agents' networks change over the run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LrSchedule {
    /// The configured rates throughout (the paper's and the original code's).
    Constant,
    /// lr · (1 − episode / episodes), evaluated at the episode a batch belongs to: linear to zero
    /// over the run, as in Mnih et al. 2016. A pure function of the episode index, so a resumed
    /// run follows the same schedule (as long as `episodes` is unchanged).
    Linear,
}

/// Which evaluation during training decides the best policy (`best.safetensors`). Each name is
/// one evaluation setting of the protagonist, always played on its mean; the clean evaluation is
/// recorded beside it in `evals.csv` whatever is selected on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SelectOn {
    /// No adversary, D = 0: the ordinary return.
    Clean,
    /// Against the run's own co-trained adversary (its snapshot at the same moment), at the
    /// run's final D (AR-A3C only).
    Adversary,
    /// Against a uniformly random disturbance in ±D·max_torque, at the run's D.
    Random,
}

/// Declares a config struct whose fields are each written once: doc comment (its first line is
/// the flag's help; the lines after give the reasoning and the source), name, type, default and
/// [`Kind`] (`NoFlag` for a field the command line does not set on its own, e.g. a table).
/// Generates the struct (serde, unknown keys refused, missing keys defaulted), its `Default`,
/// and `fields()`, the table from which the command line derives the flags.
///
/// Why a macro: the struct, its defaults and the flags were three parallel lists that had to be
/// kept in step by hand; now a field added here is in the TOML, the defaults and the CLI.
macro_rules! config_struct {
    (
        $(#[$meta:meta])*
        pub struct $name:ident {
            $(
                #[doc = $help:literal]
                $(#[doc = $doc:literal])*
                $field:ident : $ty:ty = $default:expr, $kind:ident;
            )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $(
                #[doc = $help]
                $(#[doc = $doc])*
                pub $field: $ty,
            )*
        }

        impl Default for $name {
            fn default() -> Self {
                $name {
                    $($field: $default,)*
                }
            }
        }

        impl $name {
            /// Every field that has a flag: name, kind, default (as flag text) and one-line help.
            // Built by pushing: a field without a flag (`NoFlag`) pushes nothing.
            #[allow(clippy::vec_init_then_push)]
            pub fn fields() -> Vec<Field> {
                let defaults =
                    toml::Table::try_from(Self::default()).expect("the defaults serialise");
                let mut fields = Vec::new();
                $( config_struct!(@field fields, defaults, $field, $kind, $help); )*
                fields
            }
        }
    };
    (@field $fields:ident, $defaults:ident, $field:ident, NoFlag, $help:literal) => {};
    (@field $fields:ident, $defaults:ident, $field:ident, $kind:ident, $help:literal) => {
        $fields.push(Field::new(
            stringify!($field),
            Kind::$kind,
            flag_text(&$defaults[stringify!($field)]),
            $help.trim().trim_end_matches('.'),
        ));
    };
}

/// A TOML value as it is written on the command line (`200,100`, `none` for an empty list).
fn flag_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Float(f) => format!("{f:?}"),
        toml::Value::Array(items) if items.is_empty() => "none".to_string(),
        toml::Value::Array(items) => items.iter().map(flag_text).collect::<Vec<_>>().join(","),
        other => other.to_string(),
    }
}

config_struct! {
    /// Everything a training run depends on. `config.toml` in a run directory is this, resolved.
    pub struct TrainConfig {
        /// Algorithm: ar-a3c (protagonist + adversary), a3c (no adversary) or ppo.
        ///
        /// AR-A3C is the paper's; A3C is AR-A3C with the adversary absent [A3C]; PPO is
        /// CleanRL's `ppo_continuous_action` (its settings are applied to the fields below that
        /// the run does not set: see `algo::ppo::DEFAULTS`).
        algo: Algo = Algo::ArA3c, Text;
        /// Learned adversary: auto (the algorithm's: ar-a3c has one, a3c none) | learned | none.
        ///
        /// The adversary is not part of the learner: any algorithm trains with or without one
        /// (`--algo a3c --adversary learned` is AR-A3C, bit for bit; `--algo ar-a3c --adversary
        /// none` is A3C). The other disturbers (population, action-robust, planned,
        /// randomisation) have their own fields.
        adversary: AdversaryChoice = AdversaryChoice::Auto, Text;
        /// Environment (see `ara3c env list`).
        ///
        /// Default `pendulum-v1`, today's Gymnasium task, which is what users compare against;
        /// the paper's `pendulum-v0` differs only in integration order.
        env: String = "pendulum-v1".to_string(), Text;
        /// Seed of every random stream (weights, actions, resets).
        ///
        /// Same seed + one worker ⇒ the same run, bit for bit.
        seed: u64 = 0, Int;
        /// Episodes to train, over all workers.
        ///
        /// The paper trained 1500 in simulation [paper §4.4], but with the paper's learning
        /// rates 1500 episodes leave a deterministic policy near −220 (measured over 5 seeds);
        /// 10 000 reach ≥ −200 reliably, in about 2 s on 2 cores.
        episodes: usize = 10_000, Int;
        /// Environment steps to train, over all environments (0 = `episodes` decides).
        ///
        /// PPO trains by steps (1 000 000 when 0, CleanRL's `total_timesteps`); A3C by
        /// episodes unless this is set (then the curriculum and the learning rate must not
        /// depend on the episode count).
        steps: u64 = 0, Int;
        /// Worker threads.
        ///
        /// Two, to match the rig's two pendulums [paper §4.1, code].
        workers: usize = 2, Int;
        /// Environments each worker steps at once (k).
        ///
        /// A worker plays k episodes side by side, acts on their k observations in one pass
        /// (a small matrix product instead of k vector products) and updates from the k·t_max
        /// steps of a batch at once: fewer, larger updates, and fewer visits to the global
        /// network's locks. 1 is the paper's worker, bit for bit [not in the paper; cf. the
        /// vectorised environments of A2C/PAAC, Clemente et al. 2017].
        envs_per_worker: usize = 1, Int;
        /// Update the global network without locks (Hogwild).
        ///
        /// Workers apply their RMSProp steps to the shared weights and accumulators at the
        /// same time, as the original A3C did ("without locking" [Mnih et al. 2016, §4],
        /// after Hogwild!, Recht et al. 2011); an update may build on weights another worker
        /// is writing, and a checkpoint may hold part of one. Off: each agent's update holds
        /// its lock, as the paper's code did [code]. With one worker both are the same run bit
        /// for bit. Measured effect: docs/performance.md (Hogwild).
        hogwild: bool = false, Bool;
        /// Steps between updates of the global network (n of the n-step return).
        ///
        /// [code: 10]
        t_max: usize = 10, Int;
        /// Discount factor.
        ///
        /// [code: 0.9]
        gamma: f64 = 0.9, Float;
        /// Entropy bonus beta.
        ///
        /// [code: 0.01; A3C]
        entropy_beta: f64 = 0.01, Float;
        /// Actor learning rate.
        ///
        /// [code: 1e-4]
        actor_lr: f64 = 1e-4, Float;
        /// Critic learning rate.
        ///
        /// [code: 1e-3]
        critic_lr: f64 = 1e-3, Float;
        /// RMSProp decay.
        ///
        /// [TF1: 0.9]
        rmsprop_decay: f64 = 0.9, Float;
        /// RMSProp epsilon.
        ///
        /// [TF1: 1e-10]
        rmsprop_eps: f64 = 1e-10, Float;
        /// Clip each agent's gradient to this L2 norm before the update (0 = off).
        ///
        /// [not in the code; off by default]
        max_grad_norm: f64 = 0.0, Float;
        /// Standard deviation of the initial weights.
        ///
        /// [code: N(0, 0.1)]
        init_std: f64 = 0.1, Float;
        /// Actor hidden layers, e.g. 200 or 64,64 (none = no hidden layer).
        ///
        /// [paper: 1×200]
        actor_hidden: Vec<usize> = vec![200], IntList;
        /// Critic hidden layers, e.g. 100.
        ///
        /// [paper: 1×100]
        critic_hidden: Vec<usize> = vec![100], IntList;
        /// Hidden activation: relu6 | relu | tanh.
        ///
        /// [code: ReLU6]
        activation: Activation = Activation::Relu6, Text;
        /// Learning reward = (r + reward_offset) / reward_scale.
        ///
        /// [code: (r + 8)/8]; the adversary gets the negation. Reported returns are always the
        /// raw environment's.
        reward_offset: f64 = 8.0, Float;
        /// Divisor of the learning reward (see reward_offset).
        ///
        /// [code: 8]
        reward_scale: f64 = 8.0, Float;
        /// Time-limit handling: bootstrap (correct) | terminal (the original code).
        ///
        /// [correct: bootstrap; code: terminal]
        truncation: Truncation = Truncation::Bootstrap, Text;
        /// Update schedule: simultaneous (the paper) | alternating (the original code).
        ///
        /// [paper: simultaneous; code: alternating]
        schedule: Schedule = Schedule::Simultaneous, Text;
        /// Episodes per turn of the alternating schedule.
        ///
        /// [code: 20]
        alternate_every: usize = 20, Int;
        /// Difficulty D: the adversary's torque is bounded by ±D·max_torque (final D of a curriculum).
        ///
        /// [code: last used 0.2]
        difficulty: f64 = 0.2, Float;
        /// Difficulty curriculum: constant | linear | steps | adaptive.
        ///
        /// "Multi-level training", the paper's future work; `adaptive` steers D from the
        /// protagonist's recent return toward `adaptive_band`.
        curriculum: Curriculum = Curriculum::Constant, Text;
        /// Starting difficulty D0 of a curriculum.
        difficulty_start: f64 = 0.0, Float;
        /// Levels of the steps curriculum.
        difficulty_levels: usize = 5, Int;
        /// Target band LOW,HIGH of the moving average of the raw return (adaptive curriculum).
        ///
        /// Above HIGH the task is too easy and D rises, below LOW it falls: the adversary stays
        /// "challenging yet solvable". The default suits the pendulum (a balanced swing-up scores
        /// about −150; −400 is a swing-up that barely holds).
        adaptive_band: Vec<f64> = vec![-400.0, -200.0], Range;
        /// Change of D per episode outside the band (adaptive curriculum).
        adaptive_step: f64 = 0.01, Float;
        /// Adversaries in the population: one drawn per episode, each learning from its own episodes.
        ///
        /// RAP (Vinitsky et al. 2020). 1 = the single adversary of AR-A3C. Agents are named
        /// `adversary`, `adversary1`, …; the policy file's `adversary` is the first.
        adversaries: usize = 1, Int;
        /// Action-robust training: none | pr (the adversary's action replaces, with probability alpha) | nr (blend).
        ///
        /// Tessler et al. 2019. Under pr/nr the adversary acts in the protagonist's action space
        /// (bound = max torque), alpha sets its strength and D is not used.
        action_robust: ActionRobust = ActionRobust::None, Text;
        /// Strength alpha of action-robust training, in [0, 1].
        ///
        /// [Tessler et al. 2019: 0.1]
        alpha: f64 = 0.1, Float;
        /// Probability per episode that the planned adversary pushes instead of the learned one (pendulums; 0 = off).
        ///
        /// The planned adversary is the card's planned attacker (`experiments::oracle`): a
        /// dynamic-programming best response to the current protagonist, pushing in ±D·max_torque
        /// at the config's D, re-planned every `plan_every` episodes. A learned adversary does
        /// not learn from an episode it did not play [not in the paper: adversarial training
        /// against the strongest attack, as in Madry et al. 2018].
        planned_adversary: f64 = 0.0, Float;
        /// Episodes between re-plans of the planned adversary against the current protagonist.
        plan_every: usize = 500, Int;
        /// Difficulty D of the planned adversary's pushes (its own, whatever the curriculum does with the learned one's).
        ///
        /// [paper: D = 0.2, the difficulty of its simulation results; also the card's attack]
        planned_difficulty: f64 = 0.2, Float;
        /// Observations stacked for the agents (the last k, newest first; 1 = no history).
        ///
        /// Lets a policy infer the dynamics it is in under `[randomize]`; recorded in the policy
        /// file, so evaluation stacks the same way.
        obs_history: usize = 1, Int;
        /// Train only the adversary against a fixed protagonist playing its mean (`ara3c attack` does this for you).
        ///
        /// The best-response attack (not in the paper).
        freeze_protagonist: bool = false, Bool;
        /// Learning-rate schedule of both agents: constant | linear (to zero over the run).
        ///
        /// [code: constant; A3C: linear annealing to 0]. Linear: lr·(1 − episode/episodes) at
        /// the episode of each batch, for the actor and the critic, protagonist and adversary.
        /// Default linear: over 10 seeds of `--algo a3c` the final policy scored ≥ −200 in 10
        /// with linear and 7 with constant (README, "Training that ends on a good policy"). The
        /// paper's settings (`--preset paper`, `reproduce`) and the robust preset, as measured by
        /// the robustness study, keep constant.
        lr_schedule: LrSchedule = LrSchedule::Linear, Text;
        /// Train only the protagonist: the adversary acts but does not learn.
        ///
        /// [code: rig fine-tuning updated only the protagonist]. The fine-tuning preset
        /// (`ara3c train --init-from RUN`) sets it.
        freeze_adversary: bool = false, Bool;
        /// Episodes at the start of the run in which the adversary does not act (D = 0) nor learn.
        ///
        /// [code: rig fine-tuning kept the adversary off for its first 100 episodes]
        adversary_start: usize = 0, Int;
        /// A run directory whose trained agents this run starts from (fine-tuning); empty = fresh weights.
        ///
        /// The origin's final checkpoint weights (protagonist, and the adversaries it has) are
        /// loaded, with fresh optimiser state; the networks must have the same shapes. Sim-to-real
        /// fine-tuning [paper §4.4: 1500 episodes in simulation, then 300 on the rig].
        init_from: String = String::new(), Text;
        /// Episodes between evaluations of the protagonist during training (0 = none).
        ///
        /// Deterministic (μ), on the evaluation's own seed stream, of a snapshot taken at the
        /// watermark; results go to evals.csv and the best policy so far to best.safetensors
        /// (like Stable-Baselines3's `EvalCallback`).
        eval_every: usize = 0, Int;
        /// Episodes of each evaluation during training.
        ///
        /// The same initial states every time (common random numbers), so evaluations compare
        /// snapshots, not draws; kept small because it runs on the run loop's thread.
        eval_episodes: usize = 50, Int;
        /// The evaluation that picks the best policy: clean | adversary (its own, at D) | random (at D).
        ///
        /// Selecting on the clean return alone can pick a brittle policy: one that happens to
        /// score well unperturbed but collapses under the disturbance it was trained against.
        select_on: SelectOn = SelectOn::Clean, Text;
        /// Episodes between checkpoints.
        checkpoint_every: usize = 100, Int;
        /// Also write TensorBoard event files into this directory (returns, moving average, difficulty, losses, entropy, steps/s).
        ///
        /// Watch with `tensorboard --logdir DIR`. Empty (the default): none. A relative path is
        /// relative to the working directory. An output, not a setting of the training: it may
        /// be added or changed on `--resume` (the resumed session's file tells TensorBoard to
        /// drop what the first wrote past the checkpoint). See `run::tensorboard`.
        tensorboard: String = String::new(), Dir;
        /// Environment failures in a row (a lost connection) after which a worker stops the run, its checkpoint saved.
        ///
        /// Each failure (`EnvError::Connection`, e.g. a dm_env_rpc server that died) discards
        /// the worker's batch and episode in progress, waits (100 ms doubling, at most 5 s) and
        /// reconnects with the next reset; a finished episode resets the count. 10 rides out a
        /// restarting server (each reconnecting reset itself retries for about 3 s) without
        /// hanging for minutes on one that is gone.
        max_env_failures: usize = 10, Int;
        /// PPO: environment steps per update, over all environments.
        ///
        /// [CleanRL: num_steps 2048 × num_envs 1]. The environments are workers ×
        /// envs_per_worker; each plays ppo_rollout / environments steps per update.
        ppo_rollout: usize = 2048, Int;
        /// PPO: passes over each rollout.
        ///
        /// [CleanRL: update_epochs 10]
        ppo_epochs: usize = 10, Int;
        /// PPO: minibatches each pass is split into.
        ///
        /// [CleanRL: num_minibatches 32, i.e. 64 samples each]
        ppo_minibatches: usize = 32, Int;
        /// PPO: clip range epsilon of the probability ratio (and of the value, if clipped).
        ///
        /// [CleanRL: clip_coef 0.2]
        ppo_clip: f64 = 0.2, Float;
        /// PPO: clip the value function's change like the ratio's.
        ///
        /// [CleanRL: clip_vloss True]
        ppo_clip_value: bool = true, Bool;
        /// PPO: weight of the value loss.
        ///
        /// [CleanRL: vf_coef 0.5]
        value_coef: f64 = 0.5, Float;
        /// PPO: lambda of generalised advantage estimation.
        ///
        /// [CleanRL: gae_lambda 0.95]
        gae_lambda: f64 = 0.95, Float;
        /// PPO: normalise the advantages of each minibatch.
        ///
        /// [CleanRL: norm_adv True]
        normalize_advantages: bool = true, Bool;
        /// PPO: Adam's epsilon.
        ///
        /// [CleanRL: eps 1e-5]
        adam_eps: f64 = 1e-5, Float;
        /// PPO: normalise observations by running statistics, kept in the policy.
        ///
        /// [CleanRL: gym.wrappers.NormalizeObservation, clipped to ±10]. The statistics are
        /// saved in the policy file and applied by eval, the card, Python and the ONNX export.
        normalize_obs: bool = true, Bool;
        /// PPO: scale rewards by the running discounted return's standard deviation.
        ///
        /// [CleanRL: gym.wrappers.NormalizeReward, clipped to ±10]
        normalize_reward: bool = true, Bool;
        /// PPO: bound of the normalised observations and rewards.
        ///
        /// [CleanRL: 10]
        norm_clip: f64 = 10.0, Float;
        /// The environment's own parameters (see `ara3c env list`).
        ///
        /// A table passed to the environment unread; keys not set take the environment's
        /// defaults. Its flags are the environment's own (the physics flags).
        physics: EnvParams = EnvParams::default(), NoFlag;
        /// Noise, delays and an impact, applied as wrappers over the environment.
        ///
        /// A table; its flags are the perturbation flags.
        perturb: Perturbations = Perturbations::default(), NoFlag;
        /// Domain randomisation: environment parameters drawn uniformly per episode, e.g. `m = [0.5, 2.0]`.
        ///
        /// A table from a float parameter of the environment (see `ara3c env list`) to its
        /// range [low, high]; drawn from the episode's random stream over `[physics]`.
        randomize: Randomize = Randomize::default(), NoFlag;
    }
}

/// The most weights between the hidden layers of one network (20 million: e.g. [4096, 4096]
/// fits, [65536, 65536] does not).
pub const MAX_HIDDEN_WEIGHTS: u128 = 20_000_000;

/// The largest population of adversaries.
pub const MAX_ADVERSARIES: usize = 16;

pub(crate) fn field_error(field: &str, why: impl fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("invalid config field `{field}`: {why}")
}

/// Serde's Rust type names (`expected usize`) in the words a config's author uses.
fn plain_type_names(msg: &str) -> String {
    ["usize", "u64", "u32", "u16", "u8"]
        .iter()
        .fold(msg.to_string(), |m, t| {
            m.replace(
                &format!("expected {t}"),
                "expected a whole number (0 or more)",
            )
        })
        .replace("expected f64", "expected a number")
        .replace("expected f32", "expected a number")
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
            let msg = plain_type_names(e.message().trim());
            match e.span() {
                Some(span) => {
                    let line = text[..span.start].matches('\n').count() + 1;
                    // Serde names the type it wanted, not the field: name the line's key.
                    let key = text
                        .lines()
                        .nth(line - 1)
                        .and_then(|l| l.split_once('='))
                        .map(|(k, _)| k.trim())
                        .filter(|k| !k.is_empty() && !msg.contains(&format!("`{k}`")));
                    match key {
                        Some(k) => anyhow::anyhow!("line {line}: `{k}`: {msg}"),
                        None => anyhow::anyhow!("line {line}: {msg}"),
                    }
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
        base.with_overrides(overlay)
            .with_context(|| format!("config {}", path.display()))
    }

    /// This config with the keys of `overrides` replaced (tables merge key by key), e.g. the
    /// flags given on the command line. Serde checks the result as it checks a file: an unknown
    /// key or a value of the wrong type is an error that names the key.
    pub fn with_overrides(&self, overrides: toml::Table) -> Result<Self> {
        self.check_seed()?;
        let apply = |overrides: toml::Table| -> Result<Self, String> {
            let mut merged = toml::Table::try_from(self).expect("a checked TrainConfig serialises");
            fields::merge(&mut merged, overrides);
            merged
                .try_into()
                .map_err(|e: toml::de::Error| plain_type_names(e.message().trim()))
        };
        apply(overrides.clone()).map_err(|why| {
            // Serde's message on a table says what is wrong but not where: find the key.
            let single =
                |k: &String, v: &toml::Value| toml::Table::from_iter([(k.clone(), v.clone())]);
            match overrides.iter().find(|(k, v)| apply(single(k, v)).is_err()) {
                Some((key, _)) => field_error(key, why),
                None => anyhow::anyhow!("{why}"),
            }
        })
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a TrainConfig always serialises")
    }

    /// Why the planned adversary cannot play in this config, if it cannot: an environment the
    /// oracle cannot plan, several environments per worker, or action-robust training. What
    /// [`TrainConfig::validate`] refuses, and where a preset leaves its planned adversary out.
    pub fn planned_adversary_unavailable(&self) -> Option<String> {
        if !crate::planning::Oracle::can_plan(&self.env, &self.physics) {
            Some(format!(
                "the planned adversary plans local pendulums (pendulum-v1, pendulum-v0), not {}",
                self.env
            ))
        } else if self.envs_per_worker != 1 {
            Some(format!(
                "needs envs_per_worker = 1, got {}",
                self.envs_per_worker
            ))
        } else if self.action_robust != ActionRobust::None {
            Some(format!(
                "pushes through the adversary's torque, which action_robust = {} replaces: use one or the other",
                self.action_robust
            ))
        } else {
            None
        }
    }

    /// Whether an adversary acts and learns in this run.
    pub fn has_adversary(&self) -> bool {
        match self.adversary {
            AdversaryChoice::Auto => self.algo == Algo::ArA3c,
            AdversaryChoice::Learned => true,
            AdversaryChoice::None => false,
        }
    }

    /// TOML integers are signed 64-bit: a larger seed cannot be written into `config.toml`.
    fn check_seed(&self) -> Result<()> {
        if self.seed > i64::MAX as u64 {
            return Err(field_error(
                "seed",
                format!(
                    "{} is too large: at most {} (config files hold signed 64-bit integers)",
                    self.seed,
                    i64::MAX
                ),
            ));
        }
        Ok(())
    }

    /// This config with the environment's parameters resolved (every default filled in), as a
    /// run directory records it.
    pub fn resolved(&self) -> Result<Self> {
        let physics =
            world::resolve(&self.env, &self.physics).map_err(|e| field_error("physics", e))?;
        Ok(TrainConfig {
            physics,
            ..self.clone()
        })
    }

    /// Scaled reward the protagonist learns from; the adversary learns from its negation.
    /// The run's budget in environment steps: `steps`, or PPO's 1 000 000 (CleanRL's
    /// `total_timesteps`) when 0; None when `episodes` decides.
    pub fn steps_budget(&self) -> Option<u64> {
        match (self.steps, self.algo) {
            (0, Algo::Ppo) => Some(1_000_000),
            (0, _) => None,
            (s, _) => Some(s),
        }
    }

    /// Whether a run at (`next_episode`, `global_steps`) has trained all it was asked to.
    pub fn finished(&self, next_episode: usize, global_steps: u64) -> bool {
        match self.steps_budget() {
            Some(s) => global_steps >= s,
            None => next_episode >= self.episodes,
        }
    }

    pub fn scale_reward(&self, r: f64) -> f64 {
        (r + self.reward_offset) / self.reward_scale
    }
}

/// Checks that a resumed run keeps everything but its length: resuming with other settings
/// would silently produce a run no config describes. Both sides are compared resolved (every
/// environment default filled in), and the error names each field that differs.
pub fn check_resume_compatible(saved: &TrainConfig, requested: &TrainConfig) -> Result<()> {
    let changed = changed_settings(saved, requested)?;
    if changed.is_empty() {
        return Ok(());
    }
    bail!(
        "the resumed run's settings differ from its config.toml ({}); only --episodes, --steps (and --tensorboard, --max-env-failures) may change on --resume",
        changed.join(", ")
    );
}

/// The settings that differ between a saved run and a requested one, as `key (saved →
/// requested)`, apart from what a resume may change (the length, the TensorBoard directory, the
/// patience with the environment); empty when the two compute the same run.
pub fn changed_settings(saved: &TrainConfig, requested: &TrainConfig) -> Result<Vec<String>> {
    let mut a = saved.resolved()?;
    let b = requested.resolved()?;
    a.episodes = b.episodes;
    a.steps = b.steps;
    // Where the TensorBoard files go changes nothing the run computes.
    a.tensorboard.clone_from(&b.tensorboard);
    // How patient a run is with its environment changes nothing it learns.
    a.max_env_failures = b.max_env_failures;
    let mut changed = vec![];
    if a != b {
        let (ta, tb) = (
            toml::Table::try_from(&a).expect("a TrainConfig always serialises"),
            toml::Table::try_from(&b).expect("a TrainConfig always serialises"),
        );
        diff_tables("", &ta, &tb, &mut changed);
    }
    Ok(changed)
}

/// `key (saved → requested)` for every key whose value differs, sub-tables key by key.
fn diff_tables(prefix: &str, a: &toml::Table, b: &toml::Table, out: &mut Vec<String>) {
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    for k in keys {
        let name = format!("{prefix}{k}");
        match (a.get(k), b.get(k)) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                diff_tables(&format!("{name}."), x, y, out)
            }
            (x, y) if x != y => {
                let show =
                    |v: Option<&toml::Value>| v.map_or("unset".to_string(), |v| v.to_string());
                out.push(format!("{name}: {} -> {}", show(x), show(y)));
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests;
