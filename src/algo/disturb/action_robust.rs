//! Action-robust mixing (PR / NR-MDP): the adversary's action mixed into the protagonist's.
//!
//! `action_robust = "pr" | "nr"`, `alpha` (Tessler, Efroni, Mannor 2019, "Action Robust
//! Reinforcement Learning and Applications in Continuous Control"): the adversary acts in the
//! protagonist's action space and [`robust_action`] mixes the two actions before the
//! environment's step. PR: with probability α the adversary's action is applied instead of the
//! protagonist's; NR: (1 − α)·a + α·ā is applied. The environment's adversary channel stays
//! empty and D is not used (progress records D = 0). Both agents learn by policy gradient from
//! their own sampled actions (the protagonist from r, the adversary from −r); on a PR step where
//! an agent's action was not applied its score-function term has zero mean, so the gradient
//! stays unbiased (Tessler et al. train DDPG-style instead).

use crate::config::ActionRobust;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// The action applied under action-robust training, written to `out`: PR — the adversary's
/// `a_a` with probability `alpha` (one coin from `rng`), else the protagonist's `a_p`; NR —
/// `(1 − alpha)·a_p + alpha·a_a`. With `ActionRobust::None` it copies `a_p` (the worker does
/// not call it then).
#[inline]
pub fn robust_action(
    mode: ActionRobust,
    alpha: f64,
    a_p: &[f64],
    a_a: &[f64],
    rng: &mut ChaCha8Rng,
    out: &mut [f64],
) {
    match mode {
        ActionRobust::None => out.copy_from_slice(a_p),
        ActionRobust::Pr => {
            let replaced = rng.random::<f64>() < alpha;
            out.copy_from_slice(if replaced { a_a } else { a_p });
        }
        ActionRobust::Nr => {
            for ((o, &p), &a) in out.iter_mut().zip(a_p).zip(a_a) {
                *o = (1.0 - alpha) * p + alpha * a;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn pr_replaces_with_probability_alpha_and_nr_blends() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut out = [0.0];
        let mut replaced = 0;
        for _ in 0..10_000 {
            robust_action(ActionRobust::Pr, 0.1, &[1.0], &[-2.0], &mut rng, &mut out);
            assert!(out[0] == 1.0 || out[0] == -2.0);
            replaced += (out[0] == -2.0) as usize;
        }
        assert!((800..1200).contains(&replaced), "{replaced} of 10000");
        robust_action(ActionRobust::Pr, 0.0, &[1.0], &[-2.0], &mut rng, &mut out);
        assert_eq!(out, [1.0]);
        robust_action(ActionRobust::Pr, 1.0, &[1.0], &[-2.0], &mut rng, &mut out);
        assert_eq!(out, [-2.0]);
        robust_action(ActionRobust::Nr, 0.25, &[1.0], &[-2.0], &mut rng, &mut out);
        assert_eq!(out, [0.75 * 1.0 + 0.25 * -2.0]);
    }
}
