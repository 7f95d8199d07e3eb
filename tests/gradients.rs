//! Finite-difference checks of the hand-written backward passes in `ara3c::nn`,
//! plus optimiser and layout tests and a small learning sanity check.

use ara3c::nn::optim::{clip_grad_norm, RmsProp};
use ara3c::nn::{
    fast, log_prob_gaussian, with_kernels, Activation, Critic, GaussianActor, Kernels, Mlp,
    Workspace,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const H: f64 = 1e-6;
const BETA: f64 = 0.01;
const N: usize = 5;

/// Runs `check` once at every kernel level this CPU has (the gradients, the batch/row equalities
/// and the optimiser must hold at each).
fn every_level(check: fn()) {
    for level in Kernels::available_levels() {
        eprintln!("kernels: {level}");
        with_kernels(level, check);
    }
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

fn randn(rng: &mut ChaCha8Rng, len: usize, scale: f64) -> Vec<f64> {
    (0..len).map(|_| normal(rng) * scale).collect()
}

/// True if any hidden pre-activation of the last forward pass is within 1e-4 of a kink.
fn near_kink(mlp: &Mlp, ws: &Workspace<f64>) -> bool {
    let kinks: &[f64] = match mlp.activation() {
        Activation::Relu6 => &[0.0, 6.0],
        Activation::Relu => &[0.0],
        Activation::Tanh => &[],
    };
    (0..mlp.hidden().len()).any(|l| {
        ws.pre_activation(l)
            .iter()
            .any(|z| kinks.iter().any(|k| (z - k).abs() < 1e-4))
    })
}

fn assert_close(analytic: &[f64], numeric: &[f64], what: &str) {
    assert_eq!(analytic.len(), numeric.len());
    for (i, (&a, &b)) in analytic.iter().zip(numeric).enumerate() {
        let abs = (a - b).abs();
        let rel = abs / a.abs().max(b.abs()).max(1e-8);
        assert!(
            rel <= 1e-6 || abs <= 1e-8,
            "{what}: parameter {i}: analytic {a:e} vs numeric {b:e} (rel {rel:e}, abs {abs:e})"
        );
    }
}

fn numeric_grad(params: &[f64], mut f: impl FnMut(&[f64]) -> f64) -> Vec<f64> {
    let mut p = params.to_vec();
    (0..p.len())
        .map(|i| {
            let orig = p[i];
            p[i] = orig + H;
            let up = f(&p);
            p[i] = orig - H;
            let down = f(&p);
            p[i] = orig;
            (up - down) / (2.0 * H)
        })
        .collect()
}

const ARCHS: &[&[usize]] = &[&[], &[200], &[8, 5], &[7, 6, 5]];

#[test]
fn actor_gradients_match_finite_differences() {
    every_level(actor_gradients_match_finite_differences_at);
}

fn actor_gradients_match_finite_differences_at() {
    let obs_dim = 3;
    for &hidden in ARCHS {
        for act in Activation::ALL {
            for action_dim in [1, 2] {
                let actor = GaussianActor::new(obs_dim, action_dim, hidden, act, 2.0);
                let mut ws = Workspace::new(&actor.mlp);
                let mut checked = false;
                for seed in 0..20u64 {
                    let mut rng = ChaCha8Rng::seed_from_u64(seed * 1000 + action_dim as u64);
                    let mut params: Vec<f64> = actor.mlp.init_params(&mut rng, 0.3);
                    // Non-zero biases so that every code path is exercised.
                    for l in actor.mlp.layers() {
                        for b in &mut params[l.bias_offset..l.bias_offset + l.out_dim] {
                            *b = normal(&mut rng) * 0.3;
                        }
                    }
                    let obs = randn(&mut rng, N * obs_dim, 1.0);
                    // Actions sampled from the policy itself (as in training), so that
                    // (a − μ)/σ stays moderate and the loss is well conditioned for
                    // finite differences even when σ is small.
                    actor.mlp.forward(&params, &obs, N, &mut ws);
                    let mut actions = vec![0.0; N * action_dim];
                    let (mut mu, mut sigma) = (vec![0.0; action_dim], vec![0.0; action_dim]);
                    for i in 0..N {
                        actor.mu_sigma_from_ws(&ws, i, &mut mu, &mut sigma);
                        for j in 0..action_dim {
                            actions[i * action_dim + j] = mu[j] + sigma[j] * normal(&mut rng);
                        }
                    }
                    let adv = randn(&mut rng, N, 1.0);
                    let mut grads = vec![0.0; actor.mlp.param_count()];
                    let stats = actor
                        .loss_and_grad(&params, &obs, &actions, &adv, N, BETA, &mut ws, &mut grads);
                    if near_kink(&actor.mlp, &ws) {
                        continue;
                    }
                    let l = actor.loss(&params, &obs, &actions, &adv, N, BETA, &mut ws);
                    assert_eq!(l, stats.loss);
                    assert!(stats.entropy.is_finite());
                    let num = numeric_grad(&params, |p| {
                        actor.loss(p, &obs, &actions, &adv, N, BETA, &mut ws)
                    });
                    assert_close(
                        &grads,
                        &num,
                        &format!("actor {hidden:?} {act} a{action_dim}"),
                    );
                    checked = true;
                    break;
                }
                assert!(checked, "no kink-free sample for actor {hidden:?} {act}");
            }
        }
    }
}

#[test]
fn critic_gradients_match_finite_differences() {
    every_level(critic_gradients_match_finite_differences_at);
}

fn critic_gradients_match_finite_differences_at() {
    let obs_dim = 3;
    for &hidden in ARCHS {
        for act in Activation::ALL {
            let critic = Critic::new(obs_dim, hidden, act);
            let mut ws = Workspace::new(&critic.mlp);
            let mut checked = false;
            for seed in 0..20u64 {
                let mut rng = ChaCha8Rng::seed_from_u64(seed + 77);
                let mut params: Vec<f64> = critic.mlp.init_params(&mut rng, 0.3);
                for l in critic.mlp.layers() {
                    for b in &mut params[l.bias_offset..l.bias_offset + l.out_dim] {
                        *b = normal(&mut rng) * 0.3;
                    }
                }
                let obs = randn(&mut rng, N * obs_dim, 1.0);
                let returns = randn(&mut rng, N, 2.0);
                let mut grads = vec![0.0; critic.mlp.param_count()];
                let mut values = vec![0.0; N];
                let loss = critic.loss_and_grad(
                    &params,
                    &obs,
                    &returns,
                    N,
                    &mut ws,
                    &mut grads,
                    &mut values,
                );
                if near_kink(&critic.mlp, &ws) {
                    continue;
                }
                for (i, &v) in values.iter().enumerate() {
                    assert_eq!(
                        v,
                        critic.value(&params, &obs[i * obs_dim..(i + 1) * obs_dim], &mut ws)
                    );
                }
                assert_eq!(loss, critic.loss(&params, &obs, &returns, N, &mut ws));
                let num = numeric_grad(&params, |p| critic.loss(p, &obs, &returns, N, &mut ws));
                assert_close(&grads, &num, &format!("critic {hidden:?} {act}"));
                checked = true;
                break;
            }
            assert!(checked, "no kink-free sample for critic {hidden:?} {act}");
        }
    }
}

#[test]
fn act_equals_batch_forward() {
    every_level(act_equals_batch_forward_at);
}

fn act_equals_batch_forward_at() {
    for &hidden in ARCHS {
        for act in Activation::ALL {
            for action_dim in [1, 2] {
                let actor = GaussianActor::new(3, action_dim, hidden, act, 2.0);
                let mut rng = ChaCha8Rng::seed_from_u64(5);
                let params: Vec<f64> = actor.mlp.init_params(&mut rng, 0.3);
                let obs = randn(&mut rng, 4 * 3, 1.0);
                let mut ws_batch = Workspace::new(&actor.mlp);
                actor.mlp.forward(&params, &obs, 4, &mut ws_batch);
                let mut ws1 = Workspace::new(&actor.mlp);
                for i in 0..4 {
                    let (mut mu, mut sigma) = (vec![0.0; action_dim], vec![0.0; action_dim]);
                    actor.act(
                        &params,
                        &obs[i * 3..(i + 1) * 3],
                        &mut ws1,
                        &mut mu,
                        &mut sigma,
                    );
                    let (mut mu_b, mut sigma_b) = (vec![0.0; action_dim], vec![0.0; action_dim]);
                    actor.mu_sigma_from_ws(&ws_batch, i, &mut mu_b, &mut sigma_b);
                    assert_eq!(mu, mu_b);
                    assert_eq!(sigma, sigma_b);
                    assert!(mu.iter().all(|m| m.abs() <= 2.0));
                    assert!(sigma.iter().all(|&s| s > 1e-4));
                }
            }
        }
    }
}

#[test]
fn act_f32_matches_batch_forward() {
    every_level(act_f32_matches_batch_forward_at);
}

fn act_f32_matches_batch_forward_at() {
    let actor = GaussianActor::new(3, 1, &[200], Activation::Relu6, 2.0);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let params: Vec<f32> = actor.mlp.init_params(&mut rng, 0.1);
    let obs: Vec<f32> = (0..30).map(|i| (i as f32 * 0.37).sin()).collect();
    let mut wb = Workspace::new(&actor.mlp);
    actor.mlp.forward(&params, &obs, 10, &mut wb);
    let mut w1 = Workspace::new(&actor.mlp);
    for i in 0..10 {
        let (mut mu, mut sigma) = ([0f32], [0f32]);
        actor.act(
            &params,
            &obs[i * 3..i * 3 + 3],
            &mut w1,
            &mut mu,
            &mut sigma,
        );
        let (mut mb, mut sb) = ([0f32], [0f32]);
        actor.mu_sigma_from_ws(&wb, i, &mut mb, &mut sb);
        assert_eq!((mu, sigma), (mb, sb));
    }
}

#[test]
fn backward_accumulates() {
    every_level(backward_accumulates_at);
}

fn backward_accumulates_at() {
    let actor = GaussianActor::new(3, 2, &[8, 5], Activation::Tanh, 2.0);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let params: Vec<f64> = actor.mlp.init_params(&mut rng, 0.3);
    let obs = randn(&mut rng, N * 3, 1.0);
    let actions = randn(&mut rng, N * 2, 1.0);
    let adv = randn(&mut rng, N, 1.0);
    let mut ws = Workspace::new(&actor.mlp);
    let mut once = vec![0.0; actor.mlp.param_count()];
    actor.loss_and_grad(&params, &obs, &actions, &adv, N, BETA, &mut ws, &mut once);
    let mut twice = vec![0.0; actor.mlp.param_count()];
    actor.loss_and_grad(&params, &obs, &actions, &adv, N, BETA, &mut ws, &mut twice);
    actor.loss_and_grad(&params, &obs, &actions, &adv, N, BETA, &mut ws, &mut twice);
    for (a, b) in once.iter().zip(&twice) {
        assert!(
            (2.0 * a - b).abs() <= 1e-12 * a.abs().max(1.0),
            "{a} vs {b}"
        );
    }

    // Mlp::backward directly.
    let mlp = &actor.mlp;
    mlp.forward(&params, &obs, N, &mut ws);
    let d0 = randn(&mut rng, N * 2, 1.0);
    let d1 = randn(&mut rng, N * 2, 1.0);
    let mut g1 = vec![0.0; mlp.param_count()];
    mlp.backward(&params, &mut ws, &[&d0, &d1], &mut g1);
    let mut g2 = g1.clone();
    mlp.backward(&params, &mut ws, &[&d0, &d1], &mut g2);
    for (a, b) in g1.iter().zip(&g2) {
        assert!((2.0 * a - b).abs() <= 1e-12 * a.abs().max(1.0));
    }
}

#[test]
fn workspace_handles_changing_batch_sizes() {
    every_level(workspace_handles_changing_batch_sizes_at);
}

fn workspace_handles_changing_batch_sizes_at() {
    let critic = Critic::new(3, &[7, 6], Activation::Relu);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let params: Vec<f64> = critic.mlp.init_params(&mut rng, 0.3);
    let obs = randn(&mut rng, 10 * 3, 1.0);
    let mut ws = Workspace::new(&critic.mlp);
    let mut fresh = Workspace::new(&critic.mlp);
    for &n in &[10usize, 1, 4, 10, 2] {
        critic.mlp.forward(&params, &obs[..n * 3], n, &mut ws);
        let mut ws2 = fresh.clone();
        critic.mlp.forward(&params, &obs[..n * 3], n, &mut ws2);
        assert_eq!(
            critic.mlp.head_output(&ws, 0),
            critic.mlp.head_output(&ws2, 0)
        );
        assert_eq!(critic.mlp.head_output(&ws, 0).len(), n);
        fresh = Workspace::new(&critic.mlp);
    }
}

#[test]
fn rmsprop_step_matches_hand_computation() {
    every_level(rmsprop_step_matches_hand_computation_at);
}

fn rmsprop_step_matches_hand_computation_at() {
    let mut opt = RmsProp::<f64>::new(3, 0.01, 0.9, 1e-10);
    assert_eq!(opt.ms, vec![1.0; 3]);
    let mut p = vec![1.0, -2.0, 0.5];
    let g = vec![0.5, -3.0, 0.0];
    opt.step(&mut p, &g);
    for i in 0..3 {
        let ms = 0.9 * 1.0 + 0.1 * g[i] * g[i];
        assert!((opt.ms[i] - ms).abs() < 1e-15);
        let start = [1.0, -2.0, 0.5][i];
        let expected = start - 0.01 * g[i] / (ms + 1e-10f64).sqrt();
        assert!((p[i] - expected).abs() < 1e-15, "{} vs {}", p[i], expected);
    }
    // Second step uses the updated accumulator.
    let ms_before = opt.ms.clone();
    let p_before = p.clone();
    opt.step(&mut p, &g);
    for i in 0..3 {
        let ms = 0.9 * ms_before[i] + 0.1 * g[i] * g[i];
        assert!((opt.ms[i] - ms).abs() < 1e-15);
        assert!((p[i] - (p_before[i] - 0.01 * g[i] / (ms + 1e-10f64).sqrt())).abs() < 1e-15);
    }
    let d = RmsProp::<f32>::with_defaults(2, 1e-3);
    assert_eq!(
        (d.decay, d.eps, d.ms.clone()),
        (0.9, 1e-10, vec![1.0f32; 2])
    );
}

#[test]
fn clip_grad_norm_scales_only_when_needed() {
    let mut g = vec![3.0f64, 4.0];
    assert_eq!(clip_grad_norm(&mut g, 10.0), 5.0);
    assert_eq!(g, vec![3.0, 4.0]);
    assert_eq!(clip_grad_norm(&mut g, 1.0), 5.0);
    assert!((g[0] - 0.6).abs() < 1e-15 && (g[1] - 0.8).abs() < 1e-15);
    let mut g32 = vec![30.0f32, 40.0];
    assert_eq!(clip_grad_norm(&mut g32, 5.0), 50.0);
    assert!((g32[0] - 3.0).abs() < 1e-6 && (g32[1] - 4.0).abs() < 1e-6);
}

#[test]
fn weight_layout_round_trip() {
    let mlp = Mlp::new(3, &[4, 2], Activation::Relu6, &[("mu", 2), ("sigma", 2)]);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let params: Vec<f64> = mlp.init_params(&mut rng, 1.0);
    let mut rebuilt = vec![0.0; mlp.param_count()];
    for l in mlp.layers() {
        let w = l.weight_out_in(&params);
        assert_eq!(w.len(), l.in_dim * l.out_dim);
        for o in 0..l.out_dim {
            for i in 0..l.in_dim {
                assert_eq!(
                    w[o * l.in_dim + i],
                    params[l.weight_offset + i * l.out_dim + o]
                );
            }
        }
        l.set_weight_out_in(&mut rebuilt, &w);
        rebuilt[l.bias_offset..l.bias_offset + l.out_dim]
            .copy_from_slice(&params[l.bias_offset..l.bias_offset + l.out_dim]);
    }
    assert_eq!(rebuilt, params);

    // Transposed layout semantics: forward of a no-hidden net is b + W x.
    let lin = Mlp::new(3, &[], Activation::Tanh, &[("y", 2)]);
    let l = &lin.layers()[0];
    let mut p = vec![0.0; lin.param_count()];
    l.set_weight_out_in(&mut p, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    p[l.bias_offset] = 0.5;
    p[l.bias_offset + 1] = -1.0;
    let mut ws = Workspace::new(&lin);
    lin.forward(&p, &[1.0, 0.0, -1.0], 1, &mut ws);
    assert_eq!(
        lin.head_output(&ws, 0),
        &[0.5 + 1.0 - 3.0, -1.0 + 4.0 - 6.0]
    );
}

#[test]
fn layer_table_and_param_counts() {
    let actor = GaussianActor::new(3, 1, &[200], Activation::Relu6, 2.0);
    assert_eq!(actor.mlp.param_count(), 3 * 200 + 200 + 2 * (200 + 1));
    assert_eq!(actor.mlp.param_count(), 1202);
    let names: Vec<&str> = actor.mlp.layers().iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["hidden0", "mu", "sigma"]);
    let critic = Critic::new(3, &[100], Activation::Relu6);
    assert_eq!(critic.mlp.param_count(), 3 * 100 + 100 + 100 + 1);
    let deep = Mlp::new(3, &[7, 6, 5], Activation::Tanh, &[("a", 2)]);
    let names: Vec<&str> = deep.layers().iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["hidden0", "hidden1", "hidden2", "a"]);
    assert_eq!(
        deep.param_count(),
        (3 * 7 + 7) + (7 * 6 + 6) + (6 * 5 + 5) + (5 * 2 + 2)
    );
    // Contiguous, non-overlapping layout.
    let mut end = 0;
    for l in deep.layers() {
        assert_eq!(l.weight_offset, end);
        assert_eq!(l.bias_offset, l.weight_offset + l.in_dim * l.out_dim);
        end = l.bias_offset + l.out_dim;
    }
    assert_eq!(end, deep.param_count());
    // Biases start at zero.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let p: Vec<f32> = actor.mlp.init_params(&mut rng, 0.1);
    for l in actor.mlp.layers() {
        assert!(p[l.bias_offset..l.bias_offset + l.out_dim]
            .iter()
            .all(|&b| b == 0.0));
        assert!(p[l.weight_offset..l.bias_offset].iter().any(|&w| w != 0.0));
    }
}

#[test]
fn activation_names_parse() {
    for a in Activation::ALL {
        assert_eq!(a.name().parse::<Activation>().unwrap(), a);
        assert_eq!(a.to_string(), a.name());
    }
    let err = "sigmoid".parse::<Activation>().unwrap_err();
    assert!(
        err.contains("relu6") && err.contains("relu") && err.contains("tanh"),
        "{err}"
    );
}

#[test]
fn actor_loss_matches_closed_form() {
    every_level(actor_loss_matches_closed_form_at);
}

fn actor_loss_matches_closed_form_at() {
    // No hidden layer, all weights zero: z_mu = b_mu, z_sigma = b_sigma.
    let actor = GaussianActor::new(2, 1, &[], Activation::Relu, 2.0);
    let mut p = vec![0.0f64; actor.mlp.param_count()];
    let (mu_l, sig_l) = (actor.mlp.layers()[0].clone(), actor.mlp.layers()[1].clone());
    p[mu_l.bias_offset] = 0.3;
    p[sig_l.bias_offset] = -0.2;
    let mu = 2.0 * 0.3f64.tanh();
    let sigma = (1.0 + (-0.2f64).exp()).ln() + 1e-4;
    let obs = [0.1, 0.2, 0.3, 0.4];
    let actions = [0.5, -1.0];
    let adv = [1.5, -0.5];
    let mut ws = Workspace::new(&actor.mlp);
    let l = actor.loss(&p, &obs, &actions, &adv, 2, 0.01, &mut ws);
    let h = 0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln() + sigma.ln();
    let expected = (0..2)
        .map(|i| -(log_prob_gaussian(actions[i], mu, sigma) * adv[i] + 0.01 * h))
        .sum::<f64>()
        / 2.0;
    assert!((l - expected).abs() < 1e-12, "{l} vs {expected}");
    let mut g = vec![0.0; actor.mlp.param_count()];
    let stats = actor.loss_and_grad(&p, &obs, &actions, &adv, 2, 0.01, &mut ws, &mut g);
    assert!((stats.entropy - h).abs() < 1e-12);
}

#[test]
fn actor_learns_one_step_bandit() {
    every_level(actor_learns_one_step_bandit_at);
}

fn actor_learns_one_step_bandit_at() {
    let target = 1.3f32;
    let actor = GaussianActor::new(3, 1, &[32], Activation::Relu6, 2.0);
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut params: Vec<f32> = actor.mlp.init_params(&mut rng, 0.1);
    let mut opt = RmsProp::<f32>::with_defaults(actor.mlp.param_count(), 0.01);
    let obs1 = [0.5f32, -0.3, 0.8];
    let batch = 10;
    let obs: Vec<f32> = obs1.iter().copied().cycle().take(3 * batch).collect();
    let mut ws_act = Workspace::new(&actor.mlp);
    let mut ws = Workspace::new(&actor.mlp);
    let mut grads = vec![0f32; actor.mlp.param_count()];
    let mut baseline = 0f32;
    let (mut mu, mut sigma) = ([0f32], [0f32]);
    for _ in 0..1500 {
        let mut actions = vec![0f32; batch];
        let mut adv = vec![0f32; batch];
        actor.act(&params, &obs1, &mut ws_act, &mut mu, &mut sigma);
        for i in 0..batch {
            let eps: f32 = rng.sample(StandardNormal);
            let a = mu[0] + sigma[0] * eps;
            let r = -(a - target) * (a - target);
            actions[i] = a;
            adv[i] = r - baseline;
            baseline = 0.95 * baseline + 0.05 * r;
        }
        grads.fill(0.0);
        actor.loss_and_grad(
            &params, &obs, &actions, &adv, batch, 0.01, &mut ws, &mut grads,
        );
        opt.step(&mut params, &grads);
    }
    actor.act(&params, &obs1, &mut ws_act, &mut mu, &mut sigma);
    assert!(
        (mu[0] - target).abs() < 0.1,
        "mu = {}, sigma = {}",
        mu[0],
        sigma[0]
    );
}

/// The worker's fast path — forward each observation into its row while acting, then the update
/// without a second forward pass — gives the same gradients, bit for bit, as the batch path.
#[test]
fn row_forward_then_cached_update_equals_batch_update() {
    every_level(row_forward_then_cached_update_equals_batch_update_at);
}

fn row_forward_then_cached_update_equals_batch_update_at() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for hidden in [vec![200], vec![7, 5]] {
        let actor = GaussianActor::new(3, 1, &hidden, Activation::Relu6, 2.0);
        let params: Vec<f32> = actor.mlp.init_params(&mut rng, 0.3);
        let n = 10;
        let obs: Vec<f32> = (0..n * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let actions: Vec<f32> = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
        let adv: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut batch_ws = Workspace::new(&actor.mlp);
        let mut batch_grads = vec![0.0f32; params.len()];
        let batch = actor.loss_and_grad(
            &params,
            &obs,
            &actions,
            &adv,
            n,
            0.01,
            &mut batch_ws,
            &mut batch_grads,
        );
        let mut row_ws = Workspace::new(&actor.mlp);
        row_ws.set_batch(&actor.mlp, n);
        let (mut mu, mut sigma) = ([0.0f32], [0.0f32]);
        let (mut mu1, mut sigma1) = ([0.0f32], [0.0f32]);
        let mut single = Workspace::new(&actor.mlp);
        for i in 0..n {
            actor.act_row(
                &params,
                &obs[i * 3..i * 3 + 3],
                i,
                &mut row_ws,
                &mut mu,
                &mut sigma,
            );
            actor.act(
                &params,
                &obs[i * 3..i * 3 + 3],
                &mut single,
                &mut mu1,
                &mut sigma1,
            );
            assert_eq!((mu, sigma), (mu1, sigma1));
        }
        let mut row_grads = vec![0.0f32; params.len()];
        let cached = actor.loss_and_grad_cached(
            &params,
            &actions,
            &adv,
            n,
            0.01,
            &mut row_ws,
            &mut row_grads,
        );
        assert_eq!(batch.loss.to_bits(), cached.loss.to_bits());
        assert_eq!(batch_grads, row_grads);
    }
}

/// Acting on several observations at once (a worker with several environments) fills the
/// same rows, bit for bit, as acting on them one by one; the rows outside the block are left
/// alone.
#[test]
fn acting_on_a_block_of_rows_equals_row_by_row() {
    every_level(acting_on_a_block_of_rows_equals_row_by_row_at);
}

fn acting_on_a_block_of_rows_equals_row_by_row_at() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for hidden in [vec![200], vec![7, 5], vec![]] {
        let actor = GaussianActor::new(3, 2, &hidden, Activation::Relu6, 2.0);
        let params: Vec<f32> = actor.mlp.init_params(&mut rng, 0.3);
        let n = 12;
        let obs: Vec<f32> = (0..n * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut by_row = Workspace::new(&actor.mlp);
        by_row.set_batch(&actor.mlp, n);
        let (mut mu_r, mut sigma_r) = (vec![0.0f32; 2 * n], vec![0.0f32; 2 * n]);
        for i in 0..n {
            actor.act_row(
                &params,
                &obs[i * 3..i * 3 + 3],
                i,
                &mut by_row,
                &mut mu_r[2 * i..2 * i + 2],
                &mut sigma_r[2 * i..2 * i + 2],
            );
        }
        // Blocks of 1, 4 and 7 rows.
        let mut blocks = Workspace::new(&actor.mlp);
        blocks.set_batch(&actor.mlp, n);
        let (mut mu_b, mut sigma_b) = (vec![0.0f32; 2 * n], vec![0.0f32; 2 * n]);
        for (first, m) in [(0, 1), (1, 4), (5, 7)] {
            actor.act_rows(
                &params,
                &obs[first * 3..(first + m) * 3],
                first,
                m,
                &mut blocks,
                &mut mu_b[2 * first..2 * (first + m)],
                &mut sigma_b[2 * first..2 * (first + m)],
            );
        }
        assert_eq!((&mu_b, &sigma_b), (&mu_r, &sigma_r), "{hidden:?}");
        for head in 0..2 {
            assert_eq!(blocks.head(head), by_row.head(head));
        }
        for l in 0..hidden.len() {
            assert_eq!(blocks.activation_output(l), by_row.activation_output(l));
        }
        // A block leaves the other rows as they were.
        let before = blocks.head(0).to_vec();
        let other: Vec<f32> = (0..2 * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut mu2, mut sigma2) = ([0.0f32; 4], [0.0f32; 4]);
        actor.act_rows(&params, &other, 3, 2, &mut blocks, &mut mu2, &mut sigma2);
        assert_eq!(blocks.head(0)[..6], before[..6]);
        assert_eq!(blocks.head(0)[10..], before[10..]);
        assert_ne!(blocks.head(0)[6..10], before[6..10]);
    }
}

#[test]
fn fused_rmsprop_step_equals_step_then_copy() {
    every_level(fused_rmsprop_step_equals_step_then_copy_at);
}

fn fused_rmsprop_step_equals_step_then_copy_at() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let grads: Vec<f32> = (0..1000).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut p1: Vec<f32> = (0..1000).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut p2 = p1.clone();
    let (mut o1, mut o2) = (
        RmsProp::<f32>::new(1000, 1e-3, 0.9, 1e-10),
        RmsProp::<f32>::new(1000, 1e-3, 0.9, 1e-10),
    );
    let mut local = vec![0.0f32; 1000];
    for _ in 0..3 {
        o1.step(&mut p1, &grads);
        o2.step_into(&mut p2, &grads, &mut local);
    }
    assert_eq!(p1, p2);
    assert_eq!(p2, local);
    assert_eq!(o1.ms, o2.ms);
}

/// The exact levels give the same numbers bit for bit (forward, backward, RMSProp, f32); the
/// `fma` level gives numbers within rounding of them.
#[test]
fn exact_levels_agree_bit_for_bit_and_fma_is_close() {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let actor = GaussianActor::new(3, 1, &[200], Activation::Relu6, 2.0);
    let critic = Critic::new(3, &[100, 37], Activation::Tanh);
    let ap: Vec<f32> = actor.mlp.init_params(&mut rng, 0.3);
    let cp: Vec<f32> = critic.mlp.init_params(&mut rng, 0.3);
    let n = 10;
    let obs: Vec<f32> = (0..n * 3).map(|_| rng.random_range(-2.0..2.0)).collect();
    let actions: Vec<f32> = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
    let returns: Vec<f32> = (0..n).map(|_| rng.random_range(-3.0..1.0)).collect();
    let run = || {
        let mut ws = Workspace::new(&actor.mlp);
        let mut ga = vec![0.0f32; ap.len()];
        let st = actor.loss_and_grad(&ap, &obs, &actions, &returns, n, 0.01, &mut ws, &mut ga);
        let mut wc = Workspace::new(&critic.mlp);
        let mut gc = vec![0.0f32; cp.len()];
        let mut values = vec![0.0f32; n];
        let lc = critic.loss_and_grad(&cp, &obs, &returns, n, &mut wc, &mut gc, &mut values);
        let mut p = ap.clone();
        let mut opt = RmsProp::<f32>::with_defaults(p.len(), 1e-3);
        opt.step(&mut p, &ga);
        (vec![st.loss, st.entropy, lc], ga, gc, values, p)
    };
    let portable = with_kernels(Kernels::Portable, run);
    for level in Kernels::available_levels() {
        let got = with_kernels(level, run);
        if level.exact() {
            assert_eq!(got, portable, "{level} vs portable");
            continue;
        }
        let close = |a: &[f32], b: &[f32], what: &str| {
            let scale = b.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-6);
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-4 * scale,
                    "{level} {what}[{i}]: {x} vs {y}"
                );
            }
        };
        close(&got.0, &portable.0, "losses");
        close(&got.1, &portable.1, "actor grads");
        close(&got.2, &portable.2, "critic grads");
        close(&got.3, &portable.3, "values");
        close(&got.4, &portable.4, "params");
    }
}

/// The polynomial functions of the `fma` level keep their documented bound
/// (`fast::MAX_REL_ERROR`, 2⁻²²) against the `f64` functions, on dense grids over the ranges
/// where training uses them.
#[test]
fn fast_functions_are_within_their_bound() {
    fn worst(lo: f32, hi: f32, f: impl Fn(f32) -> f32, exact: impl Fn(f64) -> f64) -> (f64, f32) {
        let steps = 400_000;
        let mut worst = (0.0, lo);
        for k in 0..=steps {
            let x = lo + (hi - lo) * (k as f32 / steps as f32);
            let want = exact(x as f64);
            let got = f(x) as f64;
            let rel = if want == 0.0 {
                got.abs()
            } else {
                ((got - want) / want).abs()
            };
            if rel > worst.0 {
                worst = (rel, x);
            }
        }
        worst
    }
    let bound = fast::MAX_REL_ERROR;
    for (name, (err, at)) in [
        ("exp", worst(-87.0, 88.0, fast::exp, f64::exp)),
        ("exp near 0", worst(-1e-3, 1e-3, fast::exp, f64::exp)),
        ("tanh", worst(-50.0, 50.0, fast::tanh, f64::tanh)),
        ("tanh near 0", worst(-1e-3, 1e-3, fast::tanh, f64::tanh)),
        ("expm1", worst(-20.0, 20.0, fast::expm1, f64::exp_m1)),
        ("expm1 near 0", worst(-1e-3, 1e-3, fast::expm1, f64::exp_m1)),
        ("ln_1p_unit", worst(0.0, 1.0, fast::ln_1p_unit, f64::ln_1p)),
        (
            "ln_1p_unit near 0",
            worst(0.0, 1e-6, fast::ln_1p_unit, f64::ln_1p),
        ),
    ] {
        eprintln!("{name}: max relative error {err:.3e} at {at}");
        assert!(
            err <= bound,
            "{name}: relative error {err:e} at {at} > {bound:e}"
        );
    }
    let softplus = |z: f64| z.max(0.0) + (-z.abs()).exp().ln_1p();
    let (err, at) = worst(-80.0, 80.0, fast::softplus, softplus);
    eprintln!("softplus: max relative error {err:.3e} at {at}");
    assert!(err <= 2.0 * bound, "softplus: {err:e} at {at}");
    assert!(fast::tanh(f32::NAN).is_nan() && fast::exp(f32::NAN).is_nan());
    assert_eq!(fast::tanh(0.0), 0.0);
    assert_eq!(fast::tanh(100.0), 1.0);
    assert_eq!(fast::tanh(-100.0), -1.0);
    assert_eq!(fast::exp(0.0), 1.0);
}

#[test]
fn kernel_levels_parse_and_the_default_is_available() {
    for k in Kernels::ALL {
        assert_eq!(k.name().parse::<Kernels>().unwrap(), k);
        assert_eq!(k.name().to_uppercase().parse::<Kernels>().unwrap(), k);
    }
    let err = "avx512".parse::<Kernels>().unwrap_err();
    assert!(err.contains("portable") && err.contains("fma"), "{err}");
    assert!(Kernels::default_level().available());
    assert!(Kernels::Portable.available() && Kernels::Portable.exact());
}
