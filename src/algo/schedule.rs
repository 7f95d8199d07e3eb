//! What changes over a run's episodes: the adversary's difficulty (the curriculum), which
//! agents learn (the schedule) and their learning rates. Algorithm logic, read from the config's
//! settings; pure functions of the episode index, so that any worker, and a resumed run, agree on
//! them without state. The one exception is the adaptive curriculum, whose D is state: it lives
//! in the ledger and the [`super::TrainState`] (and so in the checkpoint), and [`adapt`] moves it.

use crate::config::{ActionRobust, Curriculum, LrSchedule, Schedule, TrainConfig};

/// The factor on every configured learning rate for the batches of episode `episode`, or None
/// under the constant schedule (the optimisers' rates are then never touched, so a constant run
/// is bit for bit what it was before schedules existed).
///
/// Linear: 1 − episode/episodes, as in Mnih et al. 2016 (annealed to 0 over the run). It is read
/// at the episode a batch belongs to, not at a global update counter, so it is the same for one
/// worker or many, and a run resumed at an episode boundary follows it exactly. The last
/// episode still learns (factor 1/episodes).
pub fn lr_scale_at(cfg: &TrainConfig, episode: usize) -> Option<f64> {
    match cfg.lr_schedule {
        LrSchedule::Constant => None,
        LrSchedule::Linear => {
            Some((1.0 - episode as f64 / cfg.episodes.max(1) as f64).clamp(0.0, 1.0))
        }
    }
}

/// Whether D is a state that [`adapt`] moves (the adaptive curriculum with an adversary that
/// pushes through the environment) rather than a function of the episode.
pub fn is_adaptive(cfg: &TrainConfig) -> bool {
    cfg.curriculum == Curriculum::Adaptive
        && cfg.has_adversary()
        && cfg.action_robust == ActionRobust::None
}

/// Adaptive difficulty: the D of the next episode, from the current `d` and the moving average
/// `ma` of the protagonist's raw return. Above the band the task is too easy, so D rises by
/// `adaptive_step`; below it D falls; inside it D stays. D stays in [`difficulty_start`,
/// `difficulty`].
///
/// How it works / source: a target-band controller on the adversary's strength, keeping it
/// "challenging yet solvable" — the remedy the robust-RL literature gives for an adversary
/// too strong to learn against (see `../shared/REFERENCES.md`, known failure modes; cf. the
/// success-rate-driven curricula of Wang et al. 2019, POET, and adaptive budgets in robust RL).
/// One worker: episode e reads the D left by episode e − 1, so the run is deterministic.
pub fn adapt(cfg: &TrainConfig, d: f64, ma: f64) -> f64 {
    let (low, high) = (cfg.adaptive_band[0], cfg.adaptive_band[1]);
    let next = if ma > high {
        d + cfg.adaptive_step
    } else if ma < low {
        d - cfg.adaptive_step
    } else {
        d
    };
    next.clamp(cfg.difficulty_start, cfg.difficulty)
}

/// The difficulty D for episode `episode` (0-based) of the run; 0 when no adversary pushes
/// through the environment (no adversary, or an action-robust one, whose strength is alpha).
/// For the adaptive curriculum this is the starting D (the ledger holds the current one).
pub fn difficulty_at(cfg: &TrainConfig, episode: usize) -> f64 {
    if !cfg.has_adversary() || cfg.action_robust != ActionRobust::None {
        return 0.0;
    }
    if episode < cfg.adversary_start {
        return 0.0;
    }
    let (d0, d1) = (cfg.difficulty_start, cfg.difficulty);
    let frac = |num: f64, den: f64| {
        if den > 0.0 {
            (num / den).clamp(0.0, 1.0)
        } else {
            1.0
        }
    };
    match cfg.curriculum {
        Curriculum::Constant => d1,
        Curriculum::Adaptive => d0,
        Curriculum::Linear => {
            d0 + (d1 - d0) * frac(episode as f64, cfg.episodes.saturating_sub(1) as f64)
        }
        Curriculum::Steps => {
            let levels = cfg.difficulty_levels;
            let level = (episode * levels / cfg.episodes.max(1)).min(levels - 1);
            d0 + (d1 - d0) * frac(level as f64, (levels - 1) as f64)
        }
    }
}

/// Which agents update in episode `episode` under the schedule: (protagonist, adversary).
pub fn learners_at(cfg: &TrainConfig, episode: usize) -> (bool, bool) {
    if !cfg.has_adversary() {
        return (true, false);
    }
    if cfg.freeze_protagonist {
        return (false, true);
    }
    // An adversary that is not acting yet has nothing to learn from.
    let adversary_on = episode >= cfg.adversary_start && !cfg.freeze_adversary;
    if !adversary_on {
        return (true, false);
    }
    match cfg.schedule {
        Schedule::Simultaneous => (true, true),
        Schedule::Alternating => {
            let protagonist_turn = (episode / cfg.alternate_every).is_multiple_of(2);
            (protagonist_turn, !protagonist_turn)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Algo;

    #[test]
    fn curricula_rise_from_start_to_end() {
        let cfg = TrainConfig {
            episodes: 101,
            difficulty_start: 0.0,
            difficulty: 1.0,
            curriculum: Curriculum::Linear,
            ..Default::default()
        };
        assert_eq!(difficulty_at(&cfg, 0), 0.0);
        assert!((difficulty_at(&cfg, 50) - 0.5).abs() < 1e-12);
        assert_eq!(difficulty_at(&cfg, 100), 1.0);
        let steps = TrainConfig {
            curriculum: Curriculum::Steps,
            difficulty_levels: 3,
            episodes: 90,
            ..cfg
        };
        let ds: Vec<f64> = [0, 29, 30, 59, 60, 89]
            .iter()
            .map(|&e| difficulty_at(&steps, e))
            .collect();
        assert_eq!(ds, vec![0.0, 0.0, 0.5, 0.5, 1.0, 1.0]);
        let a3c = TrainConfig {
            algo: Algo::A3c,
            ..Default::default()
        };
        assert_eq!(difficulty_at(&a3c, 10), 0.0);
    }

    #[test]
    fn linear_learning_rate_falls_to_zero_over_the_run() {
        let cfg = TrainConfig {
            episodes: 100,
            lr_schedule: LrSchedule::Linear,
            ..Default::default()
        };
        assert_eq!(lr_scale_at(&cfg, 0), Some(1.0));
        assert_eq!(lr_scale_at(&cfg, 50), Some(0.5));
        assert_eq!(lr_scale_at(&cfg, 99), Some(1.0 - 0.99));
        assert_eq!(lr_scale_at(&cfg, 100), Some(0.0));
        let constant = TrainConfig {
            lr_schedule: LrSchedule::Constant,
            ..Default::default()
        };
        assert_eq!(lr_scale_at(&constant, 50), None);
    }

    #[test]
    fn adaptive_difficulty_moves_toward_the_band_and_stays_in_range() {
        let cfg = TrainConfig {
            curriculum: Curriculum::Adaptive,
            difficulty_start: 0.1,
            difficulty: 0.3,
            adaptive_band: vec![-400.0, -200.0],
            adaptive_step: 0.05,
            ..Default::default()
        };
        assert!(is_adaptive(&cfg));
        assert_eq!(difficulty_at(&cfg, 123), 0.1);
        assert!(
            (adapt(&cfg, 0.1, -150.0) - 0.15).abs() < 1e-12,
            "too easy: harder"
        );
        assert_eq!(adapt(&cfg, 0.15, -300.0), 0.15, "in the band: unchanged");
        assert!(
            (adapt(&cfg, 0.15, -500.0) - 0.1).abs() < 1e-12,
            "too hard: easier"
        );
        assert_eq!(adapt(&cfg, 0.1, -900.0), 0.1, "clamped below");
        assert_eq!(adapt(&cfg, 0.3, -100.0), 0.3, "clamped above");
        let pr = TrainConfig {
            action_robust: ActionRobust::Pr,
            curriculum: Curriculum::Constant,
            ..cfg
        };
        assert!(!is_adaptive(&pr));
        assert_eq!(difficulty_at(&pr, 0), 0.0, "action-robust: alpha, not D");
    }

    #[test]
    fn alternating_schedule_takes_turns() {
        let cfg = TrainConfig {
            schedule: Schedule::Alternating,
            alternate_every: 20,
            ..Default::default()
        };
        assert_eq!(learners_at(&cfg, 0), (true, false));
        assert_eq!(learners_at(&cfg, 19), (true, false));
        assert_eq!(learners_at(&cfg, 20), (false, true));
        assert_eq!(learners_at(&cfg, 40), (true, false));
        assert_eq!(learners_at(&TrainConfig::default(), 20), (true, true));
        let a3c = TrainConfig {
            algo: Algo::A3c,
            ..Default::default()
        };
        assert_eq!(learners_at(&a3c, 20), (true, false));
    }

    #[test]
    fn the_fine_tuning_settings_keep_the_adversary_off_then_frozen() {
        let cfg = TrainConfig {
            adversary_start: 100,
            difficulty: 0.2,
            ..Default::default()
        };
        assert_eq!(difficulty_at(&cfg, 99), 0.0);
        assert_eq!(difficulty_at(&cfg, 100), 0.2);
        assert_eq!(learners_at(&cfg, 99), (true, false));
        assert_eq!(learners_at(&cfg, 100), (true, true));
        let frozen = TrainConfig {
            freeze_adversary: true,
            ..cfg
        };
        assert_eq!(learners_at(&frozen, 150), (true, false));
        assert_eq!(
            difficulty_at(&frozen, 150),
            0.2,
            "a frozen adversary still acts"
        );
    }
}
