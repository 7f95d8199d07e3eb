//! Micro-benchmarks of the hand-written networks (f32):
//! - `actor_act`: one acting forward pass, obs 3 → 200 → (μ, σ), action_dim 1;
//! - `a3c_update_n10`: actor + critic (hidden 100) loss_and_grad on 10 samples
//!   plus two RMSProp steps, i.e. one worker update.

use std::hint::black_box;

use ara3c::nn::optim::RmsProp;
use ara3c::nn::{Activation, Critic, GaussianActor, Workspace};
use criterion::{criterion_group, criterion_main, Criterion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn bench_nn(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let actor = GaussianActor::new(3, 1, &[200], Activation::Relu6, 2.0);
    let critic = Critic::new(3, &[100], Activation::Relu6);
    let mut ap: Vec<f32> = actor.mlp.init_params(&mut rng, 0.1);
    let mut cp: Vec<f32> = critic.mlp.init_params(&mut rng, 0.1);

    let obs1 = [0.3f32, -0.7, 0.5];
    let mut ws_act = Workspace::new(&actor.mlp);
    let (mut mu, mut sigma) = ([0f32], [0f32]);
    c.bench_function("actor_act", |b| {
        b.iter(|| {
            actor.act(&ap, black_box(&obs1), &mut ws_act, &mut mu, &mut sigma);
            black_box((mu[0], sigma[0]))
        })
    });

    let n = 10;
    let obs: Vec<f32> = (0..3 * n).map(|i| ((i as f32) * 0.7).sin()).collect();
    let actions: Vec<f32> = (0..n).map(|i| ((i as f32) * 1.3).cos()).collect();
    let returns: Vec<f32> = (0..n).map(|i| -(i as f32) * 0.1).collect();
    let mut ws_a = Workspace::new(&actor.mlp);
    let mut ws_c = Workspace::new(&critic.mlp);
    let mut ga = vec![0f32; actor.mlp.param_count()];
    let mut gc = vec![0f32; critic.mlp.param_count()];
    let mut values = vec![0f32; n];
    let mut adv = vec![0f32; n];
    // Tiny learning rate: the parameters stay in the same regime over the run.
    let mut opt_a = RmsProp::<f32>::with_defaults(ap.len(), 1e-9);
    let mut opt_c = RmsProp::<f32>::with_defaults(cp.len(), 1e-9);
    c.bench_function("a3c_update_n10", |b| {
        b.iter(|| {
            ga.fill(0.0);
            gc.fill(0.0);
            let lc = critic.loss_and_grad(
                &cp,
                black_box(&obs),
                &returns,
                n,
                &mut ws_c,
                &mut gc,
                &mut values,
            );
            for ((a, &r), &v) in adv.iter_mut().zip(&returns).zip(&values) {
                *a = r - v;
            }
            let st = actor.loss_and_grad(&ap, &obs, &actions, &adv, n, 0.01, &mut ws_a, &mut ga);
            opt_a.step(&mut ap, &ga);
            opt_c.step(&mut cp, &gc);
            black_box((lc, st.loss))
        })
    });
}

criterion_group!(benches, bench_nn);
criterion_main!(benches);
