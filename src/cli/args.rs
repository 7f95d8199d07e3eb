//! Flags shared by several commands: the physics of the environment and the training config.

use super::options::apply_flags;
use super::options::PhysicsArgs;
use ara3c::nn::Activation;
use ara3c::run::config::{Algo, Curriculum, Schedule, TrainConfig, Truncation};
use clap::Args;

/// Hidden layer sizes on the command line: `200`, `64,64`, or `none`.
#[derive(Clone, Debug, PartialEq)]
pub struct Layers(pub Vec<usize>);

impl std::str::FromStr for Layers {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.trim().is_empty() || s.trim() == "none" {
            return Ok(Layers(vec![]));
        }
        s.split(',')
            .map(|x| x.trim().parse::<usize>())
            .collect::<Result<Vec<_>, _>>()
            .map(Layers)
            .map_err(|_| {
                format!("`{s}` is not a comma-separated list of layer sizes, e.g. 200 or 64,64")
            })
    }
}

/// Every field of the training config as a flag.
#[derive(Args, Clone, Debug, Default)]
pub struct TrainArgs {
    /// ar-a3c (protagonist + adversary) or a3c (no adversary).
    #[arg(long, allow_negative_numbers = true)]
    pub algo: Option<Algo>,
    /// Environment (see `ara3c env list`).
    #[arg(long, allow_negative_numbers = true)]
    pub env: Option<String>,
    /// Seed of every random stream.
    #[arg(long, allow_negative_numbers = true)]
    pub seed: Option<u64>,
    /// Episodes to train, over all workers.
    #[arg(long, allow_negative_numbers = true)]
    pub episodes: Option<usize>,
    /// Worker threads.
    #[arg(long, allow_negative_numbers = true)]
    pub workers: Option<usize>,
    /// Steps between global updates (n-step return).
    #[arg(long, allow_negative_numbers = true)]
    pub t_max: Option<usize>,
    /// Discount factor.
    #[arg(long, allow_negative_numbers = true)]
    pub gamma: Option<f64>,
    /// Entropy bonus beta.
    #[arg(long, allow_negative_numbers = true)]
    pub entropy_beta: Option<f64>,
    /// Actor learning rate.
    #[arg(long, allow_negative_numbers = true)]
    pub actor_lr: Option<f64>,
    /// Critic learning rate.
    #[arg(long, allow_negative_numbers = true)]
    pub critic_lr: Option<f64>,
    /// RMSProp decay.
    #[arg(long, allow_negative_numbers = true)]
    pub rmsprop_decay: Option<f64>,
    /// RMSProp epsilon.
    #[arg(long, allow_negative_numbers = true)]
    pub rmsprop_eps: Option<f64>,
    /// Clip gradients to this L2 norm (0 = off).
    #[arg(long, allow_negative_numbers = true)]
    pub max_grad_norm: Option<f64>,
    /// Std of the initial weights.
    #[arg(long, allow_negative_numbers = true)]
    pub init_std: Option<f64>,
    /// Actor hidden layers, e.g. 200 or 64,64.
    #[arg(long, allow_negative_numbers = true)]
    pub actor_hidden: Option<Layers>,
    /// Critic hidden layers, e.g. 100.
    #[arg(long, allow_negative_numbers = true)]
    pub critic_hidden: Option<Layers>,
    /// relu6 | relu | tanh.
    #[arg(long, allow_negative_numbers = true)]
    pub activation: Option<Activation>,
    /// Learning reward = (r + offset) / scale.
    #[arg(long, allow_negative_numbers = true)]
    pub reward_offset: Option<f64>,
    #[arg(long, allow_negative_numbers = true)]
    pub reward_scale: Option<f64>,
    /// bootstrap (correct) | terminal (the original code).
    #[arg(long, allow_negative_numbers = true)]
    pub truncation: Option<Truncation>,
    /// simultaneous (the paper) | alternating (the original code).
    #[arg(long, allow_negative_numbers = true)]
    pub schedule: Option<Schedule>,
    /// Episodes per turn of the alternating schedule.
    #[arg(long, allow_negative_numbers = true)]
    pub alternate_every: Option<usize>,
    /// Difficulty D (final D of a curriculum).
    #[arg(long, allow_negative_numbers = true)]
    pub difficulty: Option<f64>,
    /// constant | linear | steps.
    #[arg(long, allow_negative_numbers = true)]
    pub curriculum: Option<Curriculum>,
    /// Starting difficulty of a curriculum.
    #[arg(long, allow_negative_numbers = true)]
    pub difficulty_start: Option<f64>,
    /// Levels of the steps curriculum.
    #[arg(long, allow_negative_numbers = true)]
    pub difficulty_levels: Option<usize>,
    /// Episodes between checkpoints.
    #[arg(long, allow_negative_numbers = true)]
    pub checkpoint_every: Option<usize>,
    /// Train only the adversary against a fixed protagonist playing its mean (`ara3c attack`
    /// does this for you).
    #[arg(long)]
    pub freeze_protagonist: bool,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

impl TrainArgs {
    pub fn apply(&self, c: &mut TrainConfig) {
        apply_flags!(self, c; algo, env, seed, episodes, workers, t_max, gamma, entropy_beta, actor_lr,
            critic_lr, rmsprop_decay, rmsprop_eps, max_grad_norm, init_std, activation, reward_offset, reward_scale, truncation, schedule,
            alternate_every, difficulty, curriculum, difficulty_start, difficulty_levels,
            checkpoint_every);
        if self.freeze_protagonist {
            c.freeze_protagonist = true;
        }
        if let Some(Layers(l)) = &self.actor_hidden {
            c.actor_hidden = l.clone();
        }
        if let Some(Layers(l)) = &self.critic_hidden {
            c.critic_hidden = l.clone();
        }
        self.physics.apply(&mut c.physics, &mut c.perturb);
    }
}
