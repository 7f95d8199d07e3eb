//! Training that ends on a good policy (issue 14): evaluations during training, the best policy
//! kept, learning-rate schedules, and the choice of policy on the command line.

mod common;
use ara3c::algo::TrainState;
use ara3c::config::{Algo, LrSchedule, SelectOn, TrainConfig};
use ara3c::experiments::eval::{self, EvalSettings, Opponent};
use ara3c::run::evaluation::{eval_seed, read_best};
use ara3c::run::observer::RunObserver;
use ara3c::run::policy::{self, Actor};
use ara3c::run::{self, RunOptions};
use common::{ara3c, assert_clear_error, without_wall};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

fn opts(dir: &Path) -> RunOptions {
    RunOptions {
        out: dir.to_path_buf(),
        quiet: true,
        ..Default::default()
    }
}

fn train(cfg: &TrainConfig, dir: &Path) -> run::Summary {
    run::train_run(cfg.clone(), &opts(dir), &AtomicBool::new(false)).unwrap()
}

/// One worker, 30 episodes, an evaluation of 3 episodes every 10.
fn small(seed: u64) -> TrainConfig {
    TrainConfig {
        episodes: 30,
        workers: 1,
        seed,
        checkpoint_every: 10,
        eval_every: 10,
        eval_episodes: 3,
        ..Default::default()
    }
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap()
}

/// (episode, mean, is_best) of every row of evals.csv.
fn evals(dir: &Path) -> Vec<(usize, f64, bool)> {
    std::fs::read_to_string(dir.join("evals.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), f[5].parse().unwrap(), f[9] == "true")
        })
        .collect()
}

#[test]
fn evals_are_at_every_eval_every_and_best_is_the_best_snapshot() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    // Constant learning rates: a run stopped at the best episode then ends on the same weights
    // (a linear schedule depends on the run's length).
    let cfg = TrainConfig {
        algo: Algo::A3c,
        lr_schedule: LrSchedule::Constant,
        ..small(7)
    };
    let s = train(&cfg, &dir);
    let rows = evals(&dir);
    assert_eq!(
        rows.iter().map(|r| r.0).collect::<Vec<_>>(),
        vec![10, 20, 30]
    );
    let (best_ep, best_mean, _) = rows.iter().copied().fold(
        (0, f64::NEG_INFINITY, false),
        |b, r| if r.1 > b.1 { r } else { b },
    );
    assert_eq!(
        (s.best_episode, s.best_score),
        (Some(best_ep), Some(best_mean))
    );
    // A row is marked best exactly when it beat every row before it.
    let mut so_far = f64::NEG_INFINITY;
    for &(ep, mean, is_best) in &rows {
        assert_eq!(is_best, mean > so_far, "row {ep}");
        so_far = so_far.max(mean);
    }
    let recorded = read_best(&dir.join("best.safetensors")).unwrap();
    assert_eq!((recorded.episode, recorded.score), (best_ep, best_mean));

    // Its score, recomputed from the file, is the recorded one.
    let best = policy::load_policy(&dir.join("best.safetensors")).unwrap();
    let settings = EvalSettings {
        env: cfg.env.clone(),
        physics: cfg.physics.clone(),
        perturb: cfg.perturb.clone(),
        difficulty: 0.0,
        episodes: cfg.eval_episodes,
        seed: eval_seed(&cfg),
        stochastic: false,
    };
    let mut actor = Actor::new(best.protagonist.clone());
    let again = eval::evaluate(&mut actor, &mut Opponent::None, &settings).unwrap();
    assert_eq!(again.stats.mean, best_mean);

    // And its weights are those the run had at that episode: a run stopped there ends on them.
    let short = tmp.path().join("short");
    train(
        &TrainConfig {
            episodes: best_ep,
            eval_every: 0,
            ..cfg.clone()
        },
        &short,
    );
    assert_eq!(
        policy::load_policy(&short).unwrap().protagonist,
        best.protagonist
    );
}

#[test]
fn evaluation_is_deterministic_and_leaves_training_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let (off, a, b) = (
        tmp.path().join("off"),
        tmp.path().join("a"),
        tmp.path().join("b"),
    );
    let on = TrainConfig {
        select_on: SelectOn::Adversary,
        ..small(3)
    };
    train(
        &TrainConfig {
            eval_every: 0,
            ..on.clone()
        },
        &off,
    );
    train(&on, &a);
    train(&on, &b);
    assert!(!off.join("evals.csv").exists() && !off.join("best.safetensors").exists());
    let policy = read(&off.join("policy.safetensors"));
    assert_eq!(policy, read(&a.join("policy.safetensors")));
    assert_eq!(policy, read(&b.join("policy.safetensors")));
    assert_eq!(
        without_wall(&off.join("progress.csv")),
        without_wall(&a.join("progress.csv"))
    );
    let ea = without_wall(&a.join("evals.csv"));
    assert_eq!(ea.len(), 4);
    assert!(ea[1].starts_with("10,2000,adversary,0.2,"), "{}", ea[1]);
    assert_eq!(ea, without_wall(&b.join("evals.csv")));
    assert_eq!(
        read(&a.join("best.safetensors")),
        read(&b.join("best.safetensors"))
    );
    // best.safetensors is a policy file like policy.safetensors: both agents.
    let best = policy::load_policy(&a.join("best.safetensors")).unwrap();
    assert!(best.adversary.is_some());
}

/// Copies the run directory as it is when the checkpoint at episode `at` is written, as a run
/// killed right after it would leave it (a stop request races the workers; this does not).
struct CopyAt {
    at: usize,
    from: PathBuf,
    to: PathBuf,
    cfg: TrainConfig,
}

impl RunObserver for CopyAt {
    fn on_checkpoint(&mut self, state: &TrainState) -> anyhow::Result<()> {
        if state.next_episode == self.at {
            std::fs::create_dir_all(&self.to)?;
            for f in [
                "config.toml",
                "progress.csv",
                "evals.csv",
                "best.safetensors",
            ] {
                std::fs::copy(self.from.join(f), self.to.join(f))?;
            }
            policy::save_checkpoint(&self.to.join("checkpoint.safetensors"), state, &self.cfg)?;
        }
        Ok(())
    }
}

#[test]
fn resume_with_linear_lr_and_evaluations_equals_an_uninterrupted_run() {
    let tmp = tempfile::tempdir().unwrap();
    let (whole, split, constant) = (
        tmp.path().join("whole"),
        tmp.path().join("split"),
        tmp.path().join("constant"),
    );
    let cfg = TrainConfig {
        lr_schedule: LrSchedule::Linear,
        select_on: SelectOn::Random,
        ..small(5)
    };
    let copy = CopyAt {
        at: 20,
        from: whole.clone(),
        to: split.clone(),
        cfg: cfg.clone(),
    };
    run::train_run_with(
        cfg.clone(),
        &opts(&whole),
        &AtomicBool::new(false),
        None,
        vec![Box::new(copy)],
    )
    .unwrap();
    assert_eq!(evals(&split).len(), 2);
    let resume = RunOptions {
        resume: true,
        ..opts(&split)
    };
    let s = run::train_run(cfg.clone(), &resume, &AtomicBool::new(false)).unwrap();
    assert_eq!(s.episodes_finished, 30);
    for f in ["policy.safetensors", "best.safetensors"] {
        assert_eq!(read(&whole.join(f)), read(&split.join(f)), "{f}");
    }
    for f in ["progress.csv", "evals.csv"] {
        assert_eq!(
            without_wall(&whole.join(f)),
            without_wall(&split.join(f)),
            "{f}"
        );
    }
    let whole_summary: run::Summary =
        serde_json::from_slice(&read(&whole.join("summary.json"))).unwrap();
    assert_eq!(
        (s.best_episode, s.best_score),
        (whole_summary.best_episode, whole_summary.best_score)
    );
    // The schedule is in the config and changes the run.
    let text = std::fs::read_to_string(split.join("config.toml")).unwrap();
    assert!(text.contains("lr_schedule = \"linear\""), "{text}");
    train(
        &TrainConfig {
            lr_schedule: LrSchedule::Constant,
            ..cfg
        },
        &constant,
    );
    assert_ne!(
        read(&whole.join("policy.safetensors")),
        read(&constant.join("policy.safetensors"))
    );
}

#[test]
fn a_resumed_run_keeps_a_better_best_from_before() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let cfg = TrainConfig {
        algo: Algo::A3c,
        episodes: 20,
        ..small(9)
    };
    train(&cfg, &dir);
    // Pretend the best so far scored higher than anything the run will reach: the resumed run
    // must not replace it.
    let best = policy::load_policy(&dir.join("best.safetensors")).unwrap();
    let agents = [(
        "protagonist",
        &best.protagonist.nets,
        &best.protagonist.params,
    )];
    let meta = [
        ("best_episode".to_string(), "10".to_string()),
        ("best_score".to_string(), "-1.0".to_string()),
    ];
    policy::save_policy_with(&dir.join("best.safetensors"), &agents, &cfg, &meta).unwrap();
    let before = read(&dir.join("best.safetensors"));
    let resume = RunOptions {
        resume: true,
        ..opts(&dir)
    };
    let s = run::train_run(
        TrainConfig {
            episodes: 40,
            ..cfg
        },
        &resume,
        &AtomicBool::new(false),
    )
    .unwrap();
    assert_eq!((s.best_episode, s.best_score), (Some(10), Some(-1.0)));
    assert_eq!(read(&dir.join("best.safetensors")), before);
    let rows = evals(&dir);
    assert_eq!(
        rows.iter().map(|r| r.0).collect::<Vec<_>>(),
        vec![10, 20, 30, 40]
    );
    assert!(rows[2..].iter().all(|r| !r.2));
}

fn eval_mean(args: &[&str]) -> f64 {
    let mut all = vec!["eval", "--episodes", "3", "--json"];
    all.extend_from_slice(args);
    let o = ara3c(&all);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    v["stats"]["mean"].as_f64().unwrap()
}

#[test]
fn the_command_line_chooses_the_final_or_the_best_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let o = ara3c(&[
        "train",
        "--algo",
        "a3c",
        "--episodes",
        "20",
        "--workers",
        "1",
        "--eval-every",
        "10",
        "--eval-episodes",
        "2",
        "--lr-schedule",
        "linear",
        "--out",
        d,
        "--log-json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.iter().filter(|l| l["type"] == "episode").count(), 20);
    let eval_lines: Vec<_> = lines.iter().filter(|l| l["type"] == "eval").collect();
    assert_eq!(eval_lines.len(), 2);
    assert_eq!(eval_lines[1]["episode"], 20);
    let best_file = dir.join("best.safetensors");
    let b = best_file.to_str().unwrap();
    let best = eval_mean(&["--policy", d, "--policy-choice", "best"]);
    assert_eq!(best, eval_mean(&["--policy", b]));
    let final_ = eval_mean(&["--policy", d]);
    assert_eq!(
        final_,
        eval_mean(&["--policy", d, "--policy-choice", "final"])
    );
    // The config next to best.safetensors is found: the run's own adversary and D.
    let o = ara3c(&[
        "eval",
        "--policy",
        b,
        "--episodes",
        "1",
        "--adversary",
        "random",
    ]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("D = 0.2"));
    let help = String::from_utf8_lossy(&ara3c(&["eval", "--help"]).stdout).into_owned();
    assert!(help.contains("--policy-choice") && help.contains("[default: final]"));

    assert_clear_error(
        &ara3c(&["eval", "--policy", b, "--policy-choice", "best"]),
        "applies to a run directory",
    );
    assert_clear_error(
        &ara3c(&["eval", "--policy", d, "--policy-choice", "worst"]),
        "worst",
    );
    let plain = tmp.path().join("plain");
    let p = plain.to_str().unwrap();
    let o = ara3c(&[
        "train",
        "--algo",
        "a3c",
        "--episodes",
        "2",
        "--out",
        p,
        "--quiet",
    ]);
    assert!(o.status.success());
    assert_clear_error(
        &ara3c(&["eval", "--policy", p, "--policy-choice", "best"]),
        "no best.safetensors",
    );
    for (args, needle) in [
        (
            &["--eval-every", "5", "--eval-episodes", "0"][..],
            "eval_episodes",
        ),
        (&["--select-on", "bogus"][..], "select_on"),
        (
            &["--algo", "a3c", "--select-on", "adversary"][..],
            "select_on",
        ),
        (&["--lr-schedule", "cosine"][..], "lr_schedule"),
    ] {
        let mut all = vec!["train", "--print-config"];
        all.extend_from_slice(args);
        let o = ara3c(&all);
        assert_clear_error(&o, needle);
        assert_eq!(
            String::from_utf8_lossy(&o.stderr).trim().lines().count(),
            1,
            "{args:?}"
        );
    }
}
