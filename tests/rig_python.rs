//! Proof against a client no one here wrote: `roslibpy` (the reference Python rosbridge client)
//! drives `ara3c rig twin --lockstep`: it subscribes to the joint state and the status, calls
//! the reset service and publishes current commands, and the rod moves exactly as the model
//! says when it is stepped with the same currents (clamped to ±3000 mA, as the rig does).
//!
//! The venv is the shared one (`tests/common/python.rs`); without Python or PyPI the test
//! fails, loudly.

mod common;

use ara3c::env::params::EnvParams;
use ara3c::env::perturb::Perturbations;
use ara3c::world;
use serde_json::Value;
use std::path::Path;
use std::process::Command;

#[test]
fn roslibpy_drives_the_twin_and_the_rod_moves_as_the_model_says() {
    let python = common::python::python();
    let twin = common::server::Server::ara3c(&[
        "rig",
        "twin",
        "--lockstep",
        "--env",
        "pendulum-v0",
        "--listen",
        "127.0.0.1:0",
    ]);
    let port = twin.port();

    // Swing it: push one way, then the other, with the adversary pulling against; one command
    // past the limit (the rig clamps it).
    let mut currents: Vec<[f64; 2]> = vec![];
    for t in 0..60 {
        let p = match t {
            0..=14 => 3000.0,
            15..=29 => -3000.0,
            30 => 5000.0,
            _ => 1500.0 * ((t as f64) * 0.3).sin(),
        };
        let a = if t >= 40 { -800.0 } else { 0.0 };
        currents.push([p, a]);
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/rig_roslibpy.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(port.to_string())
        .arg(serde_json::to_string(&currents).unwrap())
        .output()
        .unwrap();
    drop(twin);
    assert!(
        out.status.success(),
        "roslibpy script failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let got: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(got["reset"]["success"], true, "{}", got["reset"]);
    assert_eq!(got["status"]["hardware_id"], "pendulum-v0");
    assert_eq!(got["status"]["values"][0]["value"], "running");
    let pi = std::f64::consts::PI;
    assert_eq!(got["after_reset"]["position"][0].as_f64(), Some(pi));
    assert_eq!(got["after_reset"]["velocity"][0].as_f64(), Some(0.0));

    // The model, stepped from rest at the bottom with the same currents (mA → torque: the
    // full 3000 mA is the model's bound of 2 N·m).
    let mut model = world::make(
        "pendulum-v0",
        &EnvParams::new(),
        &Perturbations::default(),
        1.0,
    )
    .unwrap();
    model.set_state(&[pi, 0.0]).unwrap();
    let per_ma = 2.0 / 3000.0;
    let states = got["states"].as_array().unwrap();
    assert_eq!(states.len(), currents.len());
    let mut max_swing = 0.0f64;
    for (t, (c, s)) in currents.iter().zip(states).enumerate() {
        let p = c[0].clamp(-3000.0, 3000.0);
        model.step(&[p * per_ma], &[c[1] * per_ma]).unwrap();
        let want = model.state();
        let f = |k: &str, i: usize| s[k][i].as_f64().unwrap();
        assert!(
            (f("position", 0) - want[0]).abs() < 1e-9 && (f("velocity", 0) - want[1]).abs() < 1e-9,
            "step {t}: rig [{}, {}] vs model {want:?}",
            f("position", 0),
            f("velocity", 0)
        );
        // The applied currents (torque back to mA: to rounding).
        assert!(
            (f("effort", 0) - p).abs() < 1e-9,
            "step {t}: protagonist current"
        );
        assert!(
            (f("effort", 1) - c[1]).abs() < 1e-9,
            "step {t}: adversary current"
        );
        max_swing = max_swing.max((want[0] - pi).abs());
    }
    assert!(max_swing > 0.5, "the rod hardly moved: {max_swing} rad");
}
