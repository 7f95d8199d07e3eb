//! `ara3c eval` and `ara3c recover` drive a rig over rosbridge: against `ara3c rig twin
//! --lockstep` (a process) they print sane results, and where the twin is the local model
//! behind the contract — lock-step, the rod at rest at the bottom at every reset — the same
//! numbers as the same command on the local environment started there.

mod common;

use common::server::Server;
use common::train::{
    assert_every_episode_booked_once, count, kill_ten_times, train_watched, Lines,
};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const PI: &str = "3.141592653589793";

/// A small pendulum-v0 policy (what is evaluated does not matter, only that both sides agree).
fn policy(dir: &Path) -> PathBuf {
    let run = dir.join("sim");
    common::ok(&[
        "train",
        "--algo",
        "a3c",
        "--episodes",
        "40",
        "--workers",
        "1",
        "--seed",
        "1",
        "--quiet",
        "--out",
        run.to_str().unwrap(),
    ]);
    run
}

fn twin(env: &str, flags: &[&str]) -> Server {
    Server::lockstep_twin(env, 0, flags)
}

fn json(args: &[&str]) -> Value {
    serde_json::from_str(&common::ok(args)).unwrap()
}

fn returns(v: &Value) -> Vec<f64> {
    v["returns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_f64().unwrap())
        .collect()
}

/// Finite, at most 0 and no worse than `worst` per episode.
fn sane(rs: &[f64], n: usize, worst: f64) {
    assert_eq!(rs.len(), n, "{rs:?}");
    assert!(
        rs.iter().all(|r| r.is_finite() && *r <= 0.0 && *r >= worst),
        "{rs:?}"
    );
}

#[test]
fn eval_over_the_twin_is_eval_on_the_local_pendulum() {
    let dir = tempfile::tempdir().unwrap();
    let run = policy(dir.path());
    let t = twin("pendulum-v0", &[]);
    let url = format!("rig://ws://{}?env=pendulum-v0", t.addr);
    let p = run.to_str().unwrap();
    let rig = json(&[
        "eval",
        "--policy",
        p,
        "--env",
        &url,
        "--episodes",
        "3",
        "--json",
    ]);
    // 200 steps of at most π² + 0.1·8² + 0.001·2².
    sane(&returns(&rig), 3, -200.0 * 16.3);
    let local = json(&[
        "eval",
        "--policy",
        p,
        "--env",
        "pendulum-v0",
        "--episodes",
        "3",
        "--json",
        "--init-theta",
        &format!("{PI},{PI}"),
        "--init-thetadot",
        "0,0",
    ]);
    for (a, b) in returns(&rig).iter().zip(returns(&local)) {
        assert!((a - b).abs() < 1e-6 * b.abs(), "twin {a} vs local {b}");
    }
}

#[test]
fn eval_over_the_twin_of_the_rig_model_is_the_local_rig_model_to_the_latency_of_its_action_cost() {
    let dir = tempfile::tempdir().unwrap();
    let run = policy(dir.path());
    let t = twin("rig-v0", &[]);
    let url = format!("rig://ws://{}", t.addr);
    let p = run.to_str().unwrap();
    let rig = json(&[
        "eval",
        "--policy",
        p,
        "--env",
        &url,
        "--episodes",
        "3",
        "--json",
    ]);
    // 250 steps of at most π² + 0.01·10² + 0.001·2².
    sane(&returns(&rig), 3, -250.0 * 10.9);
    let local = json(&[
        "eval",
        "--policy",
        p,
        "--env",
        "rig-v0",
        "--episodes",
        "3",
        "--json",
        "--init-theta",
        &format!("{PI},{PI}"),
    ]);
    // The same motion and observations (the twin publishes what the encoder reads); the
    // action cost differs: the local model charges the command asked at step t, the client
    // the current the rig reports it applied, which with one period of latency is the command
    // of step t − 1. Summed over an episode that telescopes to 0.001·(a_last² − 0) ≤ 0.004.
    for (a, b) in returns(&rig).iter().zip(returns(&local)) {
        assert!((a - b).abs() <= 0.004 + 1e-9, "twin {a} vs local {b}");
    }
}

#[test]
fn recover_over_the_twin_is_recover_on_the_local_pendulum() {
    let dir = tempfile::tempdir().unwrap();
    let run = policy(dir.path());
    // Two motors, as on the rig: the impact, which the rig's adversary motor delivers, is then
    // the same torque as the local external one (the single-actuator model would clip the
    // sum of both motors and charge it as action cost: another task).
    let t = twin("pendulum-v0", &["--actuator", "two-motors"]);
    let url = format!("rig://ws://{}?env=pendulum-v0", t.addr);
    let p = run.to_str().unwrap();
    let out = |name: &str| dir.path().join(name).display().to_string();
    // An impact within the adversary motor's current (±2 torque units): on the rig the
    // adversary motor delivers it, locally it is an external torque; the same push.
    let args = [
        "--episodes",
        "2",
        "--steps",
        "120",
        "--impact",
        "1@60:5",
        "--json",
        // The client's model too (the run's recorded physics would say single-actuator).
        "--actuator",
        "two-motors",
    ];
    let rig = json(
        &[
            &["recover", "--policy", p, "--env", &url, "--out", &out("r")],
            &args[..],
        ]
        .concat(),
    );
    let local = json(
        &[
            &[
                "recover",
                "--policy",
                p,
                "--env",
                "pendulum-v0",
                "--out",
                &out("l"),
            ],
            &args[..],
            &[
                "--init-theta",
                &format!("{PI},{PI}"),
                "--init-thetadot",
                "0,0",
            ],
        ]
        .concat(),
    );
    assert_eq!(rig["episodes"], 2);
    assert_eq!(rig["steps"], 120);
    assert_eq!(rig["impact"], "1@60:5");
    let steps = rig["per_step"].as_array().unwrap();
    assert_eq!(steps.len(), 120);
    assert!(dir.path().join("r/recover.csv").exists());
    let mean = |v: &Value| v["returns"]["mean"].as_f64().unwrap();
    assert!(
        (mean(&rig) - mean(&local)).abs() < 1e-6 * mean(&local).abs(),
        "{} vs {}",
        mean(&rig),
        mean(&local)
    );
    assert_eq!(rig["recovered"], local["recovered"]);
    assert_eq!(rig["recovery_seconds"], local["recovery_seconds"]);
    for (a, b) in steps.iter().zip(local["per_step"].as_array().unwrap()) {
        let (a, b) = (
            a["mean_reward"].as_f64().unwrap(),
            b["mean_reward"].as_f64().unwrap(),
        );
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
}

#[test]
fn recover_runs_over_the_twin_of_the_rig_model() {
    let dir = tempfile::tempdir().unwrap();
    let run = policy(dir.path());
    let t = twin("rig-v0", &[]);
    let url = format!("rig://ws://{}", t.addr);
    let out = dir.path().join("rec");
    let rig = json(&[
        "recover",
        "--policy",
        run.to_str().unwrap(),
        "--env",
        &url,
        "--episodes",
        "2",
        "--steps",
        "120",
        "--impact",
        "0.18@60:10",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(rig["episodes"], 2);
    assert_eq!(rig["per_step"].as_array().unwrap().len(), 120);
    let r = &rig["returns"];
    assert!(
        r["mean"].as_f64().unwrap() <= 0.0 && r["mean"].as_f64().unwrap() >= -120.0 * 10.9,
        "{r}"
    );
    assert!(out.join("recover.csv").exists() && out.join("recover.png").exists());
}

#[test]
fn physics_flags_on_a_rig_say_they_change_only_the_model_and_a_sweep_of_them_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = policy(dir.path());
    let t = twin("pendulum-v0", &[]);
    let url = format!("rig://ws://{}?env=pendulum-v0", t.addr);
    let p = run.to_str().unwrap();
    let bin = env!("CARGO_BIN_EXE_ara3c");
    let eval = Command::new(bin)
        .args(["eval", "--policy", p, "--env", &url, "--episodes", "1"])
        .args(["--end-mass", "0.08"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&eval.stderr);
    assert!(eval.status.success(), "{err}");
    assert!(
        err.contains("warning: `end_mass`") && err.contains("not the rig's physics"),
        "{err}"
    );
    let sweep = Command::new(bin)
        .args(["sweep", "--policy", p, "--env", &url, "--episodes", "1"])
        .args(["--param", "end_mass=0:0.08:3", "--quiet", "--out"])
        .arg(dir.path().join("sweep"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&sweep.stderr);
    assert!(!sweep.status.success(), "a sweep of a rig's mass ran");
    assert!(
        err.starts_with("error: cannot sweep `end_mass`") && err.trim().lines().count() == 1,
        "{err}"
    );
}

#[test]
fn a_twin_with_a_bad_setting_fails_before_it_says_it_listens() {
    let o = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(["rig", "twin", "--lockstep", "--listen", "127.0.0.1:0"])
        .args(["--obs-noise", "nan"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(
        o.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("invalid perturbation `obs_noise`"), "{err}");
}

#[test]
fn training_survives_its_twin_killed_and_restarted_ten_times() {
    let mut twin_proc = twin("pendulum-v0", &[]);
    let port = twin_proc.port();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let url = format!("rig://ws://127.0.0.1:{port}?env=pendulum-v0");
    let episodes = 120;
    let lines = Lines::default();
    let (mut train, stderr) = train_watched(
        &url,
        &run,
        &[
            "--workers",
            "1",
            "--episodes",
            &episodes.to_string(),
            "--checkpoint-every",
            "5",
        ],
        lines.clone(),
    );
    // Kill the twin mid-run and start it again on the same port, ten times.
    kill_ten_times(&run, &mut train, &lines, episodes, 3, || {
        twin_proc.kill();
        twin_proc = Server::lockstep_twin("pendulum-v0", port, &[]);
    });
    let status = train.wait().unwrap();
    let all = stderr.join().unwrap();
    assert!(status.success() && !all.contains("panicked"), "{all}");
    assert!(count(&lines, "reconnecting in") >= 10, "{all}");
    assert_every_episode_booked_once(&run, episodes, 200);
}
