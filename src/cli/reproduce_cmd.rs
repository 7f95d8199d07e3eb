//! `ara3c reproduce …` and `ara3c bench`.

use super::options::at_least_one;
use anyhow::{anyhow, bail, Context, Result};
use ara3c::config::TrainConfig;
use ara3c::experiments::bench::{
    bench_config, bench_once, median_rate, summary, BenchCase, BenchRun, BenchSettings,
    SOLVED_RETURN, SOLVE_EPISODES,
};
use ara3c::experiments::reproduce::{self, ReproduceSettings};
use ara3c::nn;
use ara3c::run::human_rate;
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
    /// Training episodes per run (default 10000, or 3000 with --quick; for the robustness
    /// study the default preset's 20000, or 1000 with --quick).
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
    /// The sim-to-real stage instead: pendulum-v0 policies (A3C, AR-A3C, the robust default)
    /// deployed on the rig model rig-v0, fine-tuned there vs trained from scratch, clog sweep and
    /// impact (docs/rig.md). --episodes: simulation episodes (default 3000).
    #[arg(long, conflicts_with_all = ["study", "config"])]
    rig: bool,
    /// With --rig: episodes of fine-tuning and of training from scratch on the rig [default: 300].
    #[arg(long, requires = "rig", value_parser = at_least_one)]
    rig_episodes: Option<usize>,
    /// With --rig: a rig-v0 parameter file for the rig's world (e.g. from `ara3c rig
    /// calibrate`, or `gear_ratio = 5`) [default: none, the model's defaults].
    #[arg(long, requires = "rig", value_name = "FILE")]
    rig_params: Option<PathBuf>,
    /// With --rig: evaluation episodes per return [default: 100, 30 with --quick].
    #[arg(long, requires = "rig", value_parser = at_least_one)]
    eval_episodes: Option<usize>,
    /// Run every training and card of the robustness study as a Ray task on the cluster at
    /// ADDRESS (`auto`, `ray://head:10001`, or `local` for a cluster on this machine) through
    /// the Python package (`python -m ara3c.ray`; the Python is $ARA3C_PYTHON or python3, with
    /// `ara3c` and `ray` installed). The results land in --out as a local run's do [default: none: the study runs here].
    #[arg(long, value_name = "ADDRESS", conflicts_with = "rig")]
    ray: Option<String>,
}

pub fn run_reproduce(cmd: ReproduceCmd, stop: &AtomicBool) -> Result<ExitCode> {
    if let Some(address) = &cmd.ray {
        if cmd.study != Study::Robustness {
            bail!("--ray runs the robustness study (--study robustness); the paper's reproduction runs locally");
        }
        return run_on_ray(&cmd, address);
    }
    if cmd.rig {
        return run_rig(cmd, stop);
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

fn run_rig(cmd: ReproduceCmd, stop: &AtomicBool) -> Result<ExitCode> {
    let out = cmd.out.clone().unwrap_or_else(|| PathBuf::from("rig"));
    let mut s = reproduce::RigSettings::new(out, cmd.seeds.unwrap_or(3));
    if cmd.quick {
        s.sim_episodes = 1000;
        s.eval_episodes = 30;
        s.impact_episodes = 5;
    }
    if let Some(e) = cmd.episodes {
        s.sim_episodes = e;
    }
    if let Some(e) = cmd.rig_episodes {
        s.rig_episodes = e;
    }
    if let Some(e) = cmd.eval_episodes {
        s.eval_episodes = e;
    }
    if let Some(path) = &cmd.rig_params {
        if !path.is_file() {
            bail!("--rig-params {}: no such file", path.display());
        }
        let abs = std::fs::canonicalize(path)
            .with_context(|| format!("--rig-params {}", path.display()))?;
        s.rig_physics.set("params_file", abs.display().to_string());
    }
    s.quiet = cmd.quiet;
    let started = Instant::now();
    let path = reproduce::rig_stage(&s, stop)?;
    println!(
        "wrote {} in {:.1} s",
        path.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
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
    // Asked first, so that a Python without the package gets our one line, not a traceback.
    let probe = std::process::Command::new(&python)
        .args(["-c", "import ara3c.ray, ray"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status();
    if !matches!(probe, Ok(s) if s.success()) {
        bail!("--ray runs `{python} -m ara3c.ray`, but {python} cannot import ara3c and ray: set ARA3C_PYTHON to a Python with both installed (pip install \"./python[ray]\"; see docs/scaling.md)");
    }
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
    /// a3c, ar-a3c (both agents learning, constant D) or robust (the default preset of `ara3c
    /// train`: AR-A3C with adaptive difficulty, the planned adversary and the damping
    /// randomised, at the bench's episode count) [default: all three].
    #[arg(long, value_name = "CASE")]
    algo: Option<BenchCase>,
    /// Worker threads of each run.
    #[arg(long, default_value_t = 2, value_parser = at_least_one)]
    workers: usize,
    /// Environments each worker steps at once (the config's envs_per_worker).
    #[arg(long, default_value_t = 1, value_parser = at_least_one)]
    envs_per_worker: usize,
    /// Episodes per run: the default config's 10 000, which reach −200 reliably (the robust
    /// preset trains 20 000; the bench keeps one count for every case).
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
    /// With --env-only: the task to step [default: pendulum-v1].
    #[arg(long, value_name = "NAME")]
    env: Option<String>,
    /// Measure the environment alone: env steps/s with random actions (one thread, then one
    /// per core at once) and, for a MuJoCo task, MuJoCo's physics-only rate beside it.
    #[arg(long, requires = "env")]
    env_only: bool,
    /// With --env-only: env steps per measurement.
    #[arg(long, default_value_t = 50_000, value_parser = at_least_one)]
    steps: usize,
}

impl BenchCmd {
    fn settings(&self) -> BenchSettings {
        BenchSettings {
            workers: self.workers,
            envs_per_worker: self.envs_per_worker,
            episodes: self.episodes,
            snapshot_every: self.snapshot_every,
        }
    }
}

/// One run of another build (`bench --repeat 1` of it), read from its output. Flags an older
/// build may not know are passed only when they are not the default.
fn bench_other(bin: &Path, case: BenchCase, cmd: &BenchCmd) -> Result<(BenchRun, bool)> {
    let mut c = std::process::Command::new(bin);
    c.args(["bench", "--algo", case.name()])
        .args(["--workers", &cmd.workers.to_string()])
        .args(["--episodes", &cmd.episodes.to_string()])
        .args(["--snapshot-every", &cmd.snapshot_every.to_string()])
        .args(["--repeat", "1"]);
    if cmd.envs_per_worker != 1 {
        c.args(["--envs-per-worker", &cmd.envs_per_worker.to_string()]);
    }
    let out = c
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

/// That `bin` is an ara3c build (`bin --version` says so), checked before anything is measured:
/// otherwise the first of this build's runs would be spent before the error.
fn check_other_build(bin: &std::path::Path) -> Result<()> {
    let out = std::process::Command::new(bin)
        .arg("--version")
        .output()
        .map_err(|e| anyhow!("--compare {}: cannot run it ({e})", bin.display()))?;
    if !out.status.success() || !String::from_utf8_lossy(&out.stdout).starts_with("ara3c") {
        anyhow::bail!(
            "--compare {}: not an ara3c build (`{} --version` does not print `ara3c …`)",
            bin.display(),
            bin.display()
        );
    }
    Ok(())
}

/// Training throughput and time-to-solve, best and median of `--repeat` runs, for A3C, AR-A3C
/// and the robust default ([`ara3c::experiments::bench`]); with `--compare`, the same for
/// another build, alternating runs so that both see the same machine load.
pub fn run_bench(cmd: BenchCmd) -> Result<ExitCode> {
    if cmd.env_only {
        return run_env_bench(&cmd);
    }
    if cmd.env.is_some() {
        bail!("--env is only for --env-only (training throughput is measured on pendulum-v1)");
    }
    let kernels = nn::check_kernels_env().map_err(|e| anyhow!(e))?;
    let cases = match cmd.algo {
        Some(a) => vec![a],
        None => BenchCase::ALL.to_vec(),
    };
    let repeat = cmd.repeat;
    if let Some(bin) = &cmd.compare {
        check_other_build(bin)?;
    }
    let settings = cmd.settings();
    let cfg0 = bench_config(cases[0], &settings)?;
    println!(
        "{} episodes of {} with {} worker{} × {} environment{}, {} kernels; solved = deterministic \
         eval ({} episodes) ≥ {} at a snapshot (every {} episodes)",
        cmd.episodes,
        cfg0.env,
        cmd.workers,
        if cmd.workers == 1 { "" } else { "s" },
        cmd.envs_per_worker,
        if cmd.envs_per_worker == 1 { "" } else { "s" },
        kernels,
        SOLVE_EPISODES,
        SOLVED_RETURN,
        cfg0.checkpoint_every
    );
    // The older build of `--compare` may not bench every case: then it is left out.
    if cmd.compare.is_some() && cases.len() > 1 {
        println!("(a case the other build does not know is measured for this build only)");
    }
    let this = std::env::current_exe().context("cannot find this binary")?;
    for &a in &cases {
        let cfg = bench_config(a, &settings)?;
        let (mut mine, mut other) = (vec![], vec![]);
        let mut other_knows = true;
        let mut other_ok = cmd.compare.is_some();
        for i in 1..=repeat {
            let run = match &cmd.compare {
                // Both builds as child processes, alternating: the same conditions for each.
                Some(_) => bench_other(&this, a, &cmd)?.0,
                None => bench_once(&cfg)?,
            };
            println!("{a} {}", run.line(i));
            mine.push(run);
            if let (Some(bin), true) = (&cmd.compare, other_ok) {
                match bench_other(bin, a, &cmd) {
                    Ok((run, knows)) => {
                        other_knows &= knows;
                        println!("{a} {} [{}]", run.line(i), bin.display());
                        other.push(run);
                    }
                    Err(e) if a == BenchCase::Robust => {
                        println!("{a} [{}]: not measured ({e:#})", bin.display());
                        other_ok = false;
                    }
                    Err(e) => return Err(e),
                }
            }
        }
        let (rate, solve) = summary(&mine, true);
        println!("{a}: steps/s {rate}; time-to-solve {solve}");
        if let (Some(bin), false) = (&cmd.compare, other.is_empty()) {
            let (rate, solve) = summary(&other, other_knows);
            println!(
                "{a} [{}]: steps/s {rate}; time-to-solve {solve}",
                bin.display()
            );
            println!(
                "{a}: this build / other = {:.2}× (median steps/s)",
                median_rate(&mine) / median_rate(&other)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `bench --env NAME --env-only`: the task's env steps/s (median of `--repeat`), one thread
/// and one per core, beside MuJoCo's physics-only rate for a MuJoCo task.
fn run_env_bench(cmd: &BenchCmd) -> Result<ExitCode> {
    use ara3c::env::params::EnvParams;
    use ara3c::experiments::env_bench;
    let name = cmd.env.as_deref().unwrap_or("pendulum-v1");
    let params = EnvParams::new();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "{name}: {} env steps per measurement, median of {}",
        cmd.steps, cmd.repeat
    );
    let (mut one, mut all, mut physics) = (vec![], vec![], vec![]);
    for i in 1..=cmd.repeat {
        let r1 = env_bench::env_rate(name, &params, cmd.steps, i as u64)?;
        let rn = env_bench::parallel_env_rate(name, &params, cmd.steps, cores)?;
        let rp = env_bench::physics_rate(name, cmd.steps)?;
        let p = rp.map_or(String::new(), |r| {
            format!(", MuJoCo physics only {}", human_rate(r))
        });
        println!(
            "run {i}: env 1 thread {}, {cores} threads {}{p}",
            human_rate(r1),
            human_rate(rn)
        );
        one.push(r1);
        all.push(rn);
        physics.extend(rp);
    }
    let (m1, mn) = (median(one), median(all));
    println!(
        "env, 1 thread: {}; {cores} threads at once: {} ({:.2}x)",
        human_rate(m1),
        human_rate(mn),
        mn / m1
    );
    if !physics.is_empty() {
        let mp = median(physics);
        println!("MuJoCo physics only (mj_step x frame skip, random ctrl, no resets), 1 thread: {}; env / physics = {:.2}", human_rate(mp), m1 / mp);
    }
    Ok(ExitCode::SUCCESS)
}
