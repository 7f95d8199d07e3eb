//! The two heads on top of an [`Mlp`]: the Gaussian actor (μ, σ) and the critic (V).

use super::activation::Activation;
use super::dispatch::{kernel_dispatch, kernels, Kernels};
use super::math::{softplus_given_exp, HALF_LN_2PI, SIGMA_FLOOR};
use super::mlp::Mlp;
use super::scalar::{c, Scalar};
use super::workspace::Workspace;

/// Batch statistics returned by [`GaussianActor::loss_and_grad`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActorStats<T> {
    /// The loss (mean over samples).
    pub loss: T,
    /// Policy entropy, summed over action dimensions, mean over samples.
    pub entropy: T,
}

/// How a [`GaussianActor`] turns its network's output into μ and σ.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActorHead {
    /// Heads "mu" and "sigma": μ = bound·tanh(z_μ), σ = softplus(z_σ) + 1e-4 (the paper's A3C
    /// actor; σ depends on the state).
    Squashed,
    /// One head "mu": μ = z_μ (linear), σ = exp(log σ) with log σ a free parameter vector of
    /// `action_dim` values stored after the network's parameters, the same in every state
    /// (CleanRL's and Stable-Baselines3's PPO actor). Actions are clipped to ±bound when played.
    Linear,
}

/// Diagonal-Gaussian policy network: [`ActorHead::Squashed`] (heads "mu" and "sigma", each
/// `action_dim`) or [`ActorHead::Linear`] (head "mu" and a free log σ).
#[derive(Clone, Debug, PartialEq)]
pub struct GaussianActor {
    pub mlp: Mlp,
    pub action_dim: usize,
    pub bound: f64,
    pub head: ActorHead,
}

impl GaussianActor {
    pub fn new(
        obs_dim: usize,
        action_dim: usize,
        hidden: &[usize],
        activation: Activation,
        bound: f64,
    ) -> Self {
        GaussianActor {
            mlp: Mlp::new(
                obs_dim,
                hidden,
                activation,
                &[("mu", action_dim), ("sigma", action_dim)],
            ),
            action_dim,
            bound,
            head: ActorHead::Squashed,
        }
    }

    /// A [`ActorHead::Linear`] actor: a network with one head "mu" and a free log σ.
    pub fn linear(
        obs_dim: usize,
        action_dim: usize,
        hidden: &[usize],
        activation: Activation,
        bound: f64,
    ) -> Self {
        GaussianActor {
            mlp: Mlp::new(obs_dim, hidden, activation, &[("mu", action_dim)]),
            action_dim,
            bound,
            head: ActorHead::Linear,
        }
    }

    /// All parameters: the network's, then (linear head) log σ.
    pub fn param_count(&self) -> usize {
        match self.head {
            ActorHead::Squashed => self.mlp.param_count(),
            ActorHead::Linear => self.mlp.param_count() + self.action_dim,
        }
    }

    /// The free log σ of a linear head (empty for a squashed one).
    pub fn log_std<'p, T>(&self, params: &'p [T]) -> &'p [T] {
        match self.head {
            ActorHead::Squashed => &[],
            ActorHead::Linear => &params[self.mlp.param_count()..],
        }
    }

    /// μ and σ for one observation; writes `mu` and `sigma` (each `action_dim`).
    /// Gives bit-identical numbers to the batch path.
    pub fn act<T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        ws: &mut Workspace<T>,
        mu: &mut [T],
        sigma: &mut [T],
    ) {
        match self.head {
            ActorHead::Squashed => {
                self.mlp.forward(params, obs, 1, ws);
                self.mu_sigma_from_ws(ws, 0, mu, sigma);
            }
            ActorHead::Linear => {
                let net = &params[..self.mlp.param_count()];
                self.mlp.forward(net, obs, 1, ws);
                mu.copy_from_slice(&ws.out[0][..self.action_dim]);
                for (s, &l) in sigma.iter_mut().zip(self.log_std(params)) {
                    *s = l.exp();
                }
            }
        }
    }

    /// μ and σ of sample `i` of the last forward pass (batch path), written to `mu`, `sigma`.
    pub fn mu_sigma_from_ws<T: Scalar>(
        &self,
        ws: &Workspace<T>,
        i: usize,
        mu: &mut [T],
        sigma: &mut [T],
    ) {
        let a = self.action_dim;
        let bound: T = c(self.bound);
        let fast = kernels() == Kernels::Fma;
        let rows = ws.out[0][i * a..(i + 1) * a]
            .iter()
            .zip(&ws.out[1][i * a..(i + 1) * a]);
        for ((m, s), (&zmu, &zsig)) in mu.iter_mut().zip(sigma.iter_mut()).zip(rows) {
            let head = GaussianHead::of(bound, zmu, zsig, fast);
            (*m, *s) = (head.mu, head.sigma);
        }
    }

    /// Batch of `n`: loss = mean over samples of −(log π(a|s)·A + β·H(π(·|s))),
    /// with log π and H summed over action dimensions. ACCUMULATES
    /// d loss/d params into `grads`.
    #[allow(clippy::too_many_arguments)]
    pub fn loss_and_grad<T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        actions: &[T],
        advantages: &[T],
        n: usize,
        beta: T,
        ws: &mut Workspace<T>,
        grads: &mut [T],
    ) -> ActorStats<T> {
        self.mlp.forward(params, obs, n, ws);
        self.loss_and_grad_cached(params, actions, advantages, n, beta, ws, grads)
    }

    /// Forwards one observation into row `row` of a batch workspace (see
    /// [`Workspace::set_batch`]) and writes μ and σ: the acting pass of a worker, whose
    /// activations the update then reuses ([`GaussianActor::loss_and_grad_cached`]) instead of
    /// running the same forward pass again. Same numbers as [`GaussianActor::act`].
    pub fn act_row<T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        row: usize,
        ws: &mut Workspace<T>,
        mu: &mut [T],
        sigma: &mut [T],
    ) {
        self.mlp.forward_row(params, obs, row, ws);
        self.mu_sigma_from_ws(ws, row, mu, sigma);
    }

    /// [`GaussianActor::act_row`] for `m` observations at once (row-major `[m][obs_dim]`),
    /// into rows `first..first + m`; writes `mu` and `sigma` (each `[m][action_dim]`). One
    /// small matrix product per layer ([`Mlp::forward_rows`]); row for row the same numbers as
    /// `act_row`.
    #[allow(clippy::too_many_arguments)]
    pub fn act_rows<T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        first: usize,
        m: usize,
        ws: &mut Workspace<T>,
        mu: &mut [T],
        sigma: &mut [T],
    ) {
        self.mlp.forward_rows(params, obs, first, m, ws);
        if m == 1 {
            let a = self.action_dim;
            self.mu_sigma_from_ws(ws, first, &mut mu[..a], &mut sigma[..a]);
        } else {
            self.mu_sigma_rows(ws, first, m, mu, sigma);
        }
    }

    kernel_dispatch! {
        /// [`GaussianActor::mu_sigma_from_ws`] of rows `first..first + m`, written to the first
        /// `m·action_dim` values of `mu` and `sigma`. Built per kernel level, by chunks of
        /// [`CHUNK`] values like [`GaussianActor::loss_terms`], so that at the `fma` level the
        /// head functions of a worker's environments vectorise; each value is computed as
        /// `mu_sigma_from_ws` computes it (the same function, so the same bits).
        fn mu_sigma_rows / mu_sigma_rows_avx2 / mu_sigma_rows_fma / mu_sigma_rows_impl
            <T: Scalar> (&self, ws: &Workspace<T>, first: usize, m: usize, mu: &mut [T],
             sigma: &mut [T])
    }

    #[inline(always)]
    fn mu_sigma_rows_impl<T: Scalar, const F: bool>(
        &self,
        ws: &Workspace<T>,
        first: usize,
        m: usize,
        mu: &mut [T],
        sigma: &mut [T],
    ) {
        let a = self.action_dim;
        let n = m * a;
        let bound: T = c(self.bound);
        let zmu = &ws.out[0][first * a..first * a + n];
        let zsig = &ws.out[1][first * a..first * a + n];
        let (mu, sigma) = (&mut mu[..n], &mut sigma[..n]);
        for j0 in (0..n).step_by(CHUNK) {
            let len = CHUNK.min(n - j0);
            let (mut zm, mut zs) = ([T::zero(); CHUNK], [T::zero(); CHUNK]);
            zm[..len].copy_from_slice(&zmu[j0..j0 + len]);
            zs[..len].copy_from_slice(&zsig[j0..j0 + len]);
            let (mut hm, mut hs) = ([T::zero(); CHUNK], [T::zero(); CHUNK]);
            for q in 0..CHUNK {
                let h = GaussianHead::of(bound, zm[q], zs[q], F);
                (hm[q], hs[q]) = (h.mu, h.sigma);
            }
            mu[j0..j0 + len].copy_from_slice(&hm[..len]);
            sigma[j0..j0 + len].copy_from_slice(&hs[..len]);
        }
    }

    /// [`GaussianActor::loss_and_grad`] on the `n` rows already forwarded into `ws` (by
    /// `act_row` with the same `params`, or a batch forward).
    #[allow(clippy::too_many_arguments)]
    pub fn loss_and_grad_cached<T: Scalar>(
        &self,
        params: &[T],
        actions: &[T],
        advantages: &[T],
        n: usize,
        beta: T,
        ws: &mut Workspace<T>,
        grads: &mut [T],
    ) -> ActorStats<T> {
        assert_eq!(ws.n, n, "the workspace holds {} rows, not {n}", ws.n);
        let mut dmu = std::mem::take(&mut ws.dhead[0]);
        let mut dsig = std::mem::take(&mut ws.dhead[1]);
        let stats = self.loss_terms(
            ws,
            actions,
            advantages,
            n,
            beta,
            Some((&mut dmu, &mut dsig)),
        );
        self.mlp.backward(params, ws, &[&dmu, &dsig], grads);
        ws.dhead[0] = dmu;
        ws.dhead[1] = dsig;
        stats
    }

    /// Same loss as [`GaussianActor::loss_and_grad`], value only.
    #[allow(clippy::too_many_arguments)]
    pub fn loss<T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        actions: &[T],
        advantages: &[T],
        n: usize,
        beta: T,
        ws: &mut Workspace<T>,
    ) -> T {
        self.mlp.forward(params, obs, n, ws);
        self.loss_terms(ws, actions, advantages, n, beta, None).loss
    }

    kernel_dispatch! {
        /// Loss and (optionally) d loss / d(head pre-outputs) from the cached forward pass.
        /// Built once per kernel level like the kernels: the code uses no `mul_add`, so the
        /// AVX2 builds give the portable numbers (at the `fma` level: with its head functions).
        fn loss_terms / loss_terms_avx2 / loss_terms_fma / loss_terms_impl <T: Scalar>
            (&self, ws: &Workspace<T>, actions: &[T], advantages: &[T], n: usize, beta: T,
             grads: Option<(&mut [T], &mut [T])>) -> ActorStats<T>
    }

    /// [`GaussianActor::loss_terms`], by chunks of [`CHUNK`] samples: first the head transform
    /// of the chunk (straight-line code, no calls at the `fma` level: it vectorises), then the
    /// rest sample by sample (`ln σ` is a libm call). Each number is computed as before.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn loss_terms_impl<T: Scalar, const F: bool>(
        &self,
        ws: &Workspace<T>,
        actions: &[T],
        advantages: &[T],
        n: usize,
        beta: T,
        mut grads: Option<(&mut [T], &mut [T])>,
    ) -> ActorStats<T> {
        let ad = self.action_dim;
        assert_eq!(actions.len(), n * ad, "actions must be [n][action_dim]");
        assert_eq!(advantages.len(), n, "one advantage per sample");
        assert!(ws.out[0].len() >= n * ad && ws.out[1].len() >= n * ad);
        if let Some((dmu, dsig)) = grads.as_ref() {
            assert!(dmu.len() >= n * ad && dsig.len() >= n * ad);
        }
        let bound: T = c(self.bound);
        let half_ln_2pi: T = c(HALF_LN_2PI);
        let half: T = c(0.5);
        let inv_n = T::one() / c(n as f64);
        let one = T::one();
        let zmu = &ws.out[0][..n * ad];
        let zsig = &ws.out[1][..n * ad];
        let mut loss = T::zero();
        let mut ent = T::zero();
        let mut heads = [[T::zero(); CHUNK]; 4];
        for j0 in (0..n * ad).step_by(CHUNK) {
            let len = CHUNK.min(n * ad - j0);
            let (mut zm, mut zs) = ([T::zero(); CHUNK], [T::zero(); CHUNK]);
            zm[..len].copy_from_slice(&zmu[j0..j0 + len]);
            zs[..len].copy_from_slice(&zsig[j0..j0 + len]);
            for q in 0..CHUNK {
                let h = GaussianHead::of(bound, zm[q], zs[q], F);
                heads[0][q] = h.mu;
                heads[1][q] = h.sigma;
                heads[2][q] = h.tanh;
                heads[3][q] = h.exp_neg_abs;
            }
            for q in 0..len {
                let j = j0 + q;
                // (No division for one action dimension: it costs tens of cycles.)
                let adv = advantages[if ad == 1 { j } else { j / ad }];
                let (mu, sigma, t, e) = (heads[0][q], heads[1][q], heads[2][q], heads[3][q]);
                let ln_sigma = sigma.ln();
                let inv_sigma = one / sigma;
                let u = (actions[j] - mu) * inv_sigma;
                let log_p = -half * u * u - ln_sigma - half_ln_2pi;
                let h = half + half_ln_2pi + ln_sigma;
                loss = loss - (log_p * adv + beta * h);
                ent = ent + h;
                if let Some((dmu, dsig)) = grads.as_mut() {
                    // d logp/dμ = u/σ; d logp/dσ = (u²−1)/σ; dH/dσ = 1/σ.
                    dmu[j] = -(adv * u * inv_sigma) * inv_n * bound * (one - t * t);
                    let sig = if zs[q] >= T::zero() {
                        one / (one + e)
                    } else {
                        e / (one + e)
                    };
                    dsig[j] = -(adv * (u * u - one) + beta) * inv_sigma * inv_n * sig;
                }
            }
        }
        ActorStats {
            loss: loss * inv_n,
            entropy: ent * inv_n,
        }
    }
}

/// Samples per chunk of [`GaussianActor::loss_terms`]: one AVX2 register of `f32`.
const CHUNK: usize = 8;

/// The actor's output transform, written once for acting, the batch path and the gradient
/// (at the `fma` level with the polynomial functions of [`fast`](super::fast), within their bound):
/// μ = bound·tanh(z_μ), σ = softplus(z_σ) + [`SIGMA_FLOOR`]. It also keeps tanh(z_μ) and e^(−|z_σ|), which the
/// gradient reuses (softplus' derivative, the sigmoid, shares e^(−|z|)); where they are unused
/// the compiler drops them.
struct GaussianHead<T> {
    mu: T,
    sigma: T,
    tanh: T,
    exp_neg_abs: T,
}

impl<T: Scalar> GaussianHead<T> {
    #[inline(always)]
    fn of(bound: T, zmu: T, zsig: T, fast: bool) -> Self {
        if fast {
            let tanh = zmu.tanh_fast();
            let exp_neg_abs = (-zsig.abs()).exp_fast();
            GaussianHead {
                mu: bound * tanh,
                sigma: zsig.max(T::zero()) + exp_neg_abs.ln_1p_unit_fast() + c(SIGMA_FLOOR),
                tanh,
                exp_neg_abs,
            }
        } else {
            let tanh = zmu.tanh();
            let exp_neg_abs = (-zsig.abs()).exp();
            GaussianHead {
                mu: bound * tanh,
                sigma: softplus_given_exp(zsig, exp_neg_abs) + c(SIGMA_FLOOR),
                tanh,
                exp_neg_abs,
            }
        }
    }
}

/// State-value network with one head "value" (1 output).
#[derive(Clone, Debug, PartialEq)]
pub struct Critic {
    pub mlp: Mlp,
}

impl Critic {
    pub fn new(obs_dim: usize, hidden: &[usize], activation: Activation) -> Self {
        Critic {
            mlp: Mlp::new(obs_dim, hidden, activation, &[("value", 1)]),
        }
    }

    /// V(s) of one observation.
    pub fn value<T: Scalar>(&self, params: &[T], obs: &[T], ws: &mut Workspace<T>) -> T {
        self.mlp.forward(params, obs, 1, ws);
        ws.out[0][0]
    }

    /// V(s) of `n` observations (`[n][obs_dim]`), in one forward pass (row for row the numbers
    /// of [`Critic::value`]).
    pub fn values<'w, T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        n: usize,
        ws: &'w mut Workspace<T>,
    ) -> &'w [T] {
        self.mlp.forward(params, obs, n, ws);
        &ws.out[0][..n]
    }

    /// loss = mean over samples of (R − V(s))²; ACCUMULATES d loss/d params
    /// into `grads`; writes V(s_i) into `values_out` (length `n`). Returns the loss.
    #[allow(clippy::too_many_arguments)]
    pub fn loss_and_grad<T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        returns: &[T],
        n: usize,
        ws: &mut Workspace<T>,
        grads: &mut [T],
        values_out: &mut [T],
    ) -> T {
        assert_eq!(returns.len(), n, "one return per sample");
        assert_eq!(values_out.len(), n, "values_out must have length n");
        self.mlp.forward(params, obs, n, ws);
        let mut dv = std::mem::take(&mut ws.dhead[0]);
        let scale: T = c(-2.0 / n as f64);
        let mut loss = T::zero();
        for (((d, vo), &v), &r) in dv
            .iter_mut()
            .zip(values_out.iter_mut())
            .zip(&ws.out[0])
            .zip(returns)
        {
            let e = r - v;
            loss = loss + e * e;
            *d = scale * e;
            *vo = v;
        }
        self.mlp.backward(params, ws, &[&dv], grads);
        ws.dhead[0] = dv;
        loss / c(n as f64)
    }

    /// Same loss as [`Critic::loss_and_grad`], value only.
    pub fn loss<T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        returns: &[T],
        n: usize,
        ws: &mut Workspace<T>,
    ) -> T {
        assert_eq!(returns.len(), n, "one return per sample");
        self.mlp.forward(params, obs, n, ws);
        let mut loss = T::zero();
        for (&v, &r) in ws.out[0].iter().zip(returns) {
            let e = r - v;
            loss = loss + e * e;
        }
        loss / c(n as f64)
    }
}
