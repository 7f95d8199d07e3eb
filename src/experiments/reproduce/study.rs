//! `ara3c reproduce --study robustness`: every training method at equal environment steps over
//! several seeds, each run measured by the robustness card, written as cards, figures and
//! `REPORT.md` with paired 95 % intervals against A3C and against domain randomisation.
//!
//! Why a table of methods: a method is a name and a TOML overlay over the training defaults,
//! so adding one is one row, and every method gets the same seeds, episodes, card and report.
//! Equal environment steps: every method trains the same number of episodes, and a pendulum
//! episode is always `time_limit` steps (it never terminates early); the report prints each
//! method's measured steps so a method that changed that would show.
//!
//! Resumable as `reproduce` is: finished runs are reused, interrupted ones resume, and each
//! run's card is cached under a key of the card's version, its settings and the policy's
//! fingerprint.

use super::training::ensure_trained;
use super::*;
use crate::experiments::robustness::{self, Card, CardSettings, PolicyCard, CARD_VERSION};

/// A training method of the study: its name and its changes to the training defaults.
pub struct Method {
    pub name: &'static str,
    /// TOML over [`TrainConfig::default`] (`seed` and `episodes` are set per run).
    pub overlay: &'static str,
    /// One line for the report.
    pub about: &'static str,
}

/// The overlay the four `adaptive+planned…` methods share: AR-A3C with the adaptive curriculum
/// and the planned adversary in a quarter of the episodes (a literal, so `concat!` can extend it;
/// each method adds its own `adaptive_band`).
macro_rules! adaptive_planned {
    () => {
        r#"algo = "ar-a3c"
curriculum = "adaptive"
difficulty_start = 0.0
difficulty = 0.8
adaptive_step = 0.005
planned_adversary = 0.25
"#
    };
}

/// The adaptive band of the curriculum's own default, which the first three `adaptive+planned…`
/// methods keep.
macro_rules! plain_band {
    () => {
        "adaptive_band = [-400.0, -200.0]\n"
    };
}

/// The methods, in report order. The first is the baseline every method is paired against,
/// with `dr` (when present) as the second baseline.
pub const METHODS: &[Method] = &[
    Method {
        name: "a3c",
        overlay: r#"algo = "a3c""#,
        about: "plain A3C, no adversary (the baseline users compare against)",
    },
    Method {
        name: "ar-a3c",
        overlay: r#"algo = "ar-a3c"
difficulty = 0.2
curriculum = "constant"
schedule = "simultaneous""#,
        about: "AR-A3C at the paper's settings: D = 0.2, constant, simultaneous updates",
    },
    Method {
        name: "ar-a3c-linear",
        overlay: r#"algo = "ar-a3c"
difficulty = 0.6
difficulty_start = 0.0
curriculum = "linear""#,
        about: "AR-A3C with D rising linearly from 0 to 0.6 (best in docs/results.md)",
    },
    Method {
        name: "dr",
        overlay: r#"algo = "a3c"
obs_history = 3
[randomize]
m = [0.75, 1.5]
length = [0.8, 1.25]
damping = [0.0, 0.05]"#,
        about: "domain randomisation (mass, length, damping drawn per episode, inside the card's range) with 3 stacked observations, no adversary",
    },
    Method {
        name: "ar-a3c+dr",
        overlay: r#"algo = "ar-a3c"
curriculum = "linear"
difficulty_start = 0.0
difficulty = 0.6
obs_history = 3
[randomize]
m = [0.75, 1.5]
length = [0.8, 1.25]
damping = [0.0, 0.05]"#,
        about: "AR-A3C with the linear curriculum to D = 0.6, combined with the same domain randomisation",
    },
    Method {
        name: "adaptive",
        overlay: r#"algo = "ar-a3c"
curriculum = "adaptive"
difficulty_start = 0.0
difficulty = 0.8
adaptive_band = [-400.0, -200.0]
adaptive_step = 0.005"#,
        about: "AR-A3C, D raised or lowered to keep the return's moving average in [-400, -200]",
    },
    Method {
        name: "population",
        overlay: r#"algo = "ar-a3c"
adversaries = 3
curriculum = "linear"
difficulty_start = 0.0
difficulty = 0.6"#,
        about: "AR-A3C with a population of 3 adversaries (RAP), D rising linearly to 0.6",
    },
    Method {
        name: "pr-mdp",
        overlay: r#"algo = "ar-a3c"
action_robust = "pr"
alpha = 0.1"#,
        about: "probabilistic action-robust MDP (Tessler et al. 2019), alpha = 0.1",
    },
    Method {
        name: "nr-mdp",
        overlay: r#"algo = "ar-a3c"
action_robust = "nr"
alpha = 0.1"#,
        about: "noisy action-robust MDP (Tessler et al. 2019), alpha = 0.1",
    },
    Method {
        name: "planned",
        overlay: r#"algo = "a3c"
planned_adversary = 0.25
plan_every = 500"#,
        about: "A3C with the planned adversary (the card's planned attacker against the current protagonist, re-planned every 500 episodes) pushing at D = 0.2 in a quarter of the episodes",
    },
    Method {
        name: "adaptive+planned",
        overlay: concat!(adaptive_planned!(), plain_band!(), "plan_every = 500"),
        about: "the adaptive curriculum, with the planned adversary in a quarter of the episodes instead of the learned one",
    },
    Method {
        name: "dr-damping",
        overlay: r#"algo = "a3c"
[randomize]
damping = [0.0, 0.15]"#,
        about: "domain randomisation of the damping alone, drawn from [0, 0.15] per episode (half the card's largest), no adversary: what `adaptive+planned+damping` randomises, without the rest",
    },
    Method {
        name: "adaptive+planned+damping",
        overlay: concat!(
            adaptive_planned!(),
            plain_band!(),
            "plan_every = 500\n[randomize]\ndamping = [0.0, 0.15]"
        ),
        about: "`adaptive+planned` with the damping drawn from [0, 0.15] in the episodes the planned adversary does not play (it plays the nominal world its plan is made for); the default of card v3's first study",
    },
    Method {
        name: "adaptive+planned+dr",
        overlay: concat!(
            adaptive_planned!(),
            plain_band!(),
            "plan_every = 250\n[randomize]\ndamping = [0.0, 0.15]\ng = [8.0, 12.5]\nmax_speed = [6.5, 8.0]"
        ),
        about: "`adaptive+planned+damping` with gravity ×0.8–1.25 and the speed limit [6.5, 8] rad/s drawn too (worlds where a swing reaches the speed limit before the top; the card never moves the speed limit), re-planned every 250 episodes: the default of card v3's last study",
    },
    Method {
        name: "adaptive+planned+dr-800",
        overlay: concat!(
            adaptive_planned!(),
            "adaptive_band = [-800.0, -600.0]\n",
            "plan_every = 250\n[randomize]\ndamping = [0.0, 0.15]\ng = [8.0, 12.5]\nmax_speed = [6.5, 8.0]"
        ),
        about: "`adaptive+planned+dr` with the adaptive band at [-800, -600]: the learned adversary's episodes play the drawn worlds, which keep their moving average below -200 (the top of the plain band, above which D rises), so the plain band held the learned adversary at D = 0; at this band it pushes at D ≈ 0.7 by the end: the default",
    },
];

/// The two baselines of the report's paired intervals.
const BASELINES: [&str; 2] = ["a3c", "dr"];

/// What the study runs.
#[derive(Clone, Debug)]
pub struct StudySettings {
    pub out: PathBuf,
    pub seeds: usize,
    /// Training episodes per run, the same for every method.
    pub episodes: usize,
    pub card: CardSettings,
    /// Changes to the training defaults under every method's overlay (e.g. `workers = 1`).
    pub base: TrainConfig,
    pub quiet: bool,
}

impl StudySettings {
    /// The study as the issue asks: 8 seeds, the default episode count, the full card.
    pub fn full(out: PathBuf, seeds: usize) -> Self {
        StudySettings {
            out,
            seeds,
            // At the default's budget: `ara3c train`'s preset and the study train as long.
            episodes: crate::run::presets::preset(crate::run::presets::DEFAULT_PRESET)
                .map(|p| p.episodes)
                .unwrap_or(TrainConfig::default().episodes),
            card: CardSettings::default(),
            base: TrainConfig {
                lr_schedule: crate::config::LrSchedule::Constant,
                ..TrainConfig::default()
            },
            quiet: false,
        }
    }

    /// A reduced study for tests: fewer training episodes, a lighter card.
    pub fn quick(out: PathBuf, seeds: usize) -> Self {
        StudySettings {
            episodes: 1000,
            card: CardSettings {
                episodes: 3,
                seed: 0,
                attack_episodes: 200,
            },
            ..Self::full(out, seeds)
        }
    }
}

/// The study `ara3c reproduce --study robustness` runs: `quick` or full, `episodes` over its
/// default, a TOML `config` over the training defaults (its `seed` and `episodes` are set per
/// run). The command line and ara3c.ray build it here, so both run the same study.
pub fn settings(
    out: PathBuf,
    seeds: usize,
    quick: bool,
    episodes: Option<usize>,
    config: Option<&Path>,
    quiet: bool,
) -> Result<StudySettings> {
    let mut s = if quick {
        StudySettings::quick(out, seeds)
    } else {
        StudySettings::full(out, seeds)
    };
    if let Some(e) = episodes {
        s.episodes = e;
    }
    if let Some(path) = config {
        s.base = TrainConfig::from_toml_file_over(&s.base, path)?;
        s.base.validate()?;
    }
    s.quiet = quiet;
    Ok(s)
}

/// The training config of `method` for `seed`. The study was measured with constant learning
/// rates (the defaults then); the methods keep them, so the study stays comparable.
pub fn method_config(s: &StudySettings, m: &Method, seed: usize) -> Result<TrainConfig> {
    let overlay: toml::Table = toml::from_str(m.overlay)
        .map_err(|e| anyhow::anyhow!("method {}: {}", m.name, e.message()))?;
    let mut cfg = s
        .base
        .with_overrides(overlay)
        .with_context(|| format!("method {}", m.name))?;
    cfg.seed = seed as u64;
    cfg.episodes = s.episodes;
    cfg.validate()
        .with_context(|| format!("method {}", m.name))?;
    Ok(cfg)
}

fn study_run_dir(s: &StudySettings, m: &Method, seed: usize) -> PathBuf {
    s.out.join("runs").join(format!("{}-seed{seed}", m.name))
}

/// The study's jobs, `(method, seed)`, in the order [`study`] runs them. Each is two steps,
/// [`train_job`] then [`card_job`], which a scheduler (ara3c.ray) may run anywhere that sees
/// `s.out`: [`study`] afterwards finds every run finished and every card cached, and only
/// assembles the report.
pub fn jobs(s: &StudySettings) -> Vec<(&'static str, usize)> {
    METHODS
        .iter()
        .flat_map(|m| (0..s.seeds).map(move |k| (m.name, k)))
        .collect()
}

fn method(name: &str) -> Result<&'static Method> {
    METHODS
        .iter()
        .find(|m| m.name == name)
        .ok_or_else(|| anyhow::anyhow!("the study has no method `{name}`"))
}

/// What every job needs first, once: the output folder and the oracle's reference returns
/// (`oracle.json`), so that jobs run side by side only read it.
pub fn prepare(s: &StudySettings) -> Result<()> {
    if s.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    std::fs::create_dir_all(&s.out)
        .with_context(|| format!("cannot create {}", s.out.display()))?;
    robustness::Reference::new(&s.base.env, &s.card, &s.out, s.quiet).map(|_| ())
}

/// Trains the run of `method` and `seed` into its folder, as [`study`] does (a finished run is
/// reused, an interrupted one resumes); returns the folder.
pub fn train_job(
    s: &StudySettings,
    method_name: &str,
    seed: usize,
    stop: &AtomicBool,
) -> Result<PathBuf> {
    let m = method(method_name)?;
    let dir = study_run_dir(s, m, seed);
    ensure_trained(s.quiet, method_config(s, m, seed)?, &dir, stop)?;
    Ok(dir)
}

/// The robustness card of a trained run, cached as [`study`] caches it.
pub fn card_job(
    s: &StudySettings,
    method_name: &str,
    seed: usize,
    stop: &AtomicBool,
) -> Result<()> {
    let m = method(method_name)?;
    let reference = robustness::Reference::new(&s.base.env, &s.card, &s.out, true)?;
    let dir = study_run_dir(s, m, seed);
    robustness::policy_card_cached(&dir, m.name, &reference, &s.card, &s.out, s.quiet, stop)
        .map(|_| ())
}

/// Runs the study into `s.out`; returns the report's path.
pub fn study(s: &StudySettings, stop: &AtomicBool) -> Result<PathBuf> {
    if s.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    std::fs::create_dir_all(&s.out)
        .with_context(|| format!("cannot create {}", s.out.display()))?;
    let env = s.base.env.clone();
    let reference = robustness::Reference::new(&env, &s.card, &s.out, s.quiet)?;
    let total = METHODS.len() * s.seeds;
    let mut cards: Vec<PolicyCard> = vec![];
    for (i, (m, seed)) in METHODS
        .iter()
        .flat_map(|m| (0..s.seeds).map(move |k| (m, k)))
        .enumerate()
    {
        if stop.load(Ordering::Relaxed) {
            return Err(crate::interrupt::Interrupted {
                saved: "run the same command again to continue".into(),
            }
            .into());
        }
        let dir = study_run_dir(s, m, seed);
        if !s.quiet {
            eprintln!("[{}/{total}] {} seed {seed}: training", i + 1, m.name);
        }
        ensure_trained(s.quiet, method_config(s, m, seed)?, &dir, stop)?;
        if !s.quiet {
            eprintln!(
                "[{}/{total}] {} seed {seed}: robustness card",
                i + 1,
                m.name
            );
        }
        cards.push(robustness::policy_card_cached(
            &dir, m.name, &reference, &s.card, &s.out, s.quiet, stop,
        )?);
    }
    let baselines: Vec<String> = BASELINES.iter().map(|b| b.to_string()).collect();
    let card = robustness::assemble(&reference, &s.card, cards, &baselines);
    card.write(&s.out)?;
    let path = s.out.join("REPORT.md");
    write_atomic(&path, report(s, &card).as_bytes())?;
    Ok(path)
}

fn metric<'a>(card: &'a Card, method: &str, name: &str) -> Option<&'a robustness::MetricSummary> {
    card.method(method)?
        .metrics
        .iter()
        .find(|m| m.metric == name)
}

fn cell(card: &Card, method: &str, name: &str) -> String {
    match metric(card, method, name) {
        Some(m) => match m.ci95 {
            Some((lo, hi)) => format!("{:.1} [{:.1}, {:.1}]", m.mean, lo, hi),
            None => format!("{:.1}", m.mean),
        },
        None => "-".into(),
    }
}

fn versus(card: &Card, method: &str, baseline: &str, name: &str) -> String {
    match card.comparison(method, baseline, name) {
        Some(c) => {
            let d = &c.difference;
            match d.ci95 {
                Some((lo, hi)) => format!("{:+.1} [{:+.1}, {:+.1}] {}", d.diff, lo, hi, c.verdict),
                None => format!("{:+.1} ({})", d.diff, c.verdict),
            }
        }
        None => "-".into(),
    }
}

/// `REPORT.md`: the settings, the per-method table, the paired intervals against each
/// baseline, the card's own tables and the figure.
fn report(s: &StudySettings, card: &Card) -> String {
    let mut o = String::new();
    let steps: Vec<String> = METHODS
        .iter()
        .map(|m| {
            let st: Vec<String> = unique_in_order(
                card.policies
                    .iter()
                    .filter(|p| p.method == m.name)
                    .map(|p| p.env_steps.map_or("?".into(), |n| n.to_string())),
            );
            format!("{} {}", m.name, st.join("/"))
        })
        .collect();
    let _ = writeln!(
        o,
        "# Robustness study\n\nara3c {}; robustness card v{CARD_VERSION}; {} seeds per method; {} training episodes \
         per run on `{}` (environment steps per run: {}); the card: {} episodes per condition, evaluation seed {}, \
         best-response attacker {} episodes at D = {}. Intervals are 95% t-intervals across seeds; paired \
         differences pair each method's seed k with the baseline's seed k. Each run's config is in runs/*/config.toml; \
         the battery is docs/robustness.md.\n",
        env!("CARGO_PKG_VERSION"),
        s.seeds,
        s.episodes,
        s.base.env,
        steps.join(", "),
        s.card.episodes,
        s.card.seed,
        s.card.attack_episodes,
        robustness::ATTACK_DIFFICULTY
    );
    let _ = writeln!(o, "## Methods\n");
    for m in METHODS {
        let _ = writeln!(o, "- `{}`: {}.", m.name, m.about);
    }
    let _ = writeln!(
        o,
        "\n## Per method\n\nMean [95% CI across seeds]. Clean return, card score and worst return: higher is better; \
         worst case (the largest gap to the oracle, card v2), exploitability (return lost to a fresh best-response \
         attacker), planned exploitability (return lost to the attacker that plans its pushes against the policy, card v3) \
         and wall time: lower is better.\n\n\
         | method | seeds | clean return | card score | worst case (gap) | worst return | exploitability | planned exploitability | wall s |\n|---|---|---|---|---|---|---|---|---|"
    );
    for m in METHODS {
        let runs = card.method(m.name).map_or(0, |x| x.runs);
        let _ = writeln!(
            o,
            "| {} | {runs} | {} | {} | {} | {} | {} | {} | {} |",
            m.name,
            cell(card, m.name, "clean"),
            cell(card, m.name, "score"),
            cell(card, m.name, "worst gap"),
            cell(card, m.name, "worst"),
            cell(card, m.name, "exploitability"),
            cell(card, m.name, "planned exploitability"),
            cell(card, m.name, "wall seconds")
        );
    }
    for b in BASELINES {
        let _ = writeln!(o, "\n## Against {b} (paired by seed)\n");
        if card.method(b).is_none() {
            let _ = writeln!(
                o,
                "`{b}` is not in this study yet (its row in `METHODS` is a placeholder): no comparison.\n"
            );
            continue;
        }
        let _ = writeln!(
            o,
            "method − {b}, mean [95% CI] and verdict (better/worse: the interval excludes 0).\n\n\
             | method | clean return | card score | worst case (gap) | worst return | exploitability | planned exploitability |\n|---|---|---|---|---|---|---|"
        );
        for m in METHODS.iter().filter(|m| m.name != b) {
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} | {} | {} |",
                m.name,
                versus(card, m.name, b, "clean"),
                versus(card, m.name, b, "score"),
                versus(card, m.name, b, "worst gap"),
                versus(card, m.name, b, "worst"),
                versus(card, m.name, b, "exploitability"),
                versus(card, m.name, b, "planned exploitability")
            );
        }
    }
    let _ = writeln!(
        o,
        "\n## The card\n\n![robustness card](card.png)\n\n{}\nData: card.json, conditions.csv; each run's card in policies/, its attacker in attacks/.",
        card.markdown()
    );
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_method_is_a_valid_config_with_the_same_step_budget() {
        let s = StudySettings::quick(PathBuf::from("/nonexistent"), 2);
        let mut names = vec![];
        for m in METHODS {
            let cfg = method_config(&s, m, 1).unwrap();
            assert_eq!((cfg.seed, cfg.episodes), (1, s.episodes), "{}", m.name);
            names.push(m.name);
        }
        for baseline in BASELINES {
            assert!(
                names.contains(&baseline),
                "baseline {baseline} is not a method"
            );
        }
        let unique = crate::stats::unique_in_order(names.iter());
        assert_eq!(unique.len(), names.len(), "method names repeat");
    }
}
