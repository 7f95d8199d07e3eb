//! The trainer: reproducibility, resume, convergence on a problem with a known optimum, and the
//! files of a run directory.

mod common;
use ara3c::config::{Algo, Schedule, TrainConfig};
use ara3c::env::bandit::TARGET;
use ara3c::experiments::eval::{self, EvalSettings, Opponent};
use ara3c::run::policy::{self, Actor};
use ara3c::run::{self, RunOptions};
use common::without_wall;
use std::path::Path;
use std::sync::atomic::AtomicBool;

fn train(cfg: &TrainConfig, dir: &Path) -> run::Summary {
    let opts = RunOptions {
        out: dir.to_path_buf(),
        quiet: true,
        ..Default::default()
    };
    run::train_run(cfg.clone(), &opts, &AtomicBool::new(false)).unwrap()
}

/// The defaults with constant learning rates: these tests were designed (resume with a longer
/// run, convergence margins) for the constant schedule; the linear one has its own tests.
fn defaults() -> TrainConfig {
    TrainConfig {
        lr_schedule: ara3c::config::LrSchedule::Constant,
        ..Default::default()
    }
}

fn small(seed: u64) -> TrainConfig {
    TrainConfig {
        episodes: 30,
        workers: 1,
        seed,
        checkpoint_every: 10,
        ..defaults()
    }
}

/// progress.csv without its wall-time column.
fn progress_without_wall(dir: &Path) -> Vec<String> {
    without_wall(&dir.join("progress.csv"))
}

#[test]
fn same_seed_one_worker_is_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("c"),
    );
    train(&small(3), &a);
    train(&small(3), &b);
    train(&small(4), &c);
    let pa = std::fs::read(a.join("policy.safetensors")).unwrap();
    assert_eq!(pa, std::fs::read(b.join("policy.safetensors")).unwrap());
    assert_ne!(
        pa,
        std::fs::read(c.join("policy.safetensors")).unwrap(),
        "the seed must matter"
    );
    let rows = progress_without_wall(&a);
    assert_eq!(rows.len(), 31);
    assert_eq!(rows, progress_without_wall(&b));
}

#[test]
fn resume_continues_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let (whole, split) = (tmp.path().join("whole"), tmp.path().join("split"));
    train(&small(5), &whole);
    train(
        &TrainConfig {
            episodes: 20,
            ..small(5)
        },
        &split,
    );
    let opts = RunOptions {
        out: split.clone(),
        resume: true,
        quiet: true,
        ..Default::default()
    };
    let s = run::train_run(small(5), &opts, &AtomicBool::new(false)).unwrap();
    assert_eq!(s.episodes_finished, 30);
    assert_eq!(
        std::fs::read(whole.join("policy.safetensors")).unwrap(),
        std::fs::read(split.join("policy.safetensors")).unwrap()
    );
    assert_eq!(progress_without_wall(&whole), progress_without_wall(&split));
}

#[test]
fn resume_refuses_changed_settings_and_missing_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("r");
    train(
        &TrainConfig {
            episodes: 5,
            ..small(1)
        },
        &dir,
    );
    let opts = RunOptions {
        out: dir.clone(),
        resume: true,
        quiet: true,
        ..Default::default()
    };
    let changed = TrainConfig {
        gamma: 0.5,
        ..small(1)
    };
    let err = run::train_run(changed, &opts, &AtomicBool::new(false))
        .unwrap_err()
        .to_string();
    assert!(err.contains("--episodes"), "{err}");
    // Starting a new run over an existing one is refused too.
    let fresh = RunOptions {
        out: dir.clone(),
        quiet: true,
        ..Default::default()
    };
    let err = run::train_run(small(1), &fresh, &AtomicBool::new(false))
        .unwrap_err()
        .to_string();
    assert!(err.contains("--resume"), "{err}");
    let nowhere = RunOptions {
        out: tmp.path().join("none"),
        resume: true,
        quiet: true,
        ..Default::default()
    };
    assert!(run::train_run(small(1), &nowhere, &AtomicBool::new(false)).is_err());
}

#[test]
fn a_stop_request_saves_a_checkpoint_that_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("stopped");
    let opts = RunOptions {
        out: dir.clone(),
        quiet: true,
        ..Default::default()
    };
    let s = run::train_run(small(2), &opts, &AtomicBool::new(true)).unwrap();
    assert!(s.interrupted);
    assert_eq!(s.episodes_finished, 0);
    assert!(dir.join("checkpoint.safetensors").exists());
    let resume = RunOptions {
        resume: true,
        ..opts
    };
    let s = run::train_run(small(2), &resume, &AtomicBool::new(false)).unwrap();
    assert!(!s.interrupted && s.episodes_finished == 30);
}

#[test]
fn corrupt_and_mismatched_checkpoints_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("c");
    train(
        &TrainConfig {
            episodes: 5,
            ..small(1)
        },
        &dir,
    );
    let ckpt = dir.join("checkpoint.safetensors");
    let good = std::fs::read(&ckpt).unwrap();
    let opts = RunOptions {
        out: dir.clone(),
        resume: true,
        quiet: true,
        ..Default::default()
    };
    std::fs::write(&ckpt, &good[..good.len() / 2]).unwrap();
    let err = format!(
        "{:#}",
        run::train_run(small(1), &opts, &AtomicBool::new(false)).unwrap_err()
    );
    assert!(
        err.contains("checkpoint") && err.contains("corrupt"),
        "{err}"
    );
    // A checkpoint of another architecture.
    let other = tmp.path().join("other");
    train(
        &TrainConfig {
            episodes: 5,
            actor_hidden: vec![16],
            ..small(1)
        },
        &other,
    );
    std::fs::copy(other.join("checkpoint.safetensors"), &ckpt).unwrap();
    let err = format!(
        "{:#}",
        run::train_run(small(1), &opts, &AtomicBool::new(false)).unwrap_err()
    );
    // The checkpoint remembers the config it was trained with, so the mismatch is named.
    assert!(err.contains("actor_hidden: [16] -> [200]"), "{err}");
    // A policy file is not a checkpoint.
    std::fs::copy(dir.join("policy.safetensors"), &ckpt).unwrap();
    let err = format!(
        "{:#}",
        run::train_run(small(1), &opts, &AtomicBool::new(false)).unwrap_err()
    );
    assert!(err.contains("ara3c-checkpoint"), "{err}");
}

#[test]
fn run_directory_records_config_seed_and_version() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("r");
    let cfg = TrainConfig {
        episodes: 4,
        seed: 11,
        ..small(11)
    };
    train(&cfg, &dir);
    let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(text.contains(env!("CARGO_PKG_VERSION")) && text.contains("seed = 11"));
    assert_eq!(run::read_run_config(&dir).unwrap(), cfg.resolved().unwrap());
    let summary: run::Summary =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        (
            summary.episodes_finished,
            summary.global_steps,
            summary.seed
        ),
        (4, 800, 11)
    );
    let header = std::fs::read_to_string(dir.join("progress.csv")).unwrap();
    assert!(header.starts_with(
        "episode,global_step,wall_seconds,worker,protagonist_return,adversary_return,moving_average,difficulty\n"
    ));
}

fn bandit_mu(dir: &Path) -> f64 {
    let file = policy::load_policy(dir).unwrap();
    let mut actor = Actor::new(file.protagonist);
    let mut out = [0.0];
    actor.act(&[1.0], None, &mut out);
    out[0]
}

/// Through the whole pipeline (workers, returns, advantages, RMSProp on the global network), the
/// protagonist finds the known best action of a one-step game, with and without an adversary,
/// and with several workers (locked and Hogwild).
#[test]
fn converges_on_a_problem_with_a_known_optimum() {
    let tmp = tempfile::tempdir().unwrap();
    // Raw rewards (no (r + 8)/8 scaling) and 20 000 one-step episodes: measured over 12 seeds,
    // μ then ends within 0.05 of the optimum for A3C and within 0.08 with an adversary; with
    // the pendulum's scaling and 3000 episodes it was still ±0.2 away for some seeds.
    let base = TrainConfig {
        env: "bandit".into(),
        episodes: 20_000,
        t_max: 1,
        actor_lr: 1e-3,
        reward_offset: 0.0,
        reward_scale: 1.0,
        workers: 1,
        ..defaults()
    };
    let mut cases = vec![];
    for seed in 0..3 {
        cases.push((
            format!("a3c-seed{seed}"),
            TrainConfig {
                algo: Algo::A3c,
                seed,
                ..base.clone()
            },
        ));
        cases.push((
            format!("ar-a3c-seed{seed}"),
            TrainConfig {
                difficulty: 0.1,
                seed,
                ..base.clone()
            },
        ));
    }
    cases.push((
        "a3c-2-workers".into(),
        TrainConfig {
            algo: Algo::A3c,
            workers: 2,
            ..base.clone()
        },
    ));
    // Lock-free updates race with two workers; they still find the optimum. (A3C, as the
    // locked two-worker case: with the adversary too, two racing workers once ended 0.11 away.)
    cases.push((
        "a3c-2-workers-hogwild".into(),
        TrainConfig {
            algo: Algo::A3c,
            workers: 2,
            hogwild: true,
            ..base.clone()
        },
    ));
    for (name, cfg) in cases {
        let dir = tmp.path().join(&name);
        train(&cfg, &dir);
        let mu = bandit_mu(&dir);
        assert!(
            (mu - TARGET).abs() < 0.1,
            "{name}: mu = {mu}, best action {TARGET}"
        );
    }
}

/// The adversary learns on −r: in the bandit it learns to push away from the target.
#[test]
fn adversary_learns_to_hurt() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("adv");
    let cfg = TrainConfig {
        env: "bandit".into(),
        episodes: 3000,
        t_max: 1,
        actor_lr: 1e-3,
        workers: 1,
        difficulty: 0.25,
        schedule: Schedule::Simultaneous,
        ..defaults()
    };
    train(&cfg, &dir);
    let file = policy::load_policy(&dir).unwrap();
    let mut adversary = Actor::new(file.adversary.unwrap());
    let mut out = [0.0];
    adversary.act(&[1.0], None, &mut out);
    assert!(
        out[0].abs() > 0.8,
        "adversary mean action {} should be near ±1 (its whole bound)",
        out[0]
    );
    // And evaluation against it is worse than without it.
    let settings = EvalSettings {
        env: "bandit".into(),
        physics: Default::default(),
        perturb: Default::default(),
        difficulty: 0.25,
        episodes: 5,
        seed: 0,
        stochastic: false,
    };
    let mut protagonist = Actor::new(file.protagonist);
    let clean = eval::evaluate(&mut protagonist, &mut Opponent::None, &settings).unwrap();
    let attacked = eval::evaluate(
        &mut protagonist,
        &mut Opponent::Trained(Box::new(adversary)),
        &settings,
    )
    .unwrap();
    assert!(
        attacked.stats.mean < clean.stats.mean - 0.1,
        "{} vs {}",
        attacked.stats.mean,
        clean.stats.mean
    );
}

/// The tensors' checksum (`tensors_sha256`) of a run's policy.
fn tensors_sha256(dir: &Path) -> String {
    policy::load_policy(dir).unwrap().metadata["tensors_sha256"].clone()
}

/// `envs_per_worker = 1` (the default) is the worker as it was before several environments
/// per worker existed, bit for bit. The checksums were recorded with the build before that
/// change (commit beb2acb, `ARA3C_KERNELS=portable ara3c train --episodes 30 --workers 1
/// --seed 7 …`): the robust default preset (AR-A3C, adaptive difficulty) and A3C with
/// t_max = 7. The exact kernels give the same bytes on every x86-64 CPU (docs/performance.md);
/// the fused `fma` level is only deterministic per build, so it cannot be golden.
#[cfg(target_arch = "x86_64")]
#[test]
fn one_env_per_worker_trains_the_weights_of_the_previous_worker() {
    golden_one_worker_runs(&[]);
}

/// Hogwild (`--hogwild`: no lock on the global network) with one worker is the locked run bit
/// for bit: the same golden checksums as the previous worker (nothing races with one worker,
/// and the update is the same kernel on the same numbers; `src/algo/global.rs`).
#[cfg(target_arch = "x86_64")]
#[test]
fn hogwild_with_one_worker_is_the_locked_run_bit_for_bit() {
    golden_one_worker_runs(&["--hogwild"]);
}

/// The two golden one-worker runs (see above), with `flags` added, against their checksums.
#[cfg(target_arch = "x86_64")]
fn golden_one_worker_runs(flags: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    // The first case is the robust preset as it was when these checksums were recorded (the
    // adaptive curriculum; the planned adversary and the randomisation of the damping, gravity
    // and speed limit came later, and are off here: a parameter given is not drawn): the test
    // pins the worker's arithmetic, not the preset.
    let nominal = ["--damping", "0", "--g", "10", "--max-speed", "8"];
    let cases: [(&[&str], &str); 2] = [
        (
            &[&["--planned-adversary", "0"][..], &nominal[..]].concat(),
            "c557bcad2a1e8137a3c929a5ff6e36fc4b7e83058d0f6be2c12315d9aa626a05",
        ),
        (
            &["--algo", "a3c", "--t-max", "7"],
            "5f24f773d5c78cd256779f21411dd61e6932d2293ab784aade66026e0cef6e1b",
        ),
    ];
    for (i, (extra, golden)) in cases.iter().enumerate() {
        let dir = tmp.path().join(format!("run{i}"));
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_ara3c"))
            .env("ARA3C_KERNELS", "portable")
            .args(["train", "--episodes", "30", "--workers", "1", "--seed", "7"])
            .args(["--envs-per-worker", "1", "--quiet", "--out"])
            .arg(&dir)
            .args(*extra)
            .args(flags)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(tensors_sha256(&dir), *golden, "{extra:?} {flags:?}");
    }
}

/// Several environments per worker: one worker is still deterministic, each finished
/// episode is booked once, the learning differs from one environment's (fewer, larger
/// updates), and it still finds the bandit's known optimum, with and without an adversary.
#[test]
fn several_envs_per_worker_are_deterministic_and_learn() {
    let tmp = tempfile::tempdir().unwrap();
    // As converges_on_a_problem_with_a_known_optimum; 4 environments make each update 4
    // samples, so a quarter of the updates: 40 000 episodes give 10 000 updates, at twice the
    // actor rate. Measured over seeds 0–5 (release build, fma kernels): |μ − target| at most
    // 0.019 for A3C and 0.069 for AR-A3C.
    let base = TrainConfig {
        env: "bandit".into(),
        episodes: 40_000,
        t_max: 1,
        actor_lr: 2e-3,
        reward_offset: 0.0,
        reward_scale: 1.0,
        workers: 1,
        envs_per_worker: 4,
        ..defaults()
    };
    let episodes_of = |dir: &Path| -> Vec<usize> {
        let mut e: Vec<usize> = progress_without_wall(dir)[1..]
            .iter()
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect();
        e.sort();
        e
    };
    for (name, cfg) in [
        (
            "a3c",
            TrainConfig {
                algo: Algo::A3c,
                ..base.clone()
            },
        ),
        (
            "ar-a3c",
            TrainConfig {
                difficulty: 0.1,
                ..base.clone()
            },
        ),
    ] {
        let dir = |what: &str| tmp.path().join(format!("{name}-{what}"));
        let short = TrainConfig {
            episodes: 2000,
            ..cfg.clone()
        };
        train(&short, &dir("a"));
        train(&short, &dir("b"));
        assert_eq!(
            tensors_sha256(&dir("a")),
            tensors_sha256(&dir("b")),
            "{name}: not deterministic"
        );
        assert_eq!(
            progress_without_wall(&dir("a")),
            progress_without_wall(&dir("b"))
        );
        assert_eq!(episodes_of(&dir("a")), (0..2000).collect::<Vec<_>>());
        let one = TrainConfig {
            envs_per_worker: 1,
            ..short
        };
        train(&one, &dir("one"));
        assert_ne!(
            tensors_sha256(&dir("one")),
            tensors_sha256(&dir("a")),
            "{name}: envs_per_worker changed nothing"
        );
        let s = train(&cfg, &dir("long"));
        assert_eq!(s.episodes_finished, 40_000);
        let mu = bandit_mu(&dir("long"));
        assert!(
            (mu - TARGET).abs() < 0.1,
            "{name}: mu = {mu}, best action {TARGET}"
        );
    }
}

/// A periodic checkpoint of a run with several environments per worker is taken while other
/// episodes are in play; resumed, it gives a complete run whose every episode from the
/// checkpoint on is played (again) and booked once.
#[test]
fn a_run_with_several_envs_per_worker_resumes_from_a_checkpoint() {
    use ara3c::algo::{self, Event};
    let cfg = TrainConfig {
        envs_per_worker: 3,
        checkpoint_every: 4,
        ..small(6)
    };
    let spec = ara3c::world::spec(&cfg.env, &cfg.physics).unwrap();
    let run = |state| {
        let (tx, rx) = std::sync::mpsc::channel();
        let state = algo::train(&cfg, state, &AtomicBool::new(false), tx).unwrap();
        let (mut episodes, mut checkpoints) = (vec![], vec![]);
        for e in rx {
            match e {
                Event::Episode(r) => episodes.push(r.episode),
                Event::Checkpoint(s) => checkpoints.push(*s),
                _ => {}
            }
        }
        (state, episodes, checkpoints)
    };
    let (whole, episodes, checkpoints) = run(algo::initial_state(&cfg, &spec));
    assert_eq!((whole.next_episode, whole.global_steps), (30, 30 * 200));
    assert_eq!(episodes.len(), 30);
    let mid = checkpoints[0].clone();
    assert!(mid.next_episode > 0 && mid.next_episode < 30);
    let (resumed, episodes, _) = run(mid.clone());
    let mut episodes = episodes;
    episodes.sort();
    assert_eq!(episodes, (mid.next_episode..30).collect::<Vec<_>>());
    let replayed = (30 - mid.next_episode) as u64 * 200;
    assert_eq!(
        (resumed.next_episode, resumed.global_steps),
        (30, mid.global_steps + replayed)
    );
    assert_ne!(resumed.agents, mid.agents, "the resumed run learned");
}
