//! Running statistics for normalising a network's inputs and a learner's rewards, in
//! Gymnasium's formulas (`gymnasium.wrappers.utils.RunningMeanStd`, `NormalizeObservation`,
//! `NormalizeReward`), which CleanRL's and Stable-Baselines3's PPO use.
//!
//! Written here rather than taken from a crate: the formulas must be Gymnasium's to the letter
//! (its initial count 1e-4, its ε, its order of update and normalise), and they are a few lines.

/// Gymnasium's ε under the square root of the variance.
pub const NORM_EPS: f64 = 1e-8;

/// A running mean and variance per dimension (Chan et al.'s parallel update), starting as
/// Gymnasium's does: mean 0, variance 1, count 1e-4.
#[derive(Clone, Debug, PartialEq)]
pub struct RunningMeanStd {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
}

impl RunningMeanStd {
    pub fn new(dim: usize) -> Self {
        RunningMeanStd {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
        }
    }

    /// Adds one sample (a batch of one: `update_from_moments` with batch variance 0).
    pub fn update(&mut self, x: &[f64]) {
        let tot = self.count + 1.0;
        for ((m, v), &x) in self.mean.iter_mut().zip(&mut self.var).zip(x) {
            let delta = x - *m;
            let m2 = *v * self.count + delta * delta * self.count / tot;
            *m += delta / tot;
            *v = m2 / tot;
        }
        self.count = tot;
    }
}

/// An observation normaliser, part of a policy: o ↦ clip((o − mean) / √(var + ε), ±clip),
/// with the running statistics it was trained with (updated while training, frozen after).
#[derive(Clone, Debug, PartialEq)]
pub struct ObsNorm {
    pub stats: RunningMeanStd,
    pub clip: f64,
}

impl ObsNorm {
    /// Fresh statistics for `dim` values.
    pub fn new(dim: usize, clip: f64) -> Self {
        ObsNorm {
            stats: RunningMeanStd::new(dim),
            clip,
        }
    }

    pub fn dim(&self) -> usize {
        self.stats.mean.len()
    }

    /// Gymnasium's `NormalizeObservation` in training: the statistics take `obs` in, then it is
    /// normalised with them (appended to `out`).
    pub fn update_and_normalize(&mut self, obs: &[f64], out: &mut Vec<f32>) {
        self.stats.update(obs);
        self.normalize_into(obs, out);
    }

    /// Appends the normalised `obs` to `out` as `f32` (what the networks read).
    pub fn normalize_into(&self, obs: &[f64], out: &mut Vec<f32>) {
        out.extend(
            obs.iter()
                .zip(&self.stats.mean)
                .zip(&self.stats.var)
                .map(|((&o, &m), &v)| {
                    ((o - m) / (v + NORM_EPS).sqrt()).clamp(-self.clip, self.clip) as f32
                }),
        );
    }

    /// The checks a normaliser read from a file must pass: `dim` values each, finite, variances
    /// not negative, a positive clip.
    pub fn check(&self, dim: usize) -> Result<(), String> {
        let s = &self.stats;
        if s.mean.len() != dim || s.var.len() != dim {
            return Err(format!(
                "the observation normaliser has {} means and {} variances, not {dim}",
                s.mean.len(),
                s.var.len()
            ));
        }
        if s.mean.iter().chain(&s.var).any(|x| !x.is_finite())
            || s.var.iter().any(|&v| v < 0.0)
            || !(s.count.is_finite() && s.count > 0.0)
        {
            return Err("the observation normaliser holds non-finite or negative values".into());
        }
        if self.clip.is_nan() || self.clip <= 0.0 {
            return Err(format!(
                "the observation normaliser's clip {} is not positive",
                self.clip
            ));
        }
        Ok(())
    }
}

/// Gymnasium's `NormalizeReward`: r ↦ r / √(var(G) + ε), G the discounted return so far
/// (G ← γ·G·(1 − terminated) + r, per environment), its variance a [`RunningMeanStd`] over every
/// environment's G; then clipped to ±clip (CleanRL's `TransformReward`).
#[derive(Clone, Debug, PartialEq)]
pub struct RewardScaler {
    pub returns: RunningMeanStd,
    /// G of each environment.
    pub running: Vec<f64>,
    pub gamma: f64,
    pub clip: f64,
}

impl RewardScaler {
    pub fn new(envs: usize, gamma: f64, clip: f64) -> Self {
        RewardScaler {
            returns: RunningMeanStd::new(1),
            running: vec![0.0; envs],
            gamma,
            clip,
        }
    }

    /// The scaled reward of environment `env`'s step with reward `r`.
    pub fn scale(&mut self, env: usize, r: f64, terminated: bool) -> f64 {
        let g = &mut self.running[env];
        *g = *g * self.gamma * if terminated { 0.0 } else { 1.0 } + r;
        let g = *g;
        self.returns.update(&[g]);
        (r / (self.returns.var[0] + NORM_EPS).sqrt()).clamp(-self.clip, self.clip)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The running statistics equal the batch mean and the population variance (with the
    /// initial count's weight, 1e-4, on the prior mean 0 and variance 1).
    #[test]
    fn running_mean_and_variance_match_the_batch_formula() {
        let xs = [3.0, -1.0, 4.0, 1.5, -5.0, 9.0, 2.6];
        let mut rms = RunningMeanStd::new(1);
        for &x in &xs {
            rms.update(&[x]);
        }
        // Pooled moments of the prior (count c0, mean 0, var 1) and the samples.
        let c0 = 1e-4;
        let n = xs.len() as f64;
        let tot = c0 + n;
        let mean = xs.iter().sum::<f64>() / tot;
        let second = (c0 * 1.0 + xs.iter().map(|x| x * x).sum::<f64>()) / tot;
        assert!(
            (rms.mean[0] - mean).abs() < 1e-12,
            "{} vs {mean}",
            rms.mean[0]
        );
        assert!((rms.var[0] - (second - mean * mean)).abs() < 1e-10);
        assert!((rms.count - tot).abs() < 1e-12);
    }

    #[test]
    fn normaliser_centres_scales_and_clips() {
        let n = ObsNorm {
            stats: RunningMeanStd {
                mean: vec![1.0, -2.0],
                var: vec![4.0, 0.0],
                count: 5.0,
            },
            clip: 10.0,
        };
        let mut out = Vec::new();
        n.normalize_into(&[3.0, 5.0], &mut out);
        assert!((out[0] - 1.0).abs() < 1e-6);
        assert_eq!(out[1], 10.0, "a zero variance is clipped, not infinite");
        assert!(n.check(2).is_ok());
        assert!(n.check(3).is_err());
    }

    #[test]
    fn reward_scaler_divides_by_the_returns_std_and_resets_on_termination() {
        let mut s = RewardScaler::new(1, 0.99, 100.0);
        let r1 = s.scale(0, 1.0, false);
        // After one update: var of {prior, G = 1} pooled.
        let expected = 1.0 / (s.returns.var[0] + NORM_EPS).sqrt();
        assert!((r1 - expected).abs() < 1e-12);
        s.scale(0, 2.0, true);
        assert_eq!(s.running[0], 2.0, "termination restarts G from the reward");
        let mut tight = RewardScaler::new(1, 0.99, 0.5);
        assert_eq!(tight.scale(0, 1.0, false), 0.5, "clipped");
        assert_eq!(tight.scale(0, -1.0, false), -0.5, "clipped");
    }
}
