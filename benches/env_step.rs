//! Environment step throughput: one pendulum, one core, a fixed cycle of actions.
//! Target (issue 2): ≥ 20 M steps/s for `pendulum-v1`.

use ara3c::env::pendulum::{Pendulum, PendulumConfig, Version};
use ara3c::env::Env;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("env_step");
    const STEPS: u64 = 200;
    group.throughput(Throughput::Elements(STEPS));
    let actions: Vec<f64> = (0..STEPS)
        .map(|i| ((i as f64) * 0.37).sin() * 2.0)
        .collect();
    for (name, version, difficulty) in [
        ("pendulum-v1", Version::V1, 0.0),
        ("pendulum-v0", Version::V0, 0.0),
        ("pendulum-v1+adversary", Version::V1, 0.2),
    ] {
        let mut env = Pendulum::new(version, PendulumConfig::default(), name).unwrap();
        env.set_difficulty(difficulty).unwrap();
        group.bench_function(name, |b| {
            b.iter(|| {
                env.reset(None).unwrap();
                let mut total = 0.0;
                for &a in &actions {
                    let s = env.step(black_box(&[a]), black_box(&[-0.3 * a])).unwrap();
                    total += s.reward;
                }
                black_box(total)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
