//! Steps per second of `RigEnv` against `ara3c rig twin` in lock-step over loopback (the twin in
//! this process, on its own runtime threads): four rosbridge messages per step (two commands
//! out; the joint state and, when a command was clamped, a warning back), beside the local
//! model for scale. Real time is paced by the rig (30 Hz), so lock-step is the path where
//! speed matters: CI and development against the twin.
//!
//! `cargo bench --bench rig` (`ARA3C_BENCH_STEPS` sets the steps per measurement).

mod common;
use common::lock_step;

use ara3c::env::params::EnvParams;
use ara3c::env::perturb::Perturbations;
use ara3c::env::Env;
use ara3c::rig::{RigEnv, TwinConfig, TwinHandle};
use ara3c::world;

fn main() {
    let steps = common::steps();
    let twin = TwinHandle::start(
        TwinConfig::new("pendulum-v0"),
        "127.0.0.1:0".parse().unwrap(),
    )
    .unwrap();
    let mut local = world::make(
        "pendulum-v0",
        &EnvParams::new(),
        &Perturbations::default(),
        0.2,
    )
    .unwrap();
    println!(
        "local pendulum-v0           {:>12.0} steps/s",
        lock_step(local.as_mut(), steps * 50)
    );
    let mut rig = RigEnv::connect(&twin.url("env=pendulum-v0")).unwrap();
    rig.set_difficulty(0.2).unwrap();
    lock_step(&mut rig, steps / 10); // warm-up
    println!(
        "rig lock-step (RigEnv)      {:>12.0} steps/s",
        lock_step(&mut rig, steps)
    );
}
