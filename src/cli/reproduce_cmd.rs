//! `ara3c reproduce …` and `ara3c bench`.

use super::options::at_least_one;
use anyhow::{anyhow, bail, Context, Result};
use ara3c::algo::{self, agents::PROTAGONIST};
use ara3c::env::registry;
use ara3c::experiments::eval::{self, EvalSettings, Opponent};
use ara3c::experiments::reproduce::{self, ReproduceSettings};
use ara3c::nn;
use ara3c::run::config::{Algo, TrainConfig};
use ara3c::run::human_rate;
use ara3c::run::policy::{Actor, StoredAgent};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// Which study `reproduce` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Study {
    /// The paper's figures and claims (AR-A3C vs A3C).
    Paper,
    /// Every training method at equal environment steps, measured by the robustness card.
    Robustness,
}

#[derive(Args)]
pub struct ReproduceCmd {
    /// paper: the paper's figures; robustness: every method on the robustness card.
    #[arg(long, value_enum, default_value = "paper")]
    study: Study,
    /// Output folder: figures (PNG), their data (CSV), REPORT.md, and the runs (default
    /// `paper`, or `robustness` for the robustness study).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seeds per algorithm (default 5, or 8 for the robustness study).
    #[arg(long, value_parser = at_least_one)]
    seeds: Option<usize>,
    /// Reduced episodes everywhere, for CI and a first look: fewer training and evaluation
    /// episodes than the paper's, so its verdicts are indicative only.
    #[arg(long)]
    quick: bool,
    /// Training episodes per run (default 10000, or 3000 with --quick; 1000 for the quick
    /// robustness study).
    #[arg(long, value_parser = at_least_one)]
    episodes: Option<usize>,
    /// TOML changes to the paper's training settings, for both algorithms (algo, seed and
    /// episodes are set per run), e.g. `difficulty = 0.4` or `schedule = "alternating"`; with
    /// `--study robustness`, changes to the training defaults under every method's own.
    #[arg(long)]
    config: Option<PathBuf>,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// Run every training and card of the robustness study as a Ray task on the cluster at
    /// ADDRESS (`auto`, `ray://head:10001`, or `local` for a cluster on this machine) through
    /// the Python package (`python -m ara3c.ray`; the Python is $ARA3C_PYTHON or python3, with
    /// `ara3c` and `ray` installed). The results land in --out as a local run's do.
    #[arg(long, value_name = "ADDRESS")]
    ray: Option<String>,
}

pub fn run_reproduce(cmd: ReproduceCmd, stop: &AtomicBool) -> Result<ExitCode> {
    if let Some(address) = &cmd.ray {
        if cmd.study != Study::Robustness {
            bail!("--ray runs the robustness study (--study robustness); the paper's reproduction runs locally");
        }
        return run_on_ray(&cmd, address);
    }
    if cmd.study == Study::Robustness {
        return run_study(cmd, stop);
    }
    let out = cmd.out.clone().unwrap_or_else(|| PathBuf::from("paper"));
    let seeds = cmd.seeds.unwrap_or(5);
    let mut s = if cmd.quick {
        ReproduceSettings::quick(out, seeds)
    } else {
        ReproduceSettings::full(out, seeds)
    };
    if let Some(e) = cmd.episodes {
        s.episodes = e;
    }
    if let Some(path) = &cmd.config {
        refuse_per_run_fields(path, &["algo", "seed", "episodes"])?;
        s.training = TrainConfig::from_toml_file_over(&s.training, path)?;
        s.training.validate()?;
    }
    s.quiet = cmd.quiet;
    let started = Instant::now();
    let path = reproduce::reproduce(&s, stop)?;
    println!(
        "wrote {} in {:.1} s",
        path.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// `reproduce --config` sets the training settings the runs share; the fields each run sets
/// itself would be overridden without a word, so a file that sets one is refused.
fn refuse_per_run_fields(path: &Path, fields: &[&str]) -> Result<()> {
    // An unreadable or malformed file is reported by the config reader, with its line.
    let Some(table) = std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
    else {
        return Ok(());
    };
    if let Some(field) = fields.iter().find(|f| table.contains_key(**f)) {
        bail!(
            "--config {} sets `{field}`, which reproduce sets per run ({}): remove it; --seeds says how many seeds, --episodes how long each run trains",
            path.display(),
            fields.join(", ")
        );
    }
    Ok(())
}

/// `reproduce --study robustness --ray ADDRESS`: the Python package's Ray driver
/// (`python/ara3c/ray.py`) runs the study. Why through Python: Ray's scheduler, object store
/// and fault tolerance are Python's (Ray has no Rust client); each task calls the library
/// in-process through the package, so the work is the same as here.
fn run_on_ray(cmd: &ReproduceCmd, address: &str) -> Result<ExitCode> {
    let python = std::env::var("ARA3C_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = cmd
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("robustness"));
    let mut c = std::process::Command::new(&python);
    c.args(["-m", "ara3c.ray", "study", "--address", address, "--out"])
        .arg(&out)
        .arg("--seeds")
        .arg(cmd.seeds.unwrap_or(8).to_string());
    if cmd.quick {
        c.arg("--quick");
    }
    if let Some(e) = cmd.episodes {
        c.arg("--episodes").arg(e.to_string());
    }
    if let Some(path) = &cmd.config {
        refuse_per_run_fields(path, &["seed", "episodes"])?;
        c.arg("--config").arg(path);
    }
    if cmd.quiet {
        c.arg("--quiet");
    }
    let status = c.status().with_context(|| {
        format!("--ray runs `{python} -m ara3c.ray`, which did not start (set ARA3C_PYTHON to a Python with the ara3c package and ray installed)")
    })?;
    Ok(if status.success() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(status.code().unwrap_or(1).clamp(1, 255) as u8)
    })
}

fn run_study(cmd: ReproduceCmd, stop: &AtomicBool) -> Result<ExitCode> {
    let out = cmd
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("robustness"));
    let seeds = cmd.seeds.unwrap_or(8);
    if let Some(path) = &cmd.config {
        refuse_per_run_fields(path, &["seed", "episodes"])?;
    }
    let s = reproduce::study::settings(
        out,
        seeds,
        cmd.quick,
        cmd.episodes,
        cmd.config.as_deref(),
        cmd.quiet,
    )?;
    let started = Instant::now();
    let path = reproduce::study(&s, stop)?;
    println!(
        "wrote {} in {:.1} s",
        path.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct BenchCmd {
    /// ar-a3c (both agents learning) or a3c [default: both].
    #[arg(long)]
    algo: Option<Algo>,
    /// Worker threads of each run.
    #[arg(long, default_value_t = 2, value_parser = at_least_one)]
    workers: usize,
    /// Episodes per run: the default config's 10 000, which reach −200 reliably.
    #[arg(long, default_value_t = 10_000, value_parser = at_least_one)]
    episodes: usize,
    /// Repetitions; the best and the median are printed.
    #[arg(long, default_value_t = 3, value_parser = at_least_one)]
    repeat: usize,
    /// Episodes between the snapshots that time-to-solve evaluates.
    #[arg(long, default_value_t = 100, value_parser = at_least_one)]
    snapshot_every: usize,
    /// Another `ara3c` binary (e.g. the previous release) to measure in the same way, its runs
    /// alternating with this one's [default: none].
    #[arg(long, value_name = "ARA3C_BINARY")]
    compare: Option<PathBuf>,
}

/// Evaluation episodes of a snapshot, and the mean return that counts as solved.
const SOLVE_EPISODES: usize = 10;
const SOLVED_RETURN: f64 = -200.0;

/// One measured run.
#[derive(Clone, Copy, Debug)]
struct BenchRun {
    steps: u64,
    secs: f64,
    /// Training seconds (and episodes) at the first snapshot that evaluates ≥ −200.
    solved: Option<(f64, usize)>,
}

impl BenchRun {
    fn rate(&self) -> f64 {
        self.steps as f64 / self.secs
    }

    /// The one line a run prints; `parse` reads it back (also from another build's output).
    fn line(&self, i: usize) -> String {
        let solved = match self.solved {
            Some((t, ep)) => format!(", solved at {t:.3} s (episode {ep})"),
            None => ", not solved".to_string(),
        };
        format!(
            "run {i}: {} steps in {:.3} s = {}{solved}",
            self.steps,
            self.secs,
            human_rate(self.rate())
        )
    }

    /// Reads a `run …:` line, as this build and older builds print it (older ones have no
    /// time-to-solve: `solved` is then None and `knows_solve` false).
    fn parse(line: &str) -> Option<(BenchRun, bool)> {
        // "run 1: …" (older builds) or "a3c run 1: …" (this one).
        let rest = &line[line.find("run ")? + 4..];
        let (_, rest) = rest.split_once(": ")?;
        let (steps, rest) = rest.split_once(" steps in ")?;
        let (secs, rest) = rest.split_once(" s")?;
        let solved = rest.split_once("solved at ").and_then(|(_, r)| {
            let (t, r) = r.split_once(" s (episode ")?;
            let ep = r.trim_end_matches(')');
            Some((t.parse().ok()?, ep.parse().ok()?))
        });
        let knows = rest.contains("solved");
        Some((
            BenchRun {
                steps: steps.parse().ok()?,
                secs: secs.parse().ok()?,
                solved,
            },
            knows,
        ))
    }
}

fn bench_config(algo: Algo, cmd: &BenchCmd) -> TrainConfig {
    TrainConfig {
        algo,
        workers: cmd.workers,
        episodes: cmd.episodes,
        checkpoint_every: cmd.snapshot_every,
        ..TrainConfig::default()
    }
}

/// One training run without the run directory's I/O. The workers send a snapshot of the global
/// networks every `checkpoint_every` episodes (as for a checkpoint, stamped with its training
/// seconds); they are evaluated after the run, so evaluation takes none of the measured time.
/// Time-to-solve is the training time of the first snapshot whose deterministic evaluation (μ
/// actions, [`SOLVE_EPISODES`] episodes of the clean environment, seed 0) averages ≥ −200: it
/// is as fine as the snapshot spacing.
fn bench_once(cfg: &TrainConfig) -> Result<BenchRun> {
    cfg.validate()?;
    let spec = registry::spec(&cfg.env, &cfg.physics)?;
    let (tx, rx) = std::sync::mpsc::channel();
    let collect = std::thread::spawn(move || {
        rx.into_iter()
            .filter_map(|e| match e {
                algo::Event::Checkpoint(s) => Some(s),
                _ => None,
            })
            .collect::<Vec<_>>()
    });
    let start = Instant::now();
    // Ctrl-C / SIGTERM stop the measurement (a partial run measures nothing).
    let state = algo::train(
        cfg,
        algo::initial_state(cfg, &spec),
        ara3c::interrupt::flag(),
        tx,
    )?;
    ara3c::interrupt::check(|| "the benchmark stopped before its run finished".to_string())?;
    let secs = start.elapsed().as_secs_f64();
    let mut snapshots = collect
        .join()
        .map_err(|_| anyhow!("the snapshot collector panicked"))?;
    snapshots.push(Box::new(state.clone()));
    let settings = EvalSettings {
        env: cfg.env.clone(),
        physics: cfg.physics.clone(),
        perturb: Default::default(),
        difficulty: 0.0,
        episodes: SOLVE_EPISODES,
        seed: 0,
        stochastic: false,
    };
    let mut solved = None;
    for snap in &snapshots {
        let Some(agent) = snap.agent(PROTAGONIST) else {
            continue;
        };
        let mut actor = Actor::new(StoredAgent {
            nets: agent.nets.clone(),
            params: agent.global.params.clone(),
            obs_history: cfg.obs_history,
        });
        let report = eval::evaluate(&mut actor, &mut Opponent::None, &settings)?;
        if report.stats.mean >= SOLVED_RETURN {
            solved = Some((snap.wall_seconds, snap.next_episode));
            break;
        }
    }
    Ok(BenchRun {
        steps: state.global_steps,
        secs,
        solved,
    })
}

/// One run of another build (`bench --repeat 1` of it), read from its output.
fn bench_other(bin: &Path, algo: Algo, cmd: &BenchCmd) -> Result<(BenchRun, bool)> {
    let out = std::process::Command::new(bin)
        .args(["bench", "--algo", &algo.to_string()])
        .args(["--workers", &cmd.workers.to_string()])
        .args(["--episodes", &cmd.episodes.to_string()])
        .args(["--repeat", "1"])
        .output()
        .with_context(|| format!("cannot run {}", bin.display()))?;
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        bail!(
            "{} bench failed: {}",
            bin.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    text.lines()
        .find_map(BenchRun::parse)
        .ok_or_else(|| anyhow!("{} bench printed no `run 1: …` line", bin.display()))
}

/// "best X, median Y" of steps/s, and of time-to-solve over the runs that solved.
fn summary(runs: &[BenchRun], knows_solve: bool) -> (String, String) {
    let mut rates: Vec<f64> = runs.iter().map(BenchRun::rate).collect();
    rates.sort_by(f64::total_cmp);
    let rate = format!(
        "best {}, median {}",
        human_rate(rates[rates.len() - 1]),
        human_rate(rates[rates.len() / 2])
    );
    let mut solve: Vec<f64> = runs.iter().filter_map(|r| r.solved.map(|s| s.0)).collect();
    solve.sort_by(f64::total_cmp);
    let solve = if !knows_solve {
        "not reported by that build".to_string()
    } else if solve.is_empty() {
        format!("not solved in {} runs", runs.len())
    } else {
        format!(
            "best {:.2} s, median {:.2} s ({} of {} solved)",
            solve[0],
            solve[solve.len() / 2],
            solve.len(),
            runs.len()
        )
    };
    (rate, solve)
}

/// Training throughput (environment steps per second, without the run directory's I/O) and
/// time-to-solve, best and median of `--repeat` runs, for A3C and AR-A3C; with `--compare`, the
/// same for another build, alternating runs so that both see the same machine load.
pub fn run_bench(cmd: BenchCmd) -> Result<ExitCode> {
    let kernels = nn::check_kernels_env().map_err(|e| anyhow!(e))?;
    let algos = match cmd.algo {
        Some(a) => vec![a],
        None => vec![Algo::A3c, Algo::ArA3c],
    };
    let repeat = cmd.repeat;
    let cfg0 = bench_config(algos[0], &cmd);
    println!(
        "{} episodes of {} with {} workers, {} kernels; solved = deterministic eval ({} episodes) \
         ≥ {} at a snapshot (every {} episodes)",
        cmd.episodes,
        cfg0.env,
        cmd.workers,
        kernels,
        SOLVE_EPISODES,
        SOLVED_RETURN,
        cfg0.checkpoint_every
    );
    let this = std::env::current_exe().context("cannot find this binary")?;
    for &a in &algos {
        let cfg = bench_config(a, &cmd);
        let (mut mine, mut other) = (vec![], vec![]);
        let mut other_knows = true;
        for i in 1..=repeat {
            let run = match &cmd.compare {
                // Both builds as child processes, alternating: the same conditions for each.
                Some(_) => bench_other(&this, a, &cmd)?.0,
                None => bench_once(&cfg)?,
            };
            println!("{a} {}", run.line(i));
            mine.push(run);
            if let Some(bin) = &cmd.compare {
                let (run, knows) = bench_other(bin, a, &cmd)?;
                other_knows &= knows;
                println!("{a} {} [{}]", run.line(i), bin.display());
                other.push(run);
            }
        }
        let (rate, solve) = summary(&mine, true);
        println!("{a}: steps/s {rate}; time-to-solve {solve}");
        if let Some(bin) = &cmd.compare {
            let (rate, solve) = summary(&other, other_knows);
            println!(
                "{a} [{}]: steps/s {rate}; time-to-solve {solve}",
                bin.display()
            );
            let med = |v: &[BenchRun]| {
                let mut r: Vec<f64> = v.iter().map(BenchRun::rate).collect();
                r.sort_by(f64::total_cmp);
                r[r.len() / 2]
            };
            println!(
                "{a}: this build / other = {:.2}× (median steps/s)",
                med(&mine) / med(&other)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::BenchRun;

    #[test]
    fn run_lines_read_back_from_this_and_older_builds() {
        let r = BenchRun {
            steps: 2_000_000,
            secs: 1.5,
            solved: Some((0.75, 4300)),
        };
        let (back, knows) = BenchRun::parse(&r.line(1)).unwrap();
        assert!(knows);
        assert_eq!(
            (back.steps, back.secs, back.solved),
            (2_000_000, 1.5, Some((0.75, 4300)))
        );
        let (old, knows) =
            BenchRun::parse("run 1: 1000000 steps in 0.812 s = 1.23M steps/s").unwrap();
        assert!(!knows);
        assert_eq!((old.steps, old.secs, old.solved), (1_000_000, 0.812, None));
        let (ns, knows) =
            BenchRun::parse("run 2: 10 steps in 1.000 s = 10 steps/s, not solved").unwrap();
        assert!(knows && ns.solved.is_none());
        assert!(BenchRun::parse("ar-a3c: steps/s best 1M").is_none());
        let (tagged, _) = BenchRun::parse("a3c run 3: 5 steps in 2.000 s = 2 steps/s").unwrap();
        assert_eq!(tagged.steps, 5);
    }
}
