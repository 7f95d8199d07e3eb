//! What the loopback benchmarks (`remote`, `rig`) share: the lock-step loop that both time, and
//! the steps per measurement.

use ara3c::env::Env;
use std::time::Instant;

/// Steps per second of `env` driven one step at a time (what training does), resetting at each
/// episode's end. The actions sweep a few values so that no cache of one action helps.
pub fn lock_step(env: &mut dyn Env, steps: usize) -> f64 {
    env.reset(Some(0)).unwrap();
    let t0 = Instant::now();
    for i in 0..steps {
        let a = [((i % 7) as f64 - 3.0) * 0.5];
        let s = env.step(&a, &[0.1]).unwrap();
        if s.truncated || s.terminated {
            env.reset(None).unwrap();
        }
    }
    steps as f64 / t0.elapsed().as_secs_f64()
}

/// `ARA3C_BENCH_STEPS`, else 20 000.
pub fn steps() -> usize {
    std::env::var("ARA3C_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000)
}
