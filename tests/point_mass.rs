//! The point mass, an environment added the documented way (one file, its `mod` line, one
//! registry line): its physics, and every command on it end to end without a panic.

mod common;
use ara3c::env::params::EnvParams;
use ara3c::env::perturb::Perturbations;
use ara3c::world;
use common::*;

#[test]
fn forces_are_bounded_and_the_reward_is_the_distance_and_effort() {
    let mut p = EnvParams::new();
    p.set("max_force", 0.5);
    let mut env = world::make("point-mass", &p, &Perturbations::default(), 0.4).unwrap();
    assert_eq!(env.spec().adversary_bound, 0.2);
    env.set_state(&[1.0, -2.0, 0.0, 0.0]).unwrap();
    let s = env.step(&[3.0, -3.0], &[-1.0, 0.1]).unwrap();
    assert_eq!(s.applied_protagonist, &[0.5, -0.5]);
    assert_eq!(s.applied_adversary, &[-0.2, 0.1]);
    assert!(
        (s.reward + (1.0 + 4.0 + 0.01 * 0.5)).abs() < 1e-12,
        "{}",
        s.reward
    );
    // Semi-implicit Euler: v += a dt, then x += v dt.
    let v = (0.5 - 0.2) * 0.05;
    assert!((s.obs[2] - v).abs() < 1e-15 && (s.obs[0] - (1.0 + v * 0.05)).abs() < 1e-15);
    assert!(env.step(&[f64::NAN, 0.0], &[]).is_err());
    assert!(env.set_state(&[0.0]).is_err());
    let mut bad = EnvParams::new();
    bad.set("length", 1.0);
    let err = world::spec("point-mass", &bad).unwrap_err().to_string();
    assert!(
        err.contains("`length`") && err.contains("point-mass"),
        "{err}"
    );
}

#[test]
fn every_command_runs_on_the_point_mass() {
    let tmp = tempfile::tempdir().unwrap();
    let p = |name: &str| tmp.path().join(name).to_str().unwrap().to_string();
    let run = p("run");
    ok(&[
        "train",
        "--env",
        "point-mass",
        "--episodes",
        "60",
        "--quiet",
        "--out",
        &run,
        "--max-force",
        "1.5",
    ]);
    let out = ok(&[
        "eval",
        "--policy",
        &run,
        "--episodes",
        "3",
        "--adversary",
        "own",
        "--obs-delay",
        "1",
    ]);
    assert!(
        out.contains("point-mass") && out.contains("return: mean"),
        "{out}"
    );
    ok(&[
        "sweep",
        "--policy",
        &run,
        "--param",
        "max_force=0.5:1.5:3",
        "--episodes",
        "2",
        "--quiet",
        "--out",
        &p("sweep"),
    ]);
    let csv = std::fs::read_to_string(tmp.path().join("sweep/sweep.csv")).unwrap();
    assert!(
        csv.starts_with("policy,group,max_force,") && csv.lines().count() == 4,
        "{csv}"
    );
    ok(&[
        "plot",
        "--trace",
        &run,
        "--adversary",
        "own",
        "--out",
        &p("trace.png"),
    ]);
    let trace = std::fs::read_to_string(tmp.path().join("trace.csv")).unwrap();
    assert!(
        trace.starts_with("step,time,x,y,vx,vy,protagonist_force_x,protagonist_force_y,adversary_force_x,adversary_force_y,reward\n"),
        "{trace}"
    );
    assert_eq!(trace.lines().count(), 201);
    ok(&["plot", "--runs", &run, "--out", &p("curves.png")]);
    // No angle: recover says so in one line.
    let o = ara3c(&["recover", "--policy", &run, "--episodes", "2"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && o.status.code() != Some(101), "{err}");
    assert!(
        err.trim().lines().count() == 1 && err.contains("error: ") && err.contains("theta"),
        "{err}"
    );
    let list = ok(&["env", "list"]);
    assert!(
        list.contains("point-mass") && list.contains("max_force"),
        "{list}"
    );
}

/// `reproduce` on another environment: its generic stages run (training, curves, clean task,
/// the difficulty sweeps, the attack, the trace) and the pendulum-only figures are skipped with
/// a reason in the report, not a failure.
#[test]
fn reproduce_runs_its_generic_stages_on_the_point_mass() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("pm.toml");
    std::fs::write(&cfg, "env = \"point-mass\"\n").unwrap();
    let out = tmp.path().join("paper");
    ok(&[
        "reproduce",
        "--out",
        out.to_str().unwrap(),
        "--quick",
        "--seeds",
        "2",
        "--episodes",
        "100",
        "--config",
        cfg.to_str().unwrap(),
        "--quiet",
    ]);
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(report.contains("on `point-mass`"), "{report}");
    assert_eq!(report.matches("Skipped:").count(), 2, "{report}");
    assert!(!report.contains("fig8-phase.png"), "{report}");
    for f in ["fig2a-training.png", "fig2b-inverse.png", "fig8-trace.png"] {
        assert!(out.join(f).exists(), "{f}");
    }
}
