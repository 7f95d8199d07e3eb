//! The best-response attacker: freeze a run's protagonist, train a fresh adversary against it
//! (A3C on −r, same environment), and measure the protagonist under that attack.
//!
//! This is the worst-case test the paper's own adversary cannot give: that adversary co-evolved
//! with the protagonist it would be judged on, so it may be a weak opponent of the final policy.

use crate::algo::{self, agents::PROTAGONIST};
use crate::config::{ActionRobust, Algo, Curriculum, LrSchedule, Schedule, TrainConfig};
use crate::experiments::eval::{self, EvalSettings, Opponent};
use crate::planning::Oracle;
use crate::run::policy::{self, Actor, StoredAgent};
use crate::run::{self, RunOptions, Summary};
use crate::stats::Stats;
use crate::world;
use anyhow::{bail, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// What to attack and how hard.
#[derive(Clone, Debug)]
pub struct AttackSettings {
    /// The run whose protagonist is attacked: its directory, or a policy file in it
    /// (`RUN/best.safetensors`).
    pub run: PathBuf,
    /// Which policy of a run directory (default final).
    pub policy_choice: Option<policy::PolicyChoice>,
    pub difficulty: f64,
    /// Training episodes of the attacker.
    pub episodes: usize,
    pub seed: u64,
    /// Evaluation episodes for each comparison.
    pub eval_episodes: usize,
    /// Seed of the evaluation episodes' initial states (the same for the three comparisons).
    pub eval_seed: u64,
    /// Where the attacker's run goes.
    pub out: PathBuf,
    pub quiet: bool,
    /// Worker threads of the attacker's training (None: the run's own). One worker makes the
    /// attack, and so the robustness card's exploitability, repeat bit for bit.
    pub workers: Option<usize>,
}

/// Returns of the protagonist without an adversary, against its own co-trained adversary (if it
/// has one) and against the best response.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct AttackReport {
    pub run: String,
    pub difficulty: f64,
    pub attacker_episodes: usize,
    pub clean: Stats,
    pub own_adversary: Option<Stats>,
    pub best_response: Stats,
    /// The planned best response (pendulums; see [`planned_attack`]), None where the oracle
    /// cannot plan the environment.
    #[serde(default)]
    pub planned: Option<Stats>,
    pub attacker_run: String,
    pub attacker_training: Summary,
}

/// The attacker's training config: one recipe for every run, with only the adversary learning.
/// Whatever method trained the run, the attacker is one adversary pushing through the
/// environment at D on the run's nominal physics (no population, no action-robust mixing, no
/// randomisation, no planned adversary), learning with the defaults' hyperparameters (the
/// paper's code: γ 0.9, t_max 10, its learning rates, reward scaling and entropy bonus; a
/// fine-tuned run's γ 0.6 would give an attacker that looks less far ahead). What the run's
/// protagonist needs stays the run's: the environment, the network sizes and activation (the
/// two agents share them) and the observation history.
///
/// A PPO run's attacker is a PPO adversary (`algo = ppo`, `adversary = learned`) with the run's
/// PPO settings, learning for `episodes` × the task's time limit steps.
pub fn attack_config(run_cfg: &TrainConfig, s: &AttackSettings) -> TrainConfig {
    let base = if run_cfg.algo == Algo::Ppo {
        TrainConfig {
            adversary: crate::config::AdversaryChoice::Learned,
            ..run_cfg.clone()
        }
    } else {
        a3c_recipe(run_cfg)
    };
    TrainConfig {
        difficulty: s.difficulty,
        adversaries: 1,
        action_robust: ActionRobust::None,
        randomize: Default::default(),
        curriculum: Curriculum::Constant,
        schedule: Schedule::Simultaneous,
        freeze_protagonist: true,
        // One attacker recipe for every run, whatever the run's own training did: it learns
        // from every episode (a fine-tuned run froze its adversary or held it off at the
        // start; a planned adversary would play some episodes in its place) at a constant
        // learning rate (a linear schedule would weaken it toward the end).
        freeze_adversary: false,
        adversary_start: 0,
        planned_adversary: 0.0,
        lr_schedule: LrSchedule::Constant,
        init_from: String::new(),
        episodes: s.episodes,
        seed: s.seed,
        // The attack report is the attacker's evaluation; the frozen protagonist has no
        // "best" to keep.
        eval_every: 0,
        select_on: crate::config::SelectOn::Clean,
        workers: s.workers.unwrap_or(run_cfg.workers),
        // The attacker's training is not the run's: it stays out of the run's TensorBoard
        // directory (its own curves are in its progress.csv).
        tensorboard: String::new(),
        ..base
    }
}

/// The A3C attacker's learning settings: the defaults' (the paper's code).
fn a3c_recipe(run_cfg: &TrainConfig) -> TrainConfig {
    let recipe = TrainConfig::default();
    TrainConfig {
        gamma: recipe.gamma,
        t_max: recipe.t_max,
        entropy_beta: recipe.entropy_beta,
        actor_lr: recipe.actor_lr,
        critic_lr: recipe.critic_lr,
        rmsprop_decay: recipe.rmsprop_decay,
        rmsprop_eps: recipe.rmsprop_eps,
        max_grad_norm: recipe.max_grad_norm,
        init_std: recipe.init_std,
        reward_offset: recipe.reward_offset,
        reward_scale: recipe.reward_scale,
        truncation: recipe.truncation,
        envs_per_worker: recipe.envs_per_worker,
        hogwild: recipe.hogwild,
        algo: Algo::ArA3c,
        // The attacker is a learned adversary, whatever the run's own `adversary` was.
        adversary: crate::config::AdversaryChoice::Auto,
        ..run_cfg.clone()
    }
}

pub fn attack(s: &AttackSettings, stop: &AtomicBool) -> Result<AttackReport> {
    attack_announced(s, stop, || {})
}

/// [`attack`], calling `announce` once the inputs are checked and before the attacker trains,
/// so a command's start line is printed only for an attack that runs (a missing run, a bad
/// difficulty or a folder holding another attack print their one error line alone).
pub fn attack_announced(
    s: &AttackSettings,
    stop: &AtomicBool,
    announce: impl FnOnce(),
) -> Result<AttackReport> {
    if !s.run.exists() {
        bail!(
            "--policy {}: no such run directory or policy file",
            s.run.display()
        );
    }
    let run_cfg = run::read_run_config(&policy::run_dir_of(&s.run))?;
    let file = policy::load_policy_choice(&s.run, s.policy_choice)?;
    let mut cfg = attack_config(&run_cfg, s);
    let spec = world::spec(&cfg.env, &cfg.physics)?;
    if cfg.algo == Algo::Ppo {
        // PPO learns by steps: as many as `episodes` full episodes.
        cfg.steps = (s.episodes as u64).saturating_mul(spec.time_limit.max(1) as u64);
        cfg.steps = cfg.steps.max(cfg.ppo_rollout as u64);
    }
    cfg.validate()?;
    let mut state = algo::initial_state(&cfg, &spec);
    let protagonist = state
        .agent_mut(PROTAGONIST)
        .ok_or_else(|| anyhow::anyhow!("algo = {} trains no protagonist", cfg.algo))?;
    if file.protagonist.nets != protagonist.nets {
        bail!(
            "the policy in {} does not match its config.toml's network sizes",
            s.run.display()
        );
    }
    protagonist.global.params = file.protagonist.params.clone();
    // An attacker run of these settings already in `out` (stopped by a signal, or finished) is
    // continued or reused: the same command finishes an interrupted attack.
    let resume = continues_an_attack(s, &cfg, &state, &file)?;
    announce();
    let opts = RunOptions {
        out: s.out.clone(),
        resume,
        quiet: s.quiet,
        log_json: false,
    };
    let training = run::train_run_from(cfg.clone(), &opts, stop, (!resume).then_some(state))?;
    if training.interrupted {
        return Err(crate::interrupt::Interrupted {
            saved: format!(
                "the attack stopped after {} of {} attacker episodes, checkpoint saved in {}; run the same command again to continue",
                training.episodes_finished,
                training.episodes_planned,
                s.out.display()
            ),
        }
        .into());
    }

    attack_curve(s)?;
    let settings = EvalSettings {
        env: run_cfg.env.clone(),
        physics: run_cfg.physics.clone(),
        perturb: run_cfg.perturb.clone(),
        difficulty: s.difficulty,
        episodes: s.eval_episodes,
        seed: s.eval_seed,
        stochastic: false,
    };
    let mut protagonist = Actor::new(file.protagonist.clone());
    let clean = eval::evaluate(&mut protagonist, &mut Opponent::None, &settings)?.stats;
    let own_adversary = match file.adversary.clone() {
        Some(adv) => {
            let mut opp = Opponent::Trained(Box::new(Actor::new(adv)));
            Some(eval::evaluate(&mut protagonist, &mut opp, &settings)?.stats)
        }
        None => None,
    };
    let attacker = policy::load_policy(&s.out)?
        .adversary
        .ok_or_else(|| anyhow::anyhow!("the attack run has no adversary"))?;
    let mut opp = Opponent::Trained(Box::new(Actor::new(attacker)));
    let best_response = eval::evaluate(&mut protagonist, &mut opp, &settings)?.stats;
    let planned = planned_attack(&file.protagonist, &settings)?;
    let report = AttackReport {
        run: s.run.display().to_string(),
        difficulty: s.difficulty,
        attacker_episodes: s.episodes,
        clean,
        own_adversary,
        best_response,
        planned,
        attacker_run: s.out.display().to_string(),
        attacker_training: training,
    };
    policy::write_atomic(
        &s.out.join("attack.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    Ok(report)
}

/// Whether `s.out` holds this attack, to continue or reuse: the same settings and length, on
/// this very policy. Another attack there is refused, saying what differs.
fn continues_an_attack(
    s: &AttackSettings,
    cfg: &TrainConfig,
    state: &algo::TrainState,
    file: &policy::PolicyFile,
) -> Result<bool> {
    if !s.out.join(run::CONFIG_FILE).exists() {
        return Ok(false);
    }
    let saved = run::read_run_config(&s.out)?;
    // Another length is another attacker: a longer one would be reused as if it were this
    // one, a shorter one extended.
    if saved.episodes != cfg.episodes {
        bail!(
            "{} holds an attack of {} attacker episodes, not {}: give --episodes {} to continue or reuse it, or choose another --out",
            s.out.display(),
            saved.episodes,
            cfg.episodes,
            saved.episodes
        );
    }
    let changed = crate::config::changed_settings(&saved, cfg)?;
    if !changed.is_empty() {
        bail!(
            "{} holds an attack with other settings ({}): choose another --out or delete it",
            s.out.display(),
            changed.join(", ")
        );
    }
    // The frozen protagonist in its checkpoint must be this policy (the run may have been
    // trained further since): an attack on another version is not continued.
    let ckpt = s.out.join(policy::CHECKPOINT_FILE);
    if ckpt.exists() {
        let saved = policy::load_checkpoint(&ckpt, cfg, state.clone())?;
        let frozen = saved.agent(PROTAGONIST).map(|a| &a.global.params);
        if frozen != Some(&file.protagonist.params) {
            bail!(
                "{} holds an attack on another policy (another run, or this run before it trained further): delete it or choose another --out",
                s.out.display()
            );
        }
    }
    Ok(true)
}

/// The attack's training curve: the frozen protagonist's return as the attacker learns
/// (`attack-curve.csv`, `attack-curve.png` in the attacker's run).
fn attack_curve(s: &AttackSettings) -> Result<()> {
    let (mut series, csv) =
        crate::experiments::figures::training_curves(std::slice::from_ref(&s.out), 10)?;
    for ser in &mut series {
        ser.label = "protagonist under the learning attacker".into();
    }
    policy::write_atomic(&s.out.join("attack-curve.csv"), csv.as_bytes())?;
    crate::experiments::plot::line_chart(
        &s.out.join("attack-curve.png"),
        &crate::experiments::plot::Chart {
            title: format!(
                "best-response attack on {} (D = {})",
                s.run.display(),
                s.difficulty
            ),
            x_label: "attacker training episode".into(),
            y_label: "moving average of the protagonist's return".into(),
            series,
        },
    )
}

/// The protagonist's returns under the **planned** best response: an adversary that plans,
/// by dynamic programming over the pendulum's (θ, θ̇) grid with the environment as its model,
/// the pushes in ±D·max_torque that minimise this policy's return, reading the true state
/// and the protagonist's torque (`experiments::oracle`, [`Protagonist::Fixed`]). It needs no
/// training, repeats exactly, and is at least as strong as any learned attacker can become
/// up to the grid's resolution, so it is the measure of how exploitable a policy is where it
/// exists: local pendulums (None for other environments). The pushes are legal ones and the
/// returns are played, not planned: it can only overstate robustness, never understate it.
/// `settings` give the world (its difficulty bounds the pushes), episodes and start states.
pub fn planned_attack(protagonist: &StoredAgent, settings: &EvalSettings) -> Result<Option<Stats>> {
    if !Oracle::can_plan(&settings.env, &settings.physics) {
        return Ok(None);
    }
    let plan = Oracle::plan_against(
        &settings.env,
        &settings.physics,
        settings.difficulty,
        protagonist.clone(),
    )?;
    let mut actor = Actor::new(protagonist.clone());
    let mut opp = Opponent::Planned(Box::new(plan));
    Ok(Some(eval::evaluate(&mut actor, &mut opp, settings)?.stats))
}

/// Default place of an attack's run: inside the attacked run (`attack-best-…` for its best
/// policy, so the two attacks keep apart).
pub fn default_out(
    run: &Path,
    choice: Option<policy::PolicyChoice>,
    difficulty: f64,
    seed: u64,
) -> PathBuf {
    let best = choice == Some(policy::PolicyChoice::Best)
        || run.file_name() == Some(std::ffi::OsStr::new(policy::BEST_FILE));
    let tag = if best { "best-" } else { "" };
    policy::run_dir_of(run).join(format!("attack-{tag}d{difficulty}-seed{seed}"))
}
