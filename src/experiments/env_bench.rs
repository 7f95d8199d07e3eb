//! `ara3c bench --env NAME --env-only`: how fast a task steps, with random actions and resets
//! at episode ends, on one thread and on several at once; for a MuJoCo task, MuJoCo's own
//! physics-only rate beside it (the limit the env can approach).

use crate::env::mujoco;
use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::world;
use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// Env steps per second of `name` over `steps` steps on one thread: random protagonist actions
/// uniform in the action box, no adversary, a reset whenever an episode ends.
pub fn env_rate(name: &str, params: &EnvParams, steps: usize, seed: u64) -> Result<f64> {
    let mut env = world::make(name, params, &Perturbations::default(), 0.0)?;
    let spec = env.spec().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut action = vec![0.0; spec.action_dim];
    env.reset(Some(seed))?;
    let started = Instant::now();
    for _ in 0..steps {
        for (i, a) in action.iter_mut().enumerate() {
            let (lo, hi) = (spec.action.low[i], spec.action.high[i]);
            *a = lo + (hi - lo) * rng.random::<f64>();
        }
        let step = env.step(&action, &[])?;
        if step.terminated || step.truncated {
            env.reset(None)?;
        }
    }
    Ok(steps as f64 / started.elapsed().as_secs_f64())
}

/// The summed rate of `threads` threads each running [`env_rate`] at once.
pub fn parallel_env_rate(
    name: &str,
    params: &EnvParams,
    steps: usize,
    threads: usize,
) -> Result<f64> {
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| s.spawn(move || env_rate(name, params, steps, t as u64)))
            .collect();
        let mut total = 0.0;
        for h in handles {
            total += h
                .join()
                .map_err(|_| anyhow::anyhow!("a bench thread panicked"))??;
        }
        Ok(total)
    })
}

/// MuJoCo's physics-only rate for `name`, when it is a MuJoCo task.
pub fn physics_rate(name: &str, steps: usize) -> Result<Option<f64>> {
    match mujoco::task(name) {
        Some(t) => Ok(Some(mujoco::physics_rate(t, steps, 0)?)),
        None => Ok(None),
    }
}
