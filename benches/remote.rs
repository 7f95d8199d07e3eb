//! Steps per second of a remote pendulum over loopback, Rust client ↔ Rust server (both in this
//! process, the server on its own runtime threads), beside the local environment for scale.
//!
//! - lock-step: `Env::step` through `RemoteEnv`, one round trip per step (what training does);
//! - pipelined: up to W step requests in flight (the server's own rate without waiting on
//!   round trips; the `Env` trait cannot do this, a batched or open-loop client could).
//!
//! `cargo bench --bench remote` (`ARA3C_BENCH_STEPS` sets the steps per measurement). With
//! `ARA3C_BENCH_URL=dm-env-rpc://HOST:PORT` it measures that server the same way, e.g. the
//! Python one: `python examples/gym_pendulum_server.py --port 50052` and
//! `ARA3C_BENCH_URL=dm-env-rpc://127.0.0.1:50052 cargo bench --bench remote`.

mod common;
use common::lock_step;

use ara3c::env::params::EnvParams;
use ara3c::env::perturb::Perturbations;
use ara3c::remote::{RemoteEnv, ServeConfig, ServerHandle};
use ara3c::world;
use std::time::Instant;

fn main() {
    let steps = common::steps();
    let server = ServerHandle::start(
        ServeConfig {
            env: "pendulum-v1".into(),
            physics: EnvParams::new(),
            perturb: Perturbations::default(),
            difficulty: 0.0,
            token: None,
        },
        "127.0.0.1:0".parse().unwrap(),
    )
    .unwrap();
    let url = server.url("");
    let mut local = world::make(
        "pendulum-v1",
        &EnvParams::new(),
        &Perturbations::default(),
        0.2,
    )
    .unwrap();
    println!(
        "local pendulum-v1           {:>12.0} steps/s",
        lock_step(local.as_mut(), steps * 50)
    );
    println!("Rust client <-> Rust server (ara3c serve, in process):");
    measure(&url, steps);
    if let Ok(other) = std::env::var("ARA3C_BENCH_URL") {
        println!("Rust client <-> {other}:");
        measure(&other, steps);
    }
}

/// Lock-step, pipelined and two-client rates of the server at `url`.
fn measure(url: &str, steps: usize) {
    let mut remote = RemoteEnv::connect(url, 0.2).unwrap();
    lock_step(&mut remote, steps / 10); // warm-up
    println!(
        "remote lock-step (Env)      {:>12.0} steps/s",
        lock_step(&mut remote, steps)
    );
    for window in [1, 8, 64] {
        let t = remote.pipelined_steps(steps, window, &[0.5]).unwrap();
        println!(
            "remote pipelined, window {window:<3}{:>12.0} steps/s",
            steps as f64 / t.as_secs_f64()
        );
    }
    // Two clients at once, each its own world and connection (as two workers).
    let t0 = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..2 {
            let url = url.to_string();
            s.spawn(move || {
                let mut env = RemoteEnv::connect(&url, 0.2).unwrap();
                lock_step(&mut env, steps);
            });
        }
    });
    println!(
        "remote lock-step, 2 clients {:>12.0} steps/s in all",
        (2 * steps) as f64 / t0.elapsed().as_secs_f64()
    );
}
