//! Gymnasium's MuJoCo tasks (v5), natively (`src/env/mujoco/`): step for step the same as
//! Gymnasium itself (trajectories recorded from Gymnasium 1.4.0 on MuJoCo 3.17.0 in the tests'
//! venv, replayed by `ara3c env replay`), every parameter and the adversary's pushes taking
//! effect, bad input refused in one line, and the generic tools (training, eval, the card,
//! export) on a MuJoCo task.

mod common;
use ara3c::env::mujoco::{self, ffi::Sim, Body};
use ara3c::env::params::EnvParams;
use ara3c::env::perturb::Perturbations;
use ara3c::env::Env;
use ara3c::world;
use common::python::{python, run};
use common::*;
use std::path::Path;
use std::process::Command;

/// `ara3c env replay --input CASES --check`.
fn replay_check(cases: &Path) -> std::process::Output {
    ara3c(&[
        "env",
        "replay",
        "--input",
        cases.to_str().unwrap(),
        "--check",
    ])
}

fn make(name: &str, params: &EnvParams, difficulty: f64) -> Box<dyn Env> {
    world::make(name, params, &Perturbations::default(), difficulty).unwrap()
}

/// Observations of `steps` steps from reset seed 3 with fixed actions (and adversary pushes).
fn trajectory(
    name: &str,
    params: &EnvParams,
    difficulty: f64,
    adversary: f64,
    steps: usize,
) -> Vec<f64> {
    let mut env = make(name, params, difficulty);
    let mut out = env.reset(Some(3)).unwrap().to_vec();
    let spec = env.spec().clone();
    for t in 0..steps {
        let a: Vec<f64> = (0..spec.action_dim)
            .map(|i| 0.5 * ((t + i) as f64 * 0.7).sin())
            .collect();
        let adv = vec![adversary; spec.adversary_dim];
        let s = env.step(&a, &adv).unwrap();
        out.extend_from_slice(s.obs);
        if s.terminated {
            break;
        }
    }
    out
}

#[test]
fn replays_trajectories_recorded_from_gymnasium_within_1e9() {
    let py = python();
    let dir = tempfile::tempdir().unwrap();
    let recorded = dir.path().join("gymnasium.jsonl");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/record_mujoco.py");
    run(
        Command::new(&py).arg(&script).arg(&recorded).arg("300"),
        "recording MuJoCo trajectories from Gymnasium",
    );
    let text = std::fs::read_to_string(&recorded).unwrap();
    assert_eq!(text.lines().count(), 20, "5 tasks x 4 seeds");
    for t in mujoco::TASKS {
        assert!(
            text.contains(&format!("\"env\": \"{}\"", t.name)),
            "{} not recorded",
            t.name
        );
    }
    let replayed = dir.path().join("ara3c.jsonl");
    let out = ok(&[
        "env",
        "replay",
        "--input",
        recorded.to_str().unwrap(),
        "--output",
        replayed.to_str().unwrap(),
        "--check",
    ]);
    assert!(out.contains("all 20 case(s) within 1e-9"), "{out}");
    // The long trajectories are there: HalfCheetah never terminates, small actions keep the
    // others up for longer.
    let steps: usize = out
        .lines()
        .filter(|l| l.contains("-seed"))
        .map(|l| {
            l.split_whitespace()
                .nth(1)
                .unwrap()
                .parse::<usize>()
                .unwrap()
        })
        .sum();
    assert!(steps > 1500, "only {steps} steps compared:\n{out}");
    let first: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(&replayed)
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(first["mujoco"], "3.17.0");
    assert!(first["obs0"].as_array().is_some_and(|o| o.len() == 4));

    // A replay that differs is caught: one reward off by 1e-6.
    let mut bad: serde_json::Value = serde_json::from_str(text.lines().nth(4).unwrap()).unwrap();
    let r = bad["rewards"][3].as_f64().unwrap();
    bad["rewards"][3] = serde_json::json!(r + 1e-6);
    let bad_path = dir.path().join("bad.jsonl");
    std::fs::write(&bad_path, serde_json::to_string(&bad).unwrap()).unwrap();
    assert_clear_error(&replay_check(&bad_path), "differs");
}

#[test]
fn the_parameter_tables_hold_the_models_values_and_every_parameter_takes_effect() {
    for task in mujoco::TASKS {
        let nominal = trajectory(task.name, &EnvParams::new(), 0.0, 0.0, 40);
        // Defaults are the compiled model's own values.
        let sim = Sim::load(&mujoco::ffi::assets_dir().join(task.xml)).unwrap();
        for m in task.masses {
            let id = match m.body {
                Body::Named(n) => sim.body_id(n).unwrap(),
                Body::Index(i) => i,
            };
            assert_eq!(sim.body_mass()[id], m.nominal, "{} {}", task.name, m.param);
        }
        if let Some(f) = task.friction {
            assert_eq!(sim.geom_friction()[0], f, "{}", task.name);
        }
        for f in (world::parameters(task.name).unwrap()).iter() {
            if ["time_limit", "max_push"].contains(&f.name) {
                continue;
            }
            let mut p = EnvParams::new();
            let v: f64 = f.default.parse().unwrap();
            // The floor's friction acts only above the feet's own (a contact takes the larger
            // of its two geoms' frictions: Hopper's foot has 2.0, Walker2d's 1.9).
            let moved_to = if f.name == "floor_friction" {
                3.0
            } else {
                v * 1.7
            };
            p.set(f.name, moved_to);
            let moved = trajectory(task.name, &p, 0.0, 0.0, 40);
            assert_ne!(moved, nominal, "{}: {} changed nothing", task.name, f.name);
        }
        // The adversary: nothing at D = 0, a push at D = 1; max_push scales it.
        assert_eq!(
            trajectory(task.name, &EnvParams::new(), 0.0, 3.0, 40),
            nominal,
            "{}",
            task.name
        );
        let pushed = trajectory(task.name, &EnvParams::new(), 1.0, 3.0, 40);
        assert_ne!(pushed, nominal, "{}: the push changed nothing", task.name);
        let mut strong = EnvParams::new();
        strong.set("max_push", 50.0);
        assert_ne!(
            trajectory(task.name, &strong, 1.0, 30.0, 40),
            pushed,
            "{}",
            task.name
        );
    }
    // The push is bounded by D × max_push per axis and reported as applied.
    let mut env = make("Hopper-v5", &EnvParams::new(), 0.5);
    env.reset(Some(0)).unwrap();
    let s = env.step(&[0.0; 3], &[10.0, -1.0]).unwrap();
    assert_eq!(s.applied_adversary, &[2.5, -1.0]);
    let spec = world::spec("Ant-v5", &EnvParams::new()).unwrap();
    assert_eq!(
        (
            spec.obs_dim,
            spec.action_dim,
            spec.adversary_dim,
            spec.time_limit
        ),
        (105, 8, 8, 1000)
    );
}

#[test]
fn bad_input_is_refused_in_one_line() {
    let mut env = make("HalfCheetah-v5", &EnvParams::new(), 0.0);
    env.reset(Some(0)).unwrap();
    let e = env
        .step(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0], &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("finite"), "{e}");
    let e = env.step(&[0.0; 5], &[]).unwrap_err().to_string();
    assert!(e.contains("expected 6"), "{e}");
    let e = env.set_state(&[0.0; 3]).unwrap_err().to_string();
    assert!(e.contains("qpos (9) then qvel (9)"), "{e}");
    let mut p = EnvParams::new();
    p.set("torso_mass", 0.0);
    let e = world::spec("Hopper-v5", &p).err().unwrap().to_string();
    assert!(e.contains("torso_mass") && e.contains("> 0"), "{e}");
    let mut p = EnvParams::new();
    p.set("tail_mass", 1.0);
    let e = world::spec("Hopper-v5", &p).err().unwrap().to_string();
    assert!(
        e.contains("tail_mass") && e.contains("known: torso_mass"),
        "{e}"
    );

    // From the command line: a missing model folder or library is one line, not an abort.
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    for (var, needle) in [
        ("ARA3C_GYMNASIUM_ASSETS", "hopper.xml does not exist"),
        ("ARA3C_MUJOCO_DIR", "libmujoco.so.3.17.0 does not exist"),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_ara3c"))
            .env(var, dir.path().join("nowhere"))
            .args(["train", "--env", "Hopper-v5", "--episodes", "2", "--out"])
            .arg(&run_dir)
            .output()
            .unwrap();
        assert_clear_error(&o, needle);
        assert_eq!(stderr(&o).lines().count(), 1, "{}", stderr(&o));
        // Refused before the run started: nothing was written.
        assert!(!run_dir.exists());
    }
    // A corrupt model file: MuJoCo's parser error, in one line.
    std::fs::write(dir.path().join("hopper.xml"), "<mujoco><worldbody><body>").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .env("ARA3C_GYMNASIUM_ASSETS", dir.path())
        .args(["train", "--env", "Hopper-v5", "--episodes", "2", "--out"])
        .arg(&run_dir)
        .output()
        .unwrap();
    assert_clear_error(&o, "MuJoCo: cannot load");
    assert_eq!(stderr(&o).lines().count(), 1, "{}", stderr(&o));
    // A replay of an unknown task or with a NaN action names it.
    let case = dir.path().join("case.jsonl");
    std::fs::write(
        &case,
        r#"{"name":"x","env":"Hopper-v9","qpos":[],"qvel":[],"actions":[]}"#,
    )
    .unwrap();
    assert_clear_error(&replay_check(&case), "Hopper-v9");
}

#[test]
fn a3c_learns_to_balance_the_inverted_pendulum_and_the_card_and_export_run_on_it() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("ip");
    let r = run_dir.to_str().unwrap();
    // One worker: the run is the same bit for bit on every machine (several workers update
    // asynchronously). 3000 episodes took 6 s in a release build.
    let train = |out: &str, episodes: &str| {
        ok(&[
            "train",
            "--env",
            "InvertedPendulum-v5",
            "--algo",
            "a3c",
            "--workers",
            "1",
            "--episodes",
            episodes,
            "--seed",
            "0",
            "--out",
            out,
        ])
    };
    train(r, "3000");
    // Same seed, same worker count: the same policy, byte for byte.
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    train(a.to_str().unwrap(), "200");
    train(b.to_str().unwrap(), "200");
    let read = |d: &Path| std::fs::read(d.join("policy.safetensors")).unwrap();
    assert_eq!(read(&a), read(&b), "two runs of one seed differ");
    let config = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    assert!(config.contains("pole_mass = 5.018591641363306"), "{config}");
    let eval = ok(&["eval", "--policy", r, "--episodes", "10", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&eval).unwrap();
    let mean = v["stats"]["mean"]
        .as_f64()
        .unwrap_or_else(|| panic!("{eval}"));
    // An untrained policy keeps the pole up for about 20 steps.
    assert!(
        mean >= 300.0,
        "A3C did not learn InvertedPendulum-v5: {mean}\n{eval}"
    );
    let card = dir.path().join("card");
    ok(&[
        "robustness",
        "--policy",
        r,
        "--episodes",
        "2",
        "--attack-episodes",
        "20",
        "--quiet",
        "--out",
        card.to_str().unwrap(),
    ]);
    let md = std::fs::read_to_string(card.join("card.md")).unwrap();
    for test in ["mass", "mass 2", "gravity", "impulse", "observation noise"] {
        assert!(md.contains(test), "the card lacks {test}:\n{md}");
    }
    let onnx = dir.path().join("ip.onnx");
    let out = ok(&["export", "--policy", r, "--onnx", onnx.to_str().unwrap()]);
    assert!(
        out.contains("[batch, 4]") && out.contains("[-3, 3]"),
        "{out}"
    );
}

#[test]
fn domain_randomisation_over_the_rrls_uncertainty_set_that_env_list_prints() {
    let list = ok(&["env", "list"]);
    let line = list
        .lines()
        .skip_while(|l| !l.starts_with("RRLS's uncertainty sets"))
        .find(|l| l.trim_start().starts_with("Hopper-v5"))
        .unwrap_or_else(|| panic!("no Hopper set in:\n{list}"));
    let ranges = line.trim_start().trim_start_matches("Hopper-v5").trim();
    assert_eq!(
        ranges,
        "floor_friction = [0.1, 3], torso_mass = [0.1, 3], thigh_mass = [0.1, 4]"
    );
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("dr.toml");
    let table = ranges.replace("], ", "]\n");
    std::fs::write(
        &config,
        format!("env = \"Hopper-v5\"\nalgo = \"a3c\"\n[randomize]\n{table}\n"),
    )
    .unwrap();
    let run_dir = dir.path().join("dr");
    ok(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--episodes",
        "30",
        "--workers",
        "1",
        "--out",
        run_dir.to_str().unwrap(),
    ]);
    let resolved = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    assert!(
        resolved.contains("[randomize]") && resolved.contains("thigh_mass = [0.1, 4.0]"),
        "{resolved}"
    );
    // A range the task cannot take is refused before training, naming it.
    std::fs::write(
        &config,
        "env = \"Hopper-v5\"\n[randomize]\ntorso_mass = [-1.0, 3.0]\n",
    )
    .unwrap();
    let o = ara3c(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        dir.path().join("bad").to_str().unwrap(),
    ]);
    assert_clear_error(&o, "torso_mass");
}

#[test]
fn a_mujoco_task_brings_its_own_reward_scaling_and_adaptive_band() {
    let get = |args: &[&str], key: &str| -> String {
        let mut all = vec!["train", "--print-config"];
        all.extend_from_slice(args);
        let out = ok(&all);
        out.lines()
            .find(|l| l.starts_with(&format!("{key} = ")))
            .unwrap_or_else(|| panic!("no {key} in:\n{out}"))
            .to_string()
    };
    // Gymnasium's rewards unscaled, the task's band; the pendulum keeps the paper's (r + 8) / 8.
    assert_eq!(
        get(&["--env", "Hopper-v5"], "reward_offset"),
        "reward_offset = 0.0"
    );
    assert_eq!(
        get(&["--env", "Hopper-v5"], "reward_scale"),
        "reward_scale = 1.0"
    );
    assert_eq!(
        get(&["--env", "Hopper-v5"], "adaptive_band"),
        "adaptive_band = [1000.0, 2500.0]"
    );
    assert_eq!(
        get(&["--env", "pendulum-v1", "--algo", "a3c"], "reward_scale"),
        "reward_scale = 8.0"
    );
    assert_eq!(
        get(&["--env", "pendulum-v1", "--algo", "a3c"], "adaptive_band"),
        "adaptive_band = [-400.0, -200.0]"
    );
    // What the user sets wins.
    assert_eq!(
        get(
            &["--env", "Hopper-v5", "--reward-scale", "5"],
            "reward_scale"
        ),
        "reward_scale = 5.0"
    );
}

#[test]
fn a_diverged_simulation_is_an_error_not_a_healthy_score() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("hop");
    let r = run_dir.to_str().unwrap();
    ok(&[
        "train",
        "--env",
        "Hopper-v5",
        "--algo",
        "a3c",
        "--workers",
        "1",
        "--episodes",
        "30",
        "--checkpoint-every",
        "10",
        "--out",
        r,
    ]);
    // MuJoCo resets a diverged simulation to the model's start, which Gymnasium's healthy
    // check then scores as standing: here it is one line naming the step.
    for flags in [
        &["--gear-scale", "1e308"][..],
        &["--adversary", "random", "--difficulty", "1e12"],
    ] {
        let mut args = vec!["eval", "--policy", r, "--episodes", "2"];
        args.extend_from_slice(flags);
        let o = ara3c(&args);
        assert_clear_error(&o, "became unstable at step");
        assert!(!stderr(&o).contains("QACC\n"), "{}", stderr(&o));
    }
    // Zero gravity is a world Gymnasium allows.
    ok(&["eval", "--policy", r, "--episodes", "1", "--g", "0"]);
    // A replay line that is not JSON (NaN) is named as such.
    let case = dir.path().join("nan.jsonl");
    std::fs::write(
        &case,
        r#"{"name":"x","env":"Hopper-v5","qpos":[0],"qvel":[0],"actions":[[NaN]]}"#,
    )
    .unwrap();
    assert_clear_error(&replay_check(&case), "not valid JSON");
    // A run killed before it finished, resumed with fewer episodes than its checkpoint holds:
    // refused, not reported as a shorter run.
    std::fs::remove_file(run_dir.join("policy.safetensors")).unwrap();
    std::fs::remove_file(run_dir.join("summary.json")).unwrap();
    let o = ara3c(&["train", "--resume", r, "--episodes", "5"]);
    assert_clear_error(&o, "checkpoint is at episode 30, past --episodes 5");
}
