//! PPO's losses and their gradients (Schulman et al. 2017, in CleanRL's
//! `ppo_continuous_action.py` form), on a [`GaussianActor`] with a linear head and a free log σ
//! and on a [`Critic`]; and the orthogonal initialisation both start from.
//!
//! - Clipped surrogate: L = mean_i max(−A_i·ρ_i, −A_i·clip(ρ_i, 1 − ε, 1 + ε)) − c_H·mean_i H,
//!   ρ_i = exp(log π(a_i|s_i) − log π_old(a_i|s_i)), log π summed over action dimensions.
//! - Value loss (clipped): ½·mean_i max((V − R)², (V_old + clip(V − V_old, ±ε) − R)²), or the
//!   plain ½·mean (V − R)².
//!
//! Gradients are accumulated (`+=`) into the caller's buffers, as [`crate::nn::Mlp::backward`]
//! does; the finite-difference tests below check each.

use super::heads::{ActorHead, Critic, GaussianActor};
use super::math::HALF_LN_2PI;
use super::mlp::Mlp;
use super::workspace::Workspace;
use rand::Rng;
use rand_distr::StandardNormal;

/// What one actor update measured (means over the minibatch).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SurrogateStats {
    /// The clipped surrogate loss, entropy term included.
    pub loss: f64,
    /// Entropy of the policy, summed over action dimensions.
    pub entropy: f64,
    /// CleanRL's `approx_kl`: mean of (ρ − 1) − log ρ.
    pub approx_kl: f64,
    /// The fraction of samples whose ratio was clipped (|ρ − 1| > ε).
    pub clip_fraction: f64,
}

/// log π(a|s) of a diagonal Gaussian with mean `mu` and log σ `log_std`, summed over dimensions.
pub fn log_prob(mu: &[f32], log_std: &[f32], a: &[f32]) -> f64 {
    mu.iter()
        .zip(log_std)
        .zip(a)
        .map(|((&m, &l), &a)| {
            let (m, l, a) = (m as f64, l as f64, a as f64);
            let u = (a - m) * (-l).exp();
            -0.5 * u * u - l - HALF_LN_2PI
        })
        .sum()
}

/// The clipped surrogate on `n` samples (`obs` `[n][obs_dim]`, `actions` `[n][action_dim]`,
/// `old_log_prob`, `advantages` `[n]`, the advantages already normalised if they are to be);
/// accumulates dL/dθ into `grads` (the actor's [`GaussianActor::param_count`] values).
#[allow(clippy::too_many_arguments)]
pub fn surrogate_loss_and_grad(
    actor: &GaussianActor,
    params: &[f32],
    obs: &[f32],
    actions: &[f32],
    old_log_prob: &[f32],
    advantages: &[f32],
    n: usize,
    clip: f64,
    entropy_coef: f64,
    ws: &mut Workspace<f32>,
    grads: &mut [f32],
) -> SurrogateStats {
    assert_eq!(
        actor.head,
        ActorHead::Linear,
        "PPO's loss is for a linear-head actor"
    );
    let d = actor.action_dim;
    let net = actor.mlp.param_count();
    assert_eq!(params.len(), net + d, "parameter count");
    assert_eq!(grads.len(), net + d, "gradient count");
    assert_eq!(actions.len(), n * d);
    assert_eq!(old_log_prob.len(), n);
    assert_eq!(advantages.len(), n);
    actor.mlp.forward(&params[..net], obs, n, ws);
    let log_std: Vec<f64> = params[net..].iter().map(|&l| l as f64).collect();
    let inv_var: Vec<f64> = log_std.iter().map(|&l| (-2.0 * l).exp()).collect();
    let inv_n = 1.0 / n as f64;
    let mut dmu = std::mem::take(&mut ws.dhead[0]);
    let mut dlog = vec![0.0f64; d];
    let (mut loss, mut kl, mut clipped) = (0.0, 0.0, 0usize);
    for i in 0..n {
        let mu = &ws.out[0][i * d..(i + 1) * d];
        let a = &actions[i * d..(i + 1) * d];
        let mut logp = 0.0;
        for k in 0..d {
            let e = a[k] as f64 - mu[k] as f64;
            logp += -0.5 * e * e * inv_var[k] - log_std[k] - HALF_LN_2PI;
        }
        let log_ratio = logp - old_log_prob[i] as f64;
        let ratio = log_ratio.exp();
        let adv = advantages[i] as f64;
        let unclipped = -adv * ratio;
        let clipped_term = -adv * ratio.clamp(1.0 - clip, 1.0 + clip);
        loss += unclipped.max(clipped_term);
        kl += (ratio - 1.0) - log_ratio;
        if (ratio - 1.0).abs() > clip {
            clipped += 1;
        }
        // dL/d log π: through the unclipped term when it is the larger (or the two are equal,
        // where the clip is inactive and both have this derivative).
        let g = if unclipped >= clipped_term {
            -adv * ratio * inv_n
        } else {
            0.0
        };
        for k in 0..d {
            let e = a[k] as f64 - mu[k] as f64;
            // d log π / dμ = (a − μ)/σ²; d log π / d log σ = (a − μ)²/σ² − 1.
            dmu[i * d + k] = (g * e * inv_var[k]) as f32;
            dlog[k] += g * (e * e * inv_var[k] - 1.0);
        }
    }
    let entropy: f64 = log_std.iter().map(|&l| l + 0.5 + HALF_LN_2PI).sum();
    actor
        .mlp
        .backward(&params[..net], ws, &[&dmu[..n * d]], &mut grads[..net]);
    ws.dhead[0] = dmu;
    for (g, dl) in grads[net..].iter_mut().zip(&dlog) {
        // The entropy term −c_H·H: dH/d log σ = 1 per dimension.
        *g += (dl - entropy_coef) as f32;
    }
    SurrogateStats {
        loss: loss * inv_n - entropy_coef * entropy,
        entropy,
        approx_kl: kl * inv_n,
        clip_fraction: clipped as f64 * inv_n,
    }
}

/// The value loss on `n` samples (`returns`, `old_values` `[n]`); clipped with `clip` when
/// given; times `coef`. Accumulates its gradient into `grads`; returns the loss (times `coef`).
#[allow(clippy::too_many_arguments)]
pub fn value_loss_and_grad(
    critic: &Critic,
    params: &[f32],
    obs: &[f32],
    returns: &[f32],
    old_values: &[f32],
    n: usize,
    clip: Option<f64>,
    coef: f64,
    ws: &mut Workspace<f32>,
    grads: &mut [f32],
) -> f64 {
    assert_eq!(returns.len(), n);
    assert_eq!(old_values.len(), n);
    critic.mlp.forward(params, obs, n, ws);
    let mut dv = std::mem::take(&mut ws.dhead[0]);
    let scale = coef / n as f64;
    let mut loss = 0.0;
    for i in 0..n {
        let (v, r, old) = (ws.out[0][i] as f64, returns[i] as f64, old_values[i] as f64);
        let plain = (v - r) * (v - r);
        let (l, g) = match clip {
            None => (plain, v - r),
            Some(c) => {
                let delta = v - old;
                let vc = old + delta.clamp(-c, c);
                let clipped = (vc - r) * (vc - r);
                if plain >= clipped {
                    (plain, v - r)
                } else {
                    // d vc / dv is 1 inside the clip range, 0 outside.
                    (clipped, if delta.abs() < c { vc - r } else { 0.0 })
                }
            }
        };
        loss += 0.5 * l;
        dv[i] = (scale * g) as f32;
    }
    critic.mlp.backward(params, ws, &[&dv[..n]], grads);
    ws.dhead[0] = dv;
    loss * scale
}

/// Orthogonal initialisation (Saxe et al. 2014, PyTorch's `orthogonal_`): each layer's weight
/// matrix the orthonormal factor of a Gaussian matrix times its gain, biases 0. CleanRL: √2 for
/// hidden layers, `head_gain` for the output layer (0.01 for the actor's mean, 1 for the critic).
pub fn orthogonal_params<R: Rng + ?Sized>(mlp: &Mlp, head_gain: f64, rng: &mut R) -> Vec<f32> {
    let mut params = vec![0.0f32; mlp.param_count()];
    let hidden = mlp.hidden().len();
    for (l, info) in mlp.layers().iter().enumerate() {
        let gain = if l < hidden {
            std::f64::consts::SQRT_2
        } else {
            head_gain
        };
        let w = orthogonal(info.out_dim, info.in_dim, gain, rng);
        info.set_weight_out_in(&mut params, &w);
    }
    params
}

/// A `rows × cols` matrix (row-major) with orthonormal rows or columns (whichever are fewer),
/// times `gain`: modified Gram–Schmidt on a Gaussian matrix, signs as QR with a positive
/// diagonal of R gives them.
fn orthogonal<R: Rng + ?Sized>(rows: usize, cols: usize, gain: f64, rng: &mut R) -> Vec<f32> {
    // Orthonormalise the longer vectors: k of them, each of length len.
    let (k, len) = if rows >= cols {
        (cols, rows)
    } else {
        (rows, cols)
    };
    let mut q: Vec<Vec<f64>> = (0..k)
        .map(|_| (0..len).map(|_| rng.sample(StandardNormal)).collect())
        .collect();
    for j in 0..k {
        for p in 0..j {
            let (done, rest) = q.split_at_mut(j);
            let dot: f64 = done[p].iter().zip(&rest[0]).map(|(a, b)| a * b).sum();
            for (x, &y) in rest[0].iter_mut().zip(&done[p]) {
                *x -= dot * y;
            }
        }
        let norm = q[j].iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-300);
        q[j].iter_mut().for_each(|x| *x /= norm);
    }
    let mut w = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let v = if rows >= cols { q[c][r] } else { q[r][c] };
            w[r * cols + c] = (gain * v) as f32;
        }
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::Activation;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn setup() -> (GaussianActor, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, usize) {
        let actor = GaussianActor::linear(3, 2, &[5, 4], Activation::Tanh, 1.0);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut params = orthogonal_params(&actor.mlp, 0.5, &mut rng);
        params.extend([-0.3f32, 0.2]);
        let n = 6;
        let obs: Vec<f32> = (0..n * 3)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) / 4.0)
            .collect();
        let actions: Vec<f32> = (0..n * 2)
            .map(|i| ((i * 13 % 7) as f32 - 3.0) / 3.0)
            .collect();
        let adv: Vec<f32> = (0..n).map(|i| (i as f32 - 2.5) / 2.0).collect();
        (actor, params, obs, actions, adv, n)
    }

    /// Central differences in f64 of an f32 network: agreement to a few parts in a thousand of
    /// the gradient's scale.
    fn assert_close(analytic: &[f32], numeric: &[f64], what: &str) {
        let scale = numeric.iter().fold(1e-3f64, |m, x| m.max(x.abs()));
        for (i, (&a, &n)) in analytic.iter().zip(numeric).enumerate() {
            assert!(
                (a as f64 - n).abs() <= 5e-3 * scale,
                "{what}: parameter {i}: analytic {a}, numeric {n}"
            );
        }
    }

    /// The surrogate's gradient (network weights and the free log σ), in all three regimes of
    /// the ratio: old log-probabilities shifted so that some ratios are clipped above, some
    /// below and some inside, with advantages of both signs.
    #[test]
    fn surrogate_gradient_matches_finite_differences() {
        let (actor, params, obs, actions, adv, n) = setup();
        let mut ws = Workspace::new(&actor.mlp);
        let d = actor.action_dim;
        let old: Vec<f32> = (0..n)
            .map(|i| {
                actor.mlp.forward(
                    &params[..actor.mlp.param_count()],
                    &obs[i * 3..i * 3 + 3],
                    1,
                    &mut ws,
                );
                let mu = ws.out[0][..d].to_vec();
                let lp = log_prob(&mu, actor.log_std(&params), &actions[i * d..(i + 1) * d]);
                (lp + [0.5, -0.5, 0.05, 0.3, -0.02, -0.4][i]) as f32
            })
            .collect();
        let loss = |p: &[f32], ws: &mut Workspace<f32>| {
            let mut g = vec![0.0; p.len()];
            surrogate_loss_and_grad(
                &actor, p, &obs, &actions, &old, &adv, n, 0.2, 0.01, ws, &mut g,
            )
            .loss
        };
        let mut grads = vec![0.0f32; params.len()];
        let stats = surrogate_loss_and_grad(
            &actor, &params, &obs, &actions, &old, &adv, n, 0.2, 0.01, &mut ws, &mut grads,
        );
        assert!(
            stats.clip_fraction > 0.0 && stats.clip_fraction < 1.0,
            "{stats:?}"
        );
        let h = 1e-3f32;
        let numeric: Vec<f64> = (0..params.len())
            .map(|i| {
                let (mut up, mut down) = (params.clone(), params.clone());
                up[i] += h;
                down[i] -= h;
                (loss(&up, &mut ws) - loss(&down, &mut ws)) / (up[i] - down[i]) as f64
            })
            .collect();
        assert_close(&grads, &numeric, "surrogate");
        assert!(
            grads[params.len() - 2..].iter().any(|g| g.abs() > 1e-3),
            "log σ moves"
        );
    }

    /// The clipped value loss' gradient, with old values some within the clip range of V and
    /// some beyond it; and the unclipped loss'.
    #[test]
    fn value_gradient_matches_finite_differences() {
        let critic = Critic::new(3, &[5, 4], Activation::Tanh);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let params = orthogonal_params(&critic.mlp, 1.0, &mut rng);
        let n = 6;
        let obs: Vec<f32> = (0..n * 3)
            .map(|i| ((i * 29 % 13) as f32 - 6.0) / 5.0)
            .collect();
        let returns: Vec<f32> = (0..n).map(|i| i as f32 * 0.7 - 1.5).collect();
        let mut ws = Workspace::new(&critic.mlp);
        let v: Vec<f32> = critic.values(&params, &obs, n, &mut ws).to_vec();
        let old: Vec<f32> = v
            .iter()
            .zip([0.05f32, -0.5, 0.6, -0.1, 0.9, -0.9])
            .map(|(v, s)| v + s)
            .collect();
        for clip in [Some(0.2), None] {
            let loss = |p: &[f32], ws: &mut Workspace<f32>| {
                let mut g = vec![0.0; p.len()];
                value_loss_and_grad(&critic, p, &obs, &returns, &old, n, clip, 0.5, ws, &mut g)
            };
            let mut grads = vec![0.0f32; params.len()];
            value_loss_and_grad(
                &critic, &params, &obs, &returns, &old, n, clip, 0.5, &mut ws, &mut grads,
            );
            let h = 1e-3f32;
            let numeric: Vec<f64> = (0..params.len())
                .map(|i| {
                    let (mut up, mut down) = (params.clone(), params.clone());
                    up[i] += h;
                    down[i] -= h;
                    (loss(&up, &mut ws) - loss(&down, &mut ws)) / (up[i] - down[i]) as f64
                })
                .collect();
            assert_close(&grads, &numeric, &format!("value loss, clip {clip:?}"));
        }
    }

    /// log π of a Gaussian with a free log σ against the density written out.
    #[test]
    fn log_prob_is_the_gaussian_density() {
        let lp = log_prob(&[0.5, -1.0], &[0.0, (2.0f32).ln()], &[1.0, 0.0]);
        let density = |a: f64, m: f64, s: f64| {
            (-(a - m) * (a - m) / (2.0 * s * s)).exp() / (s * (2.0 * std::f64::consts::PI).sqrt())
        };
        let expected = (density(1.0, 0.5, 1.0) * density(0.0, -1.0, 2.0)).ln();
        assert!((lp - expected).abs() < 1e-6, "{lp} vs {expected}");
    }

    #[test]
    fn orthogonal_rows_and_columns_are_orthonormal_times_the_gain() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for (rows, cols) in [(4, 9), (9, 4), (5, 5)] {
            let w = orthogonal(rows, cols, 2.0, &mut rng);
            let (k, dot): (usize, Box<dyn Fn(usize, usize) -> f64>) = if rows <= cols {
                (
                    rows,
                    Box::new(|a, b| {
                        (0..cols)
                            .map(|c| w[a * cols + c] as f64 * w[b * cols + c] as f64)
                            .sum()
                    }),
                )
            } else {
                (
                    cols,
                    Box::new(|a, b| {
                        (0..rows)
                            .map(|r| w[r * cols + a] as f64 * w[r * cols + b] as f64)
                            .sum()
                    }),
                )
            };
            for a in 0..k {
                for b in 0..k {
                    let expected = if a == b { 4.0 } else { 0.0 };
                    assert!(
                        (dot(a, b) - expected).abs() < 1e-5,
                        "{rows}x{cols} ({a},{b})"
                    );
                }
            }
        }
    }
}
