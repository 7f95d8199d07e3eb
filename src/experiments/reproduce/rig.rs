//! `ara3c reproduce --rig`: the paper's sim-to-real experiment (§4.4) on the rig model
//! `rig-v0` — policies trained on `pendulum-v0` deployed on the rig with its mismatch (the
//! drop), fine-tuned there for 300 episodes with the original rig settings (the recovery),
//! against the same 300 episodes from scratch, then figure 5's clog sweep (20–80 g) and figure
//! 7's impact on the rig, for A3C, AR-A3C and the robust default preset, over several seeds
//! with 95 % intervals.
//!
//! Resumable and cached as `reproduce` is: every run is a run directory reused when finished
//! and resumed when interrupted (a fine-tuning run is redone when its origin was retrained),
//! and every measurement is a JSON file keyed by what it was computed from (the policy's
//! fingerprint, the world, the evaluation episodes and seed), so a rerun recomputes only what
//! changed.
//!
//! Why the local model and not the twin for every number: the twin in lock-step is the model
//! behind rosbridge (`tests/rig_cli.rs` checks that `eval` agrees on both), at 22k steps/s
//! instead of millions; the stage deploys the zero-shot policies on an in-process twin once,
//! over the real rosbridge path, and reports that number beside the local one.

use super::training::ensure_trained;
use super::*;
use crate::env::params::EnvParams;
use crate::env::rig::RigConfig;
use crate::run::finetune;
use crate::run::presets;

/// A method of the experiment: how its simulation policy is trained.
pub struct RigMethod {
    pub name: &'static str,
    pub about: &'static str,
    /// The simulation config of a seed (episodes set by the caller).
    sim: fn(seed: u64, episodes: usize) -> Result<TrainConfig>,
}

/// A3C, AR-A3C (the paper's settings) and the robust default of `ara3c train`, each trained
/// on `pendulum-v0`.
pub const RIG_METHODS: &[RigMethod] = &[
    RigMethod {
        name: "a3c",
        about: "plain A3C at the paper's settings (`--preset paper --algo a3c`)",
        sim: |seed, episodes| Ok(paper_config(Algo::A3c, seed, episodes)),
    },
    RigMethod {
        name: "ar-a3c",
        about: "AR-A3C at the paper's settings, D = 0.2 (`--preset paper`)",
        sim: |seed, episodes| Ok(paper_config(Algo::ArA3c, seed, episodes)),
    },
    RigMethod {
        name: "robust",
        about: "the robust default of `ara3c train` (AR-A3C, adaptive D in [0, 0.8], the planned adversary in a quarter of the episodes)",
        sim: |seed, episodes| {
            Ok(TrainConfig {
                seed,
                episodes,
                env: "pendulum-v0".into(),
                ..presets::preset(presets::DEFAULT_PRESET)?
            })
        },
    },
];

/// What the rig stage runs.
#[derive(Clone, Debug)]
pub struct RigSettings {
    pub out: PathBuf,
    pub seeds: usize,
    /// Training episodes of each simulation run (`pendulum-v0`).
    pub sim_episodes: usize,
    /// Episodes of fine-tuning and of training from scratch on the rig (the paper's 300).
    pub rig_episodes: usize,
    /// Evaluation episodes of each return.
    pub eval_episodes: usize,
    /// Episodes of each impact measurement, and their length.
    pub impact_episodes: usize,
    pub impact_steps: usize,
    /// The rig's world: `rig-v0` parameters over its defaults (e.g. `gear_ratio`, or
    /// `params_file` from `ara3c rig calibrate`).
    pub rig_physics: EnvParams,
    /// Deploy the zero-shot policies on an in-process twin over rosbridge too.
    pub twin: bool,
    pub quiet: bool,
}

impl RigSettings {
    /// The defaults: 3 seeds, 3000 simulation episodes (as `scripts/rig-transfer.sh` had),
    /// 300 on the rig, 100 evaluation episodes, 20 impact episodes of 600 steps.
    pub fn new(out: PathBuf, seeds: usize) -> RigSettings {
        RigSettings {
            out,
            seeds,
            sim_episodes: 3000,
            rig_episodes: 300,
            eval_episodes: 100,
            impact_episodes: 20,
            impact_steps: 600,
            rig_physics: EnvParams::new(),
            twin: true,
            quiet: false,
        }
    }
}

const RIG: &str = "rig-v0";
const CLOGS: [f64; 4] = [0.02, 0.04, 0.06, 0.08];
const RIG_STAGES: usize = 6;

/// The three policies of a method and seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Sim,
    FineTuned,
    Scratch,
}

impl Kind {
    fn dir_prefix(self) -> &'static str {
        match self {
            Kind::Sim => "sim",
            Kind::FineTuned => "ft",
            Kind::Scratch => "scratch",
        }
    }
}

fn rig_run_dir(s: &RigSettings, kind: Kind, method: &str, seed: usize) -> PathBuf {
    s.out
        .join("runs")
        .join(format!("{}-{method}-seed{seed}", kind.dir_prefix()))
}

fn note(s: &RigSettings, msg: &str) {
    if !s.quiet {
        eprintln!("{msg}");
    }
}

fn stopped(stop: &AtomicBool) -> Result<()> {
    if stop.load(Ordering::Relaxed) {
        return Err(crate::interrupt::Interrupted {
            saved: "run the same command again to continue".into(),
        }
        .into());
    }
    Ok(())
}

/// The rig config of a fine-tuning run from `sim` (the `rig-finetune` preset over the origin's
/// own network settings), or, with `scratch`, the same settings without the origin.
fn rig_config(s: &RigSettings, sim: &Path, seed: usize, scratch: bool) -> Result<TrainConfig> {
    let base = presets::base_config(sim)?;
    let mut physics = base.physics.clone();
    physics.merge(s.rig_physics.0.clone());
    let cfg = TrainConfig {
        seed: seed as u64,
        episodes: s.rig_episodes,
        physics,
        init_from: if scratch {
            String::new()
        } else {
            base.init_from.clone()
        },
        ..base
    };
    cfg.validate()?;
    Ok(cfg)
}

/// A fine-tuning run whose origin was retrained since (another checkpoint) is redone.
fn drop_stale_finetune(dir: &Path, sim: &Path) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(dir.join(finetune::ORIGIN_FILE)) else {
        return Ok(());
    };
    let origin: finetune::Origin = serde_json::from_str(&text)?;
    let ckpt = std::fs::read(sim.join(policy::CHECKPOINT_FILE))
        .with_context(|| format!("cannot read {}'s checkpoint", sim.display()))?;
    if origin.checkpoint_sha256 != policy::sha256_hex(&ckpt) {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    Ok(())
}

/// One evaluation, cached under everything it depends on.
fn measured_return(
    s: &RigSettings,
    dir: &Path,
    env: &str,
    physics: &EnvParams,
    name: &str,
) -> Result<f64> {
    let resolved = world::resolve(env, physics)?;
    let key = serde_json::json!({
        "what": "return",
        "policy": fingerprint(dir)?,
        "env": env,
        "physics": resolved.0,
        "episodes": s.eval_episodes,
        "seed": EVAL_SEED,
    });
    let path = s.out.join("measured").join(format!("{name}.json"));
    let st: Stats = cached_json(s.quiet, &path, key, || {
        deterministic_return(s, dir, env, physics)
    })?;
    Ok(st.mean)
}

/// What an impact measurement keeps.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct ImpactResult {
    episodes: usize,
    recovered: usize,
    /// Mean seconds to settle, an episode that never settles counting as the rest of it.
    mean_seconds: f64,
    /// Mean reward at each step.
    per_step: Vec<f64>,
}

fn measured_impact(
    s: &RigSettings,
    dir: &Path,
    impact: Impact,
    name: &str,
) -> Result<ImpactResult> {
    let resolved = world::resolve(RIG, &s.rig_physics)?;
    let key = serde_json::json!({
        "what": "impact",
        "policy": fingerprint(dir)?,
        "physics": resolved.0,
        "impact": impact.to_string(),
        "episodes": s.impact_episodes,
        "steps": s.impact_steps,
        "seed": EVAL_SEED,
    });
    let path = s.out.join("measured").join(format!("{name}.json"));
    cached_json(s.quiet, &path, key, || {
        let file = load(dir)?;
        let mut actor = Actor::new(file.protagonist);
        let settings = EvalSettings {
            env: RIG.into(),
            physics: s.rig_physics.clone(),
            perturb: Default::default(),
            difficulty: 0.0,
            episodes: s.impact_episodes,
            seed: EVAL_SEED,
            stochastic: false,
        };
        let r = recover::recover(
            &mut actor,
            &mut Opponent::None,
            &settings,
            impact,
            s.impact_steps,
        )?;
        if r.interrupted {
            return Err(crate::interrupt::Interrupted {
                saved: "the rig stage stopped during an impact measurement; run the same command again to continue".into(),
            }
            .into());
        }
        let dt = world::spec(RIG, &s.rig_physics)?.time_step();
        let horizon = s.impact_steps.saturating_sub(impact.start + impact.steps) as f64 * dt;
        let t: Vec<f64> = r
            .recovery_seconds
            .iter()
            .map(|t| t.unwrap_or(horizon))
            .collect();
        Ok(ImpactResult {
            episodes: r.episodes,
            recovered: r.recovered,
            mean_seconds: t.iter().sum::<f64>() / t.len().max(1) as f64,
            per_step: r.per_step.iter().map(|p| p.mean_reward).collect(),
        })
    })
}

/// The return statistics of a run's protagonist (μ actions, no adversary) on `env`, with the
/// stage's evaluation episodes and seed: what every cached return of the stage measures.
fn deterministic_return(
    s: &RigSettings,
    dir: &Path,
    env: &str,
    physics: &EnvParams,
) -> Result<Stats> {
    let file = load(dir)?;
    let mut actor = Actor::new(file.protagonist);
    let settings = EvalSettings {
        env: env.into(),
        physics: physics.clone(),
        perturb: Default::default(),
        difficulty: 0.0,
        episodes: s.eval_episodes,
        seed: EVAL_SEED,
        stochastic: false,
    };
    Ok(eval::evaluate(&mut actor, &mut Opponent::None, &settings)?.stats)
}

/// The zero-shot return over rosbridge: the policy on an in-process twin (lock-step) serving
/// the same world.
fn measured_on_twin(s: &RigSettings, dir: &Path, name: &str) -> Result<f64> {
    let resolved = world::resolve(RIG, &s.rig_physics)?;
    let key = serde_json::json!({
        "what": "return on the twin (lock-step, rosbridge)",
        "policy": fingerprint(dir)?,
        "physics": resolved.0,
        "episodes": s.eval_episodes,
        "seed": EVAL_SEED,
    });
    let path = s.out.join("measured").join(format!("{name}.json"));
    let st: Stats = cached_json(s.quiet, &path, key, || {
        let cfg = crate::rig::TwinConfig {
            physics: s.rig_physics.clone(),
            ..crate::rig::TwinConfig::new(RIG)
        };
        let twin = crate::rig::TwinHandle::start(cfg, "127.0.0.1:0".parse().expect("valid"))?;
        deterministic_return(s, dir, &twin.url(""), &s.rig_physics)
    })?;
    Ok(st.mean)
}

/// Every number of one method and seed.
#[derive(Clone, Debug, Default)]
struct SeedResult {
    sim: f64,
    zero_shot: f64,
    twin: Option<f64>,
    fine_tuned: f64,
    scratch: f64,
    clog_zero_shot: Vec<f64>,
    clog_fine_tuned: Vec<f64>,
    impact_zero_shot: Option<ImpactResult>,
    impact_fine_tuned: Option<ImpactResult>,
}

fn with_mass(p: &EnvParams, m: f64) -> EnvParams {
    let mut p = p.clone();
    p.set("end_mass", m);
    p
}

fn ci_cell(xs: &[f64], digits: usize) -> String {
    match Stats::of(xs) {
        Some(st) => mean_with_ci(&st, digits),
        None => "-".into(),
    }
}

fn stats_band(xs: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    // xs[seed][point] → per point: mean, low, high.
    let n = xs.first().map_or(0, Vec::len);
    let mut out = (vec![], vec![], vec![]);
    for i in 0..n {
        let col: Vec<f64> = xs.iter().map(|v| v[i]).collect();
        let st = Stats::of(&col).expect("finite returns");
        let (lo, hi) = if st.n >= claims::MIN_SEEDS {
            (st.ci95_low, st.ci95_high)
        } else {
            (st.mean, st.mean)
        };
        out.0.push(st.mean);
        out.1.push(lo);
        out.2.push(hi);
    }
    out
}

/// Runs the rig stage into `s.out`; returns the report's path.
pub fn rig_stage(s: &RigSettings, stop: &AtomicBool) -> Result<PathBuf> {
    if s.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    std::fs::create_dir_all(&s.out)
        .with_context(|| format!("cannot create {}", s.out.display()))?;
    let rig_cfg = RigConfig::from_params(&s.rig_physics)?;
    // The adversary motor's limit: the strongest impact the rig can deliver.
    let impact = Impact::torque(
        (rig_cfg.max_motor_torque() * 1e4).round() / 1e4,
        s.impact_steps / 2,
        10,
    );
    let started = std::time::Instant::now();

    // 1–3: the runs; 4–6: the measurements.
    train_runs(s, stop)?;
    let mut results: Vec<Vec<SeedResult>> = vec![];
    for m in RIG_METHODS {
        let mut per_seed = vec![];
        for seed in 0..s.seeds {
            stopped(stop)?;
            per_seed.push(measure_seed(s, m, seed, impact)?);
        }
        results.push(per_seed);
    }

    let report = write_report(
        s,
        &rig_cfg,
        impact,
        &results,
        started.elapsed().as_secs_f64(),
    )?;
    let path = s.out.join("REPORT.md");
    write_atomic(&path, report.as_bytes())?;
    Ok(path)
}

/// Stages 1–3 of every method and seed: trained in simulation, fine-tuned on the rig, and
/// from scratch on the rig (each skipped when its run is already complete).
fn train_runs(s: &RigSettings, stop: &AtomicBool) -> Result<()> {
    for m in RIG_METHODS {
        for seed in 0..s.seeds {
            stopped(stop)?;
            let sim = rig_run_dir(s, Kind::Sim, m.name, seed);
            note(
                s,
                &format!(
                    "[1/{RIG_STAGES}] {} seed {seed}: {} episodes on pendulum-v0",
                    m.name, s.sim_episodes
                ),
            );
            ensure_trained(s.quiet, (m.sim)(seed as u64, s.sim_episodes)?, &sim, stop)?;
            let ft = rig_run_dir(s, Kind::FineTuned, m.name, seed);
            drop_stale_finetune(&ft, &sim)?;
            note(
                s,
                &format!(
                    "[2/{RIG_STAGES}] {} seed {seed}: fine-tuning {} episodes on {RIG}",
                    m.name, s.rig_episodes
                ),
            );
            ensure_trained(s.quiet, rig_config(s, &sim, seed, false)?, &ft, stop)?;
            note(
                s,
                &format!(
                    "[3/{RIG_STAGES}] {} seed {seed}: {} episodes from scratch on {RIG}",
                    m.name, s.rig_episodes
                ),
            );
            let scratch = rig_run_dir(s, Kind::Scratch, m.name, seed);
            ensure_trained(s.quiet, rig_config(s, &sim, seed, true)?, &scratch, stop)?;
        }
    }

    Ok(())
}

/// Stages 4–6 of one method and seed: returns in simulation and on the rig (zero-shot,
/// fine-tuned, from scratch, on the twin), under clogs, and after an impact.
fn measure_seed(s: &RigSettings, m: &RigMethod, seed: usize, impact: Impact) -> Result<SeedResult> {
    note(
        s,
        &format!(
            "[4/{RIG_STAGES}] {} seed {seed}: returns on pendulum-v0 and {RIG}",
            m.name
        ),
    );
    let dir = |k| rig_run_dir(s, k, m.name, seed);
    let tag = |what: &str| format!("{}-seed{seed}-{what}", m.name);
    let sim_cfg = run::read_run_config(&dir(Kind::Sim))?;
    let mut r = SeedResult {
        sim: measured_return(
            s,
            &dir(Kind::Sim),
            &sim_cfg.env,
            &sim_cfg.physics,
            &tag("sim"),
        )?,
        zero_shot: measured_return(s, &dir(Kind::Sim), RIG, &s.rig_physics, &tag("zero-shot"))?,
        fine_tuned: measured_return(
            s,
            &dir(Kind::FineTuned),
            RIG,
            &s.rig_physics,
            &tag("fine-tuned"),
        )?,
        scratch: measured_return(s, &dir(Kind::Scratch), RIG, &s.rig_physics, &tag("scratch"))?,
        ..Default::default()
    };
    if s.twin {
        r.twin = Some(measured_on_twin(
            s,
            &dir(Kind::Sim),
            &tag("twin-zero-shot"),
        )?);
    }
    note(
        s,
        &format!("[5/{RIG_STAGES}] {} seed {seed}: clog 20-80 g", m.name),
    );
    for &mass in &CLOGS {
        let p = with_mass(&s.rig_physics, mass);
        let g = (mass * 1000.0).round();
        r.clog_zero_shot.push(measured_return(
            s,
            &dir(Kind::Sim),
            RIG,
            &p,
            &tag(&format!("zero-shot-clog{g}g")),
        )?);
        r.clog_fine_tuned.push(measured_return(
            s,
            &dir(Kind::FineTuned),
            RIG,
            &p,
            &tag(&format!("fine-tuned-clog{g}g")),
        )?);
    }
    note(
        s,
        &format!("[6/{RIG_STAGES}] {} seed {seed}: impact {impact}", m.name),
    );
    r.impact_zero_shot = Some(measured_impact(
        s,
        &dir(Kind::Sim),
        impact,
        &tag("zero-shot-impact"),
    )?);
    r.impact_fine_tuned = Some(measured_impact(
        s,
        &dir(Kind::FineTuned),
        impact,
        &tag("fine-tuned-impact"),
    )?);
    Ok(r)
}

fn col(rs: &[SeedResult], f: impl Fn(&SeedResult) -> f64) -> Vec<f64> {
    rs.iter().map(f).collect()
}

fn paired(
    rs: &[SeedResult],
    a: impl Fn(&SeedResult) -> f64,
    b: impl Fn(&SeedResult) -> f64,
) -> Difference {
    let a: Vec<(u64, f64)> = rs
        .iter()
        .enumerate()
        .map(|(i, r)| (i as u64, a(r)))
        .collect();
    let b: Vec<(u64, f64)> = rs
        .iter()
        .enumerate()
        .map(|(i, r)| (i as u64, b(r)))
        .collect();
    paired_difference(&a, &b)
}

fn write_report(
    s: &RigSettings,
    rig: &RigConfig,
    impact: Impact,
    results: &[Vec<SeedResult>],
    seconds: f64,
) -> Result<String> {
    let mut r = String::new();
    let changes = eval::physics_changes(RIG, &s.rig_physics, &Default::default());
    let intervals = if s.seeds >= claims::MIN_SEEDS {
        "Cells are the mean across seeds [95% t-interval]; differences are paired by seed."
    } else {
        "One seed: no intervals."
    };
    let _ = writeln!(
        r,
        "# Sim-to-real on the rig model\n\nara3c {}; {} seeds per method; {} training episodes on \
         `pendulum-v0`, then {} episodes on `{RIG}`{} (motor torque at full current {:.3} N·m, \
         {:.0} % of the largest gravity torque) fine-tuned with the `rig-finetune` preset \
         (γ = 0.6, D = 0.2, adversary off for the first 100 episodes, protagonist only) or from \
         scratch with the same settings. Returns: {} deterministic episodes on evaluation seed \
         {EVAL_SEED}, the task's own reward (`pendulum-v0`: 200 steps; `{RIG}`: 250 steps, the \
         rig's cost). {intervals} This report took {seconds:.0} s (cached parts are reused).\n",
        env!("CARGO_PKG_VERSION"),
        s.seeds,
        s.sim_episodes,
        s.rig_episodes,
        if changes.is_empty() || changes == "default" {
            String::new()
        } else {
            format!(" ({changes})")
        },
        rig.max_motor_torque(),
        100.0 * rig.max_motor_torque() / rig.gravity_torque(),
        s.eval_episodes,
    );
    let _ = writeln!(r, "Methods:\n");
    for m in RIG_METHODS {
        let _ = writeln!(r, "- `{}`: {}", m.name, m.about);
    }
    r.push('\n');

    let twin = s.twin;
    let _ = writeln!(
        r,
        "## Transfer\n\n| method | on pendulum-v0 | {RIG} zero-shot |{} fine-tuned {} | scratch {} |\n|---|---|---|{}---|---|",
        if twin { " twin zero-shot (rosbridge) |" } else { "" },
        s.rig_episodes,
        s.rig_episodes,
        if twin { "---|" } else { "" },
    );
    for (m, rs) in RIG_METHODS.iter().zip(results) {
        let twin_cell = if twin {
            let t: Vec<f64> = rs.iter().filter_map(|x| x.twin).collect();
            format!(" {} |", ci_cell(&t, 1))
        } else {
            String::new()
        };
        let _ = writeln!(
            r,
            "| {} | {} | {} |{twin_cell} {} | {} |",
            m.name,
            ci_cell(&col(rs, |x| x.sim), 1),
            ci_cell(&col(rs, |x| x.zero_shot), 1),
            ci_cell(&col(rs, |x| x.fine_tuned), 1),
            ci_cell(&col(rs, |x| x.scratch), 1),
        );
    }
    let _ = writeln!(
        r,
        "\nPer seed (pendulum-v0 → zero-shot → fine-tuned; scratch):\n\n| method | seed | pendulum-v0 | zero-shot |{} fine-tuned | scratch |\n|---|---|---|---|{}---|---|",
        if twin { " twin |" } else { "" },
        if twin { "---|" } else { "" },
    );
    for (m, rs) in RIG_METHODS.iter().zip(results) {
        for (i, x) in rs.iter().enumerate() {
            let t = x.twin.map_or(String::new(), |t| format!(" {t:.1} |"));
            let _ = writeln!(
                r,
                "| {} | {i} | {:.1} | {:.1} |{t} {:.1} | {:.1} |",
                m.name, x.sim, x.zero_shot, x.fine_tuned, x.scratch
            );
        }
    }
    let _ = writeln!(
        r,
        "\n| method | drop (zero-shot − pendulum-v0) | recovery (fine-tuned − zero-shot) | fine-tuned − scratch |\n|---|---|---|---|"
    );
    for (m, rs) in RIG_METHODS.iter().zip(results) {
        let _ = writeln!(
            r,
            "| {} | {} | {} | {} |",
            m.name,
            paired(rs, |x| x.zero_shot, |x| x.sim).describe(1),
            paired(rs, |x| x.fine_tuned, |x| x.zero_shot).describe(1),
            paired(rs, |x| x.fine_tuned, |x| x.scratch).describe(1),
        );
    }
    r.push('\n');

    // Figure: transfer, clog, impact.
    let mut transfer = vec![];
    let mut clog = vec![];
    let mut hit = vec![];
    for (m, rs) in RIG_METHODS.iter().zip(results) {
        let rows: Vec<Vec<f64>> = rs
            .iter()
            .map(|x| vec![x.sim, x.zero_shot, x.fine_tuned, x.scratch])
            .collect();
        let (y, lo, hi) = stats_band(&rows);
        transfer.push(plot::Series {
            label: m.name.into(),
            x: vec![0.0, 1.0, 2.0, 3.0],
            y,
            band: Some((lo, hi)),
        });
        for (label, pick) in [
            (
                "zero-shot",
                (|x: &SeedResult| x.clog_zero_shot.clone()) as fn(&SeedResult) -> Vec<f64>,
            ),
            ("fine-tuned", |x: &SeedResult| x.clog_fine_tuned.clone()),
        ] {
            let rows: Vec<Vec<f64>> = rs.iter().map(pick).collect();
            let (y, lo, hi) = stats_band(&rows);
            clog.push(plot::Series {
                label: format!("{} {label}", m.name),
                x: CLOGS.iter().map(|g| g * 1000.0).collect(),
                y,
                band: Some((lo, hi)),
            });
        }
        let curves: Vec<Vec<f64>> = rs
            .iter()
            .filter_map(|x| x.impact_fine_tuned.as_ref().map(|i| i.per_step.clone()))
            .collect();
        if let Some(len) = curves.iter().map(Vec::len).min().filter(|&l| l > 0) {
            let y: Vec<f64> = (0..len)
                .map(|i| curves.iter().map(|c| c[i]).sum::<f64>() / curves.len() as f64)
                .collect();
            hit.push(plot::Series {
                label: format!("{} fine-tuned", m.name),
                x: (0..len).map(|i| i as f64).collect(),
                y,
                band: None,
            });
        }
    }
    let mut charts = vec![
        Chart {
            title: format!(
                "transfer (mean, 95% CI across seeds): 0 = on pendulum-v0, 1 = {RIG} zero-shot, 2 = fine-tuned {} episodes, 3 = from scratch {}",
                s.rig_episodes, s.rig_episodes
            ),
            x_label: "stage".into(),
            y_label: "return".into(),
            series: transfer,
        },
        Chart {
            title: format!("figure 5 on {RIG}: return vs clog at the rod's end"),
            x_label: "clog (g)".into(),
            y_label: "return".into(),
            series: clog,
        },
    ];
    if !hit.is_empty() {
        charts.push(Chart {
            title: format!("figure 7 on {RIG}: reward per step, impact {impact}"),
            x_label: "step".into(),
            y_label: "reward (mean over seeds)".into(),
            series: hit,
        });
    }
    plot::stacked_charts(&s.out.join("rig-transfer.png"), &charts)?;
    let _ = writeln!(r, "![transfer, clog, impact](rig-transfer.png)\n");

    let _ = writeln!(
        r,
        "## Figure 5 on the rig: clog at the rod's end\n\n| method | policy |{} |\n|---|---|{}",
        CLOGS
            .iter()
            .map(|g| format!(" {:.0} g", g * 1000.0))
            .collect::<Vec<_>>()
            .join(" |"),
        "---|".repeat(CLOGS.len())
    );
    for (m, rs) in RIG_METHODS.iter().zip(results) {
        for (label, zs) in [("zero-shot", true), ("fine-tuned", false)] {
            let cells: Vec<String> = (0..CLOGS.len())
                .map(|i| {
                    ci_cell(
                        &col(rs, |x| {
                            if zs {
                                x.clog_zero_shot[i]
                            } else {
                                x.clog_fine_tuned[i]
                            }
                        }),
                        1,
                    )
                })
                .collect();
            let _ = writeln!(r, "| {} | {label} | {} |", m.name, cells.join(" | "));
        }
    }
    r.push('\n');

    let _ = writeln!(
        r,
        "## Figure 7 on the rig: impact\n\n{impact}: {:.3} N·m (the adversary motor's limit) from step {} for {} steps of {}-step episodes, {} episodes per policy. Recovered: episodes that settle upright (|θ| < 0.1 rad for 1 s) after the impact, summed over seeds; seconds to settle: mean across seeds [95% CI], an episode that never settles counting as the rest of it.\n\n| method | policy | recovered | seconds to settle |\n|---|---|---|---|",
        impact.force, impact.start, impact.steps, s.impact_steps, s.impact_episodes
    );
    for (m, rs) in RIG_METHODS.iter().zip(results) {
        for (label, zs) in [("zero-shot", true), ("fine-tuned", false)] {
            let im: Vec<&ImpactResult> = rs
                .iter()
                .filter_map(|x| {
                    if zs {
                        x.impact_zero_shot.as_ref()
                    } else {
                        x.impact_fine_tuned.as_ref()
                    }
                })
                .collect();
            let rec: usize = im.iter().map(|i| i.recovered).sum();
            let n: usize = im.iter().map(|i| i.episodes).sum();
            let secs: Vec<f64> = im.iter().map(|i| i.mean_seconds).collect();
            let _ = writeln!(
                r,
                "| {} | {label} | {rec}/{n} | {} |",
                m.name,
                ci_cell(&secs, 2)
            );
        }
    }
    r.push('\n');
    Ok(r)
}
