//! Named presets of `ara3c train --preset NAME`: overlays over the defaults, applied before a
//! `--config` file and the flags (which override them).
//!
//! - `paper`: the paper's simulation settings, exactly as `ara3c reproduce` trains its AR-A3C
//!   runs (`experiments::reproduce::paper_config`; a test keeps the two equal): gym's
//!   Pendulum-v0, the original code's hyperparameters, D = 0.2.
//! - `robust`: the recipe the robustness study picked (`docs/robustness.md`: candidates on 8 and
//!   16 seeds, then the study's 15 methods × 32 seeds at equal steps): AR-A3C with the adaptive
//!   difficulty (D kept between 0 and 0.8 so that the moving-average return stays in
//!   [−800, −600]); in a quarter of the episodes the planned adversary at D = 0.2 instead of
//!   the learned one, played in the nominal world its plan is made for; in the others the
//!   physics drawn per episode: damping from [0, 0.15], gravity g from [8, 12.5] (×0.8–1.25)
//!   and the speed limit from [6.5, 8] rad/s; re-planned every 250 episodes; 20 000 episodes
//!   (the study's `adaptive+planned+dr-800`).
//!
//!   The band is lower than the curriculum's own default because the moving average runs over
//!   the learned adversary's episodes (the planned adversary's are kept out of it), which play
//!   the drawn worlds, and those score lower than the nominal game. With the default's
//!   [−400, −200] the average never reached the band's top (−200, above which D rises) and held
//!   the learned adversary at D = 0 (the mean D of its episodes in the last 2000 was 0.00 on
//!   seeds 0–7); at [−800, −600] it pushes at D ≈ 0.7 by the end.
//!
//!   Where a part cannot apply (the planned adversary outside a local pendulum or with several
//!   environments per worker, the randomisation outside pendulum-v0/v1, a drawn parameter the
//!   user sets), that part is left out and the rest trains. The band was measured only with
//!   the planned adversary and all three ranges, so with either left out the curriculum's own
//!   [−400, −200] applies. It is what `ara3c train` trains when no preset, config file or
//!   `--algo a3c` is given.
//!
//! - `rig-finetune`: the original code's rig fine-tuning (`../shared/PAPER.md`): 300 episodes of
//!   250 steps (rig-v0's episode length), γ = 0.6, D = 0.2 constant, the adversary off for the
//!   first 100 episodes and never updated (only the protagonist learns), constant learning rates.
//!   What `ara3c train --init-from RUN` uses over the origin run's own settings
//!   ([`base_config`]).
//!
//! `ara3c train --algo a3c` is plain A3C with the defaults (no adversary, no randomisation).

use super::read_run_config;
use crate::config::TrainConfig;
use crate::env::randomize::Randomize;
use crate::world;
use anyhow::{anyhow, Context, Result};
use std::path::Path;

/// A named overlay: TOML over the defaults.
pub struct Preset {
    pub name: &'static str,
    pub description: &'static str,
    pub toml: &'static str,
}

/// The environments a preset's `[randomize]` ranges were measured on (the robustness study's
/// pendulum-v1, and v0 with the same parameters); elsewhere the preset trains without them.
const RANDOMIZE_MEASURED_ON: &[&str] = &["pendulum-v1", "pendulum-v0"];

/// The preset `ara3c train` uses when given none (and no `--config`, `--resume` or
/// `--algo a3c`).
pub const DEFAULT_PRESET: &str = "robust";

pub const PRESETS: &[Preset] = &[
    Preset {
        name: "paper",
        description:
            "the paper's settings, as `ara3c reproduce` uses them (AR-A3C on pendulum-v0, D = 0.2)",
        toml: "algo = \"ar-a3c\"\nenv = \"pendulum-v0\"\ndifficulty = 0.2\nlr_schedule = \"constant\"\n",
    },
    Preset {
        name: "robust",
        description: "AR-A3C with adaptive difficulty (D in [0, 0.8] keeping the moving-average return of the learned adversary's episodes in [-800, -600]), the planned adversary (D = 0.2) in a quarter of the episodes, damping [0, 0.15], gravity [8, 12.5] and speed limit [6.5, 8] drawn in the others, 20 000 episodes: the robustness study's winner, and the default of `ara3c train`",
        toml: "algo = \"ar-a3c\"\nepisodes = 20000\ncurriculum = \"adaptive\"\ndifficulty_start = 0.0\ndifficulty = 0.8\nadaptive_band = [-800.0, -600.0]\nadaptive_step = 0.005\nplanned_adversary = 0.25\nplan_every = 250\nlr_schedule = \"constant\"\n[randomize]\ndamping = [0.0, 0.15]\ng = [8.0, 12.5]\nmax_speed = [6.5, 8.0]\n",
    },
    Preset {
        name: "rig-finetune",
        description: "the original code's rig fine-tuning: rig-v0, 300 episodes, gamma 0.6, D = 0.2, adversary off for 100 episodes, only the protagonist learns (the default of --init-from)",
        toml: "env = \"rig-v0\"\nepisodes = 300\ngamma = 0.6\ndifficulty = 0.2\ncurriculum = \"constant\"\nadversary_start = 100\nfreeze_adversary = true\nplanned_adversary = 0.0\nlr_schedule = \"constant\"\n",
    },
];

/// The names of the presets, comma-separated.
pub fn names() -> String {
    PRESETS
        .iter()
        .map(|p| p.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// The config of preset `name`: its overlay over the defaults.
pub fn preset(name: &str) -> Result<TrainConfig> {
    overlay(&TrainConfig::default(), name)
}

/// Preset `name`'s overlay over `base` (not over the defaults).
pub fn overlay(base: &TrainConfig, name: &str) -> Result<TrainConfig> {
    let p = PRESETS
        .iter()
        .find(|p| p.name == name)
        .ok_or_else(|| anyhow!("unknown preset `{name}` (presets: {})", names()))?;
    let overlay: toml::Table = toml::from_str(p.toml).expect("a preset is valid TOML");
    base.with_overrides(overlay)
        .map_err(|e| anyhow!("preset {name}: {e}"))
}

/// Where a training config starts from, before the fields given override it: what
/// `ara3c train` and the Python package's `ara3c.train` share.
#[derive(Clone, Copy, Debug, Default)]
pub struct ConfigSource<'a> {
    /// A named preset (`--preset`).
    pub preset: Option<&'a str>,
    /// A TOML file (`--config`), over the preset when both are given.
    pub config: Option<&'a Path>,
    /// A run directory to continue (`--resume`): its recorded config is the base.
    pub resume: Option<&'a Path>,
}

/// The preset [`train_config`] starts from: the one named, or with nothing named (no file, no
/// resume) the [`DEFAULT_PRESET`], except for `algo = "a3c"` alone (plain A3C on the
/// defaults) and `init_from` alone (the fine-tuning base).
fn chosen_preset(source: ConfigSource<'_>, overrides: &toml::Table) -> Option<String> {
    // Plain A3C and PPO train on their own defaults: the default preset is AR-A3C's.
    let plain_a3c = matches!(
        overrides.get("algo").and_then(|v| v.as_str()),
        Some("a3c" | "ppo")
    );
    let init_from = overrides
        .get("init_from")
        .and_then(|v| v.as_str())
        .is_some_and(|s| !s.is_empty());
    source.preset.map(str::to_string).or_else(|| {
        (source.config.is_none() && source.resume.is_none() && !plain_a3c && !init_from)
            .then(|| DEFAULT_PRESET.to_string())
    })
}

/// The config to train: the base `source` names (with nothing named, the
/// [`DEFAULT_PRESET`], except that `algo = "a3c"` alone stays plain A3C on the defaults) with
/// `overrides` (a table shaped like the config file, sub-tables such as `physics` merged)
/// applied over it, checked.
pub fn train_config(source: ConfigSource<'_>, overrides: toml::Table) -> Result<TrainConfig> {
    resolve(source, overrides).map(|r| r.cfg)
}

/// A resolved training config, with the parts of its preset left out because they cannot
/// apply there (what `ara3c train`'s start line explains).
pub struct Resolved {
    pub cfg: TrainConfig,
    /// One phrase per part left out, e.g. "the preset's planned adversary left out (needs
    /// envs_per_worker = 1, got 2)".
    pub left_out: Vec<String>,
}

/// [`train_config`], saying what of the preset it left out.
pub fn resolve(source: ConfigSource<'_>, mut overrides: toml::Table) -> Result<Resolved> {
    let mut left_out = Vec::new();
    // `init_from = RUN` alone fine-tunes RUN with the original code's rig settings; the origin
    // is recorded as an absolute path, so the run can be resumed from anywhere.
    let init_from = overrides
        .get("init_from")
        .and_then(|v| v.as_str())
        .filter(|s| !s.is_empty())
        .map(std::path::PathBuf::from);
    if let Some(origin) = &init_from {
        let abs = std::fs::canonicalize(origin).unwrap_or_else(|_| origin.clone());
        overrides.insert("init_from".into(), abs.display().to_string().into());
    }
    let finetune = init_from.is_some() && source.preset.is_none() && source.config.is_none();
    let preset_name = chosen_preset(source, &overrides);
    let preset = preset_name.as_deref().map(preset).transpose()?;
    // What the preset's adaptive band was measured with (see below).
    let preset_band = preset.as_ref().map(|p| {
        (
            p.adaptive_band.clone(),
            p.randomize.0.keys().cloned().collect::<Vec<_>>(),
        )
    });
    let base = match (source.resume, source.config, preset) {
        (Some(dir), _, _) => super::read_run_config(dir)?,
        (None, None, None) if finetune => base_config(init_from.as_deref().expect("checked"))?,
        (None, Some(path), Some(p)) => TrainConfig::from_toml_file_over(&p, path)?,
        (None, Some(path), None) => TrainConfig::from_toml_file(path)?,
        (None, None, Some(p)) => p,
        (None, None, None) => TrainConfig::default(),
    };
    // The file's own table, read once (unreadable: empty; reading it for the config above
    // reported the error).
    let file = source.config.and_then(file_toml).unwrap_or_default();
    let user = UserChoices::of(&overrides, &file);
    let given: Vec<String> = overrides.keys().chain(file.keys()).cloned().collect();
    let user_sets_workers = overrides.contains_key("workers") || file.contains_key("workers");
    // The fields given replace the base's values; serde checks them as it checks a file.
    let mut cfg = base.with_overrides(overrides)?;
    // A rig is driven by one worker (two would command one rod): fine-tuning on one defaults
    // to it rather than refusing the fine-tuning preset's two workers.
    if finetune && source.resume.is_none() && !user_sets_workers && cfg.env.starts_with("rig://") {
        cfg.workers = 1;
    }
    if source.resume.is_none() {
        if let Some(name) = user.physics.iter().find(|n| user.randomize.contains(n)) {
            anyhow::bail!(
                "invalid config field `randomize`: `{name}` is both fixed (by its flag or in \
                 [physics]) and drawn from [randomize] each episode; give one of the two"
            );
        }
    }
    if cfg.algo == crate::config::Algo::Ppo && given.iter().any(|k| k == "episodes") {
        anyhow::bail!(
            "invalid config field `episodes`: PPO trains by environment steps, not episodes: give --steps N (1 000 000 by default)"
        );
    }
    if source.resume.is_none() {
        cfg = algorithm_defaults(cfg, &given)?;
        task_defaults(&mut cfg, &user);
    }
    if preset_name.is_some() && source.resume.is_none() {
        leave_out_planned(&mut cfg, &user, &mut left_out);
        leave_out_randomize(&mut cfg, &user, &mut left_out);
        if let Some((band, ranges)) = preset_band {
            leave_out_band(&mut cfg, &user, &band, &ranges, &mut left_out);
        }
    }
    Ok(Resolved { cfg, left_out })
}

/// What the user gives themselves, by flag or in the `--config` file: a preset's part the user
/// sets is theirs, never left out.
struct UserChoices {
    planned: bool,
    band: bool,
    reward_offset: bool,
    reward_scale: bool,
    /// The physics parameters given (flags or the file's `[physics]`).
    physics: Vec<String>,
    /// The ranges given (the flags' table or the file's `[randomize]`).
    randomize: Vec<String>,
}

impl UserChoices {
    fn of(overrides: &toml::Table, file: &toml::Table) -> Self {
        let keys = |table: &str| -> Vec<String> {
            [overrides.get(table), file.get(table)]
                .into_iter()
                .flatten()
                .filter_map(|v| v.as_table())
                .flat_map(|t| t.keys().cloned())
                .collect()
        };
        let sets = |key: &str| overrides.contains_key(key) || file.contains_key(key);
        UserChoices {
            planned: sets("planned_adversary"),
            band: sets("adaptive_band"),
            reward_offset: sets("reward_offset"),
            reward_scale: sets("reward_scale"),
            physics: keys("physics"),
            randomize: keys("randomize"),
        }
    }
}

/// The algorithm's own settings of the shared fields (`algo::algorithm_defaults`, e.g. PPO's
/// CleanRL values) for every field the user did not give: the config's defaults, and a
/// preset's values, are A3C's.
fn algorithm_defaults(cfg: TrainConfig, given: &[String]) -> Result<TrainConfig> {
    let mut table = crate::algo::algorithm_defaults(cfg.algo);
    table.retain(|key, _| !given.iter().any(|g| g == key));
    if table.is_empty() {
        return Ok(cfg);
    }
    cfg.with_overrides(table)
}

/// The task's own reward scaling and adaptive band ([`world::learning_defaults`]) where the
/// run did not set them: the config's defaults are in the pendulum's return units. A value a
/// preset set (not the config's default) stays, as does anything the user gave.
fn task_defaults(cfg: &mut TrainConfig, user: &UserChoices) {
    let Some(task) = world::learning_defaults(&cfg.env) else {
        return;
    };
    let plain = TrainConfig::default();
    if !user.reward_offset && cfg.reward_offset == plain.reward_offset {
        cfg.reward_offset = task.reward_offset;
    }
    if !user.reward_scale && cfg.reward_scale == plain.reward_scale {
        cfg.reward_scale = task.reward_scale;
    }
    if !user.band && cfg.adaptive_band == plain.adaptive_band {
        cfg.adaptive_band = task.adaptive_band.to_vec();
    }
}

/// A preset's planned adversary where it cannot play (an environment the oracle cannot plan,
/// several environments per worker, action-robust training) is left out, so the default
/// trains everywhere (the run's config.toml records it off); asked for explicitly, it is
/// validated as it is, and refused in one line where it cannot play.
fn leave_out_planned(cfg: &mut TrainConfig, user: &UserChoices, left_out: &mut Vec<String>) {
    if user.planned || cfg.planned_adversary <= 0.0 {
        return;
    }
    if let Some(why) = cfg.planned_adversary_unavailable() {
        cfg.planned_adversary = 0.0;
        left_out.push(format!("the preset's planned adversary left out ({why})"));
    }
}

/// A preset's domain randomisation where it cannot apply. A range the user gives is theirs:
/// merged over the preset's and validated as it is. The preset's own ranges are the pendulum's
/// (around its g = 10 and speed limit 8, where the study measured them): another environment,
/// even one with parameters of the same names (rig-v0's g = 9.81 and speed limit 10), trains
/// without them. Each parameter on its own: one the user fixes, or that a variant cannot take,
/// leaves the others. What is left out is said.
fn leave_out_randomize(cfg: &mut TrainConfig, user: &UserChoices, left_out: &mut Vec<String>) {
    let (env, physics) = (cfg.env.clone(), cfg.physics.clone());
    let measured_on = RANDOMIZE_MEASURED_ON.contains(&env.as_str());
    let mut dropped = Vec::new();
    cfg.randomize.0.retain(|name, range| {
        let alone = Randomize([(name.clone(), range.clone())].into());
        let keep = user.randomize.contains(name)
            || (measured_on
                && !user.physics.contains(name)
                && world::check_randomize(&alone, &env, &physics).is_ok());
        if !keep {
            dropped.push(name.clone());
        }
        keep
    });
    if dropped.is_empty() {
        return;
    }
    let why = if !measured_on {
        format!(
            "its ranges were measured on {} only",
            RANDOMIZE_MEASURED_ON.join(" and ")
        )
    } else {
        "set by you, or not a parameter this environment can draw".to_string()
    };
    left_out.push(format!(
        "the preset's randomisation of {} left out ({why})",
        dropped.join(", ")
    ));
}

/// A preset's own adaptive band goes with what it was measured with: the robust preset's
/// [−800, −600] with the planned adversary and its drawn worlds (the learned adversary's
/// episodes, which the moving average runs over, play those worlds and score lower than the
/// nominal game). With either left out the lower band trained worse policies: with
/// `--envs-per-worker 8` (no planned adversary) three seeds ended at −342 to −478 clean,
/// against −208 to −238 at the curriculum's own band.
fn leave_out_band(
    cfg: &mut TrainConfig,
    user: &UserChoices,
    band: &[f64],
    ranges: &[String],
    left_out: &mut Vec<String>,
) {
    // The curriculum's own band: the task's where it has one.
    let task = world::learning_defaults(&cfg.env);
    let default_band = task.map_or_else(
        || TrainConfig::default().adaptive_band,
        |t| t.adaptive_band.to_vec(),
    );
    let mix_intact =
        cfg.planned_adversary > 0.0 && ranges.iter().all(|r| cfg.randomize.0.contains_key(r));
    // (A constant curriculum never reads the band: nothing to say there.)
    let adaptive = cfg.curriculum == crate::config::Curriculum::Adaptive;
    if adaptive && band != default_band && !user.band && !mix_intact {
        left_out.push(format!(
            "the preset's adaptive band {} left out (it was measured only with the \
             planned adversary and all its drawn ranges; {} own {} instead)",
            band_text(band),
            if task.is_some() {
                format!("{}'s", cfg.env)
            } else {
                "the curriculum's".into()
            },
            band_text(&default_band)
        ));
        cfg.adaptive_band = default_band;
    }
}

/// `[LOW, HIGH]` as the start line prints a band.
fn band_text(band: &[f64]) -> String {
    let parts: Vec<String> = band.iter().map(|x| format!("{x}")).collect();
    format!("[{}]", parts.join(", "))
}

/// The TOML file at `path` as a table (unreadable or invalid: none).
fn file_toml(path: &Path) -> Option<toml::Table> {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
}

/// The name of the fine-tuning preset (the original code's rig settings).
pub const FINETUNE_PRESET: &str = "rig-finetune";

/// The config a fine-tuning run from `origin` starts from: the origin's own settings for what the
/// networks are and learn from (sizes, activation, learning rates, reward scaling, algorithm,
/// observation history), the environment's tables cleared (another environment has other
/// parameters), then the `rig-finetune` preset over it. Flags and files go over this.
pub fn base_config(origin: &Path) -> Result<TrainConfig> {
    let run =
        read_run_config(origin).with_context(|| format!("--init-from {}", origin.display()))?;
    let cleared = TrainConfig {
        physics: Default::default(),
        perturb: Default::default(),
        randomize: Default::default(),
        eval_every: 0,
        init_from: absolute(origin),
        ..run
    };
    overlay(&cleared, FINETUNE_PRESET)
}

fn absolute(p: &Path) -> String {
    std::fs::canonicalize(p)
        .unwrap_or_else(|_| p.to_path_buf())
        .display()
        .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_unknown_ones_are_refused() {
        for p in PRESETS {
            preset(p.name).unwrap().validate().unwrap();
        }
        let err = preset("fast").unwrap_err().to_string();
        assert!(
            err.contains("fast") && err.contains("paper, robust, rig-finetune"),
            "{err}"
        );
    }

    #[test]
    fn rig_finetune_is_the_original_codes_rig_settings() {
        let c = preset("rig-finetune").unwrap();
        assert_eq!(
            (c.env.as_str(), c.episodes, c.gamma, c.difficulty),
            ("rig-v0", 300, 0.6, 0.2)
        );
        assert_eq!((c.adversary_start, c.freeze_adversary), (100, true));
        let spec = crate::world::spec(&c.env, &c.physics).unwrap();
        assert_eq!(spec.time_limit, 250);
    }
}
