//! The perturbation wrappers: each does what it says on any environment, zero perturbation is
//! the unwrapped environment bit for bit, bad values are errors, and an error inside a wrapped
//! step leaves everything as it was.

use ara3c::env::params::EnvParams;
use ara3c::env::pendulum::{Pendulum, PendulumConfig, Version};
use ara3c::env::perturb::{Impact, Perturbations};
use ara3c::env::wrappers::{
    ActionDelay, ActuatorGain, ActuatorNoise, ImpactForce, ObsDelay, ObsNoise,
};
use ara3c::env::{Env, EnvError};
use ara3c::world;

fn pendulum(cfg: PendulumConfig) -> Box<dyn Env> {
    Box::new(Pendulum::new(Version::V1, cfg, "pendulum-v1").unwrap())
}

fn make(env: &str, perturb: Perturbations) -> Box<dyn Env> {
    world::make(env, &EnvParams::new(), &perturb, 0.3).unwrap()
}

/// (obs, reward, applied protagonist, applied adversary) of `steps` steps from reset(seed).
type Rollout = Vec<(Vec<f64>, f64, Vec<f64>, Vec<f64>)>;

fn rollout(env: &mut dyn Env, seed: u64, steps: usize) -> Rollout {
    let dim = env.spec().action_dim;
    let adv = env.spec().adversary_dim;
    env.reset(Some(seed)).unwrap();
    (0..steps)
        .map(|t| {
            let a = vec![((t as f64) * 0.37).sin() * 1.5; dim];
            let b = vec![((t as f64) * 0.11).cos() * 0.5; adv];
            let s = env.step(&a, &b).unwrap();
            (
                s.obs.to_vec(),
                s.reward,
                s.applied_protagonist.to_vec(),
                s.applied_adversary.to_vec(),
            )
        })
        .collect()
}

#[test]
fn zero_perturbation_is_the_unwrapped_environment_bit_for_bit() {
    for name in ["pendulum-v1", "pendulum-v0", "point-mass"] {
        let mut plain = make(name, Perturbations::default());
        let zero = || (world::entry(name).unwrap().make)(&EnvParams::new()).unwrap();
        let mut wrapped: Vec<Box<dyn Env>> = vec![
            Box::new(ObsNoise::new(zero(), 0.0).unwrap()),
            Box::new(ActuatorNoise::new(zero(), 0.0).unwrap()),
            Box::new(ActuatorGain::new(zero(), 1.0).unwrap()),
            Box::new(ObsDelay::new(zero(), 0)),
            Box::new(ActionDelay::new(zero(), 0)),
        ];
        let want = rollout(plain.as_mut(), 3, 150);
        for w in &mut wrapped {
            w.set_difficulty(0.3).unwrap();
            assert_eq!(rollout(w.as_mut(), 3, 150), want, "{name}");
        }
    }
}

#[test]
fn observation_delay_returns_the_observation_of_k_steps_ago() {
    for k in [1, 3] {
        let mut plain = make("pendulum-v1", Perturbations::default());
        let mut delayed = make(
            "pendulum-v1",
            Perturbations {
                obs_delay: k,
                ..Default::default()
            },
        );
        let first = plain.reset(Some(9)).unwrap().to_vec();
        assert_eq!(delayed.reset(Some(9)).unwrap(), &first[..]);
        let want = rollout(plain.as_mut(), 9, 50);
        let got = rollout(delayed.as_mut(), 9, 50);
        for t in 0..50 {
            // Gymnasium-like: before k steps have passed the reset observation is seen.
            let expected = if t >= k { &want[t - k].0 } else { &first };
            assert_eq!(&got[t].0, expected, "k = {k}, step {t}");
            // Rewards and actions are not delayed.
            assert_eq!(got[t].1, want[t].1);
        }
    }
}

#[test]
fn action_delay_applies_the_action_of_k_steps_ago() {
    let k = 2;
    let mut plain = make("point-mass", Perturbations::default());
    let mut delayed = make(
        "point-mass",
        Perturbations {
            action_delay: k,
            ..Default::default()
        },
    );
    plain.reset(Some(4)).unwrap();
    delayed.reset(Some(4)).unwrap();
    let actions: Vec<[f64; 2]> = (0..30)
        .map(|t| [(t as f64 * 0.3).sin() * 0.8, (t as f64 * 0.2).cos() * 0.8])
        .collect();
    for (t, a) in actions.iter().enumerate() {
        // The first k steps apply zero (no command has arrived yet).
        let late = if t >= k { actions[t - k] } else { [0.0, 0.0] };
        let want = plain.step(&late, &[]).unwrap();
        let want = (want.obs.to_vec(), want.applied_protagonist.to_vec());
        let got = delayed.step(a, &[]).unwrap();
        assert_eq!(
            (got.obs.to_vec(), got.applied_protagonist.to_vec()),
            want,
            "step {t}"
        );
    }
    // A new episode starts with an empty queue again.
    delayed.reset(Some(4)).unwrap();
    assert_eq!(
        delayed.step(&[0.5, 0.5], &[]).unwrap().applied_protagonist,
        &[0.0, 0.0]
    );
}

#[test]
fn noise_is_seeded_by_the_reset_and_has_the_asked_spread() {
    let noisy = Perturbations {
        obs_noise: 0.1,
        actuator_noise: 0.5,
        ..Default::default()
    };
    let run = |seed| rollout(make("pendulum-v1", noisy.clone()).as_mut(), seed, 100);
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
    // Observation noise: cos θ of an upright, still pendulum plus N(0, 0.1).
    let mut env = ObsNoise::new(
        pendulum(PendulumConfig {
            g: 0.0,
            ..Default::default()
        }),
        0.1,
    )
    .unwrap();
    env.reset(Some(2)).unwrap();
    let xs: Vec<f64> = (0..2000)
        .map(|_| env.set_state(&[0.0, 0.0]).unwrap()[0] - 1.0)
        .collect();
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
    assert!(
        mean.abs() < 0.01 && (std - 0.1).abs() < 0.01,
        "mean {mean} std {std}"
    );
    // Actuator noise reaches the reported protagonist torque.
    let mut env = ActuatorNoise::new(pendulum(PendulumConfig::default()), 0.3).unwrap();
    env.reset(Some(1)).unwrap();
    assert_ne!(env.step(&[0.5], &[]).unwrap().applied_protagonist[0], 0.5);
}

#[test]
fn impact_pushes_only_during_its_steps_and_costs_no_action() {
    let impact = Impact::torque(3.0, 2, 2);
    let run = |impact: Option<Impact>| {
        let body = pendulum(PendulumConfig {
            g: 0.0,
            ..Default::default()
        });
        let mut env = Perturbations {
            impact,
            ..Default::default()
        }
        .wrap(body)
        .unwrap();
        env.set_state(&[0.0, 0.0]).unwrap();
        (0..6)
            .map(|_| {
                env.step(&[0.0], &[]).unwrap();
                env.state()[1]
            })
            .collect::<Vec<_>>()
    };
    let v = run(Some(impact));
    assert_eq!(run(None), vec![0.0; 6]);
    assert_eq!(&v[..2], &[0.0, 0.0]);
    // 3 N m on I = 1/3: 9 rad/s², 0.45 rad/s per step of 0.05 s (the old impact term exactly).
    assert_eq!((v[2], v[3]), (0.45, 0.9), "{v:?}");
    assert_eq!(v[4], v[3]);
    let mut env = ImpactForce::new(
        pendulum(PendulumConfig::default()),
        Impact::torque(3.0, 0, 1),
    )
    .unwrap();
    env.set_state(&[0.0, 0.0]).unwrap();
    assert_eq!(env.step(&[0.0], &[]).unwrap().reward, 0.0);
}

#[test]
fn the_impact_wrapper_equals_the_pendulums_external_torque_term() {
    // The wrapper drives `set_external_force` on exactly the impact's steps; with damping and
    // friction the sum of external torques is formed as the pendulum always formed it.
    let cfg = PendulumConfig {
        damping: 0.1,
        friction: 0.05,
        ..Default::default()
    };
    let impact = Impact::torque(-6.0, 20, 5);
    let mut wrapped = ImpactForce::new(pendulum(cfg.clone()), impact).unwrap();
    let mut by_hand = pendulum(cfg);
    wrapped.reset(Some(8)).unwrap();
    by_hand.reset(Some(8)).unwrap();
    for t in 0..60 {
        let a = [(t as f64 * 0.2).sin()];
        by_hand
            .set_external_force(&[if impact.active(t) { -6.0 } else { 0.0 }])
            .unwrap();
        let w = wrapped.step(&a, &[]).unwrap().obs.to_vec();
        assert_eq!(w, by_hand.step(&a, &[]).unwrap().obs, "step {t}");
    }
}

#[test]
fn bad_values_are_errors_naming_the_field() {
    let p = || pendulum(PendulumConfig::default());
    let err = |r: Result<Box<dyn Env>, EnvError>| r.err().expect("must fail").to_string();
    assert!(err(ObsNoise::new(p(), -0.1).map(|e| Box::new(e) as _)).contains("obs_noise"));
    assert!(
        err(ActuatorNoise::new(p(), f64::NAN).map(|e| Box::new(e) as _)).contains("actuator_noise")
    );
    let nan = Impact::torque(f64::INFINITY, 0, 1);
    assert!(err(ImpactForce::new(p(), nan).map(|e| Box::new(e) as _)).contains("impact"));
    let negative = Perturbations {
        obs_noise: -1.0,
        ..Default::default()
    };
    assert!(negative
        .validate()
        .unwrap_err()
        .to_string()
        .contains("obs_noise"));
    assert!(err(negative.wrap(p())).contains("obs_noise"));
    // An environment that takes no external force refuses an impact, before any episode.
    let impact = Perturbations {
        impact: Some("1@0:1".parse().unwrap()),
        ..Default::default()
    };
    for env in ["bandit", "point-mass"] {
        let e = world::make(env, &EnvParams::new(), &impact, 0.0)
            .err()
            .unwrap();
        assert!(
            matches!(e, EnvError::NoExternalForce(_)) && e.to_string().contains(env),
            "{e}"
        );
    }
}

#[test]
fn steps_after_a_wrapped_error_still_error_cleanly_and_change_nothing() {
    let all = Perturbations {
        obs_noise: 0.1,
        actuator_noise: 0.1,
        actuator_gain: 0.8,
        impact: Some("2@1:3".parse().unwrap()),
        obs_delay: 2,
        action_delay: 2,
    };
    let mut env = make("pendulum-v1", all.clone());
    assert!(matches!(env.step(&[0.0], &[]), Err(EnvError::NotReset)));
    env.reset(Some(1)).unwrap();
    for bad in [vec![f64::NAN], vec![], vec![0.1, 0.2]] {
        assert!(env.step(&bad, &[]).is_err());
    }
    // The bad steps left no trace: the episode continues as if they never happened.
    let mut clean = make("pendulum-v1", all);
    clean.reset(Some(1)).unwrap();
    for t in 0..200 {
        let a = [(t as f64 * 0.1).sin()];
        let want = clean.step(&a, &[]).unwrap().obs.to_vec();
        assert_eq!(env.step(&a, &[]).unwrap().obs, &want[..], "step {t}");
    }
    for _ in 0..3 {
        assert!(matches!(env.step(&[0.0], &[]), Err(EnvError::EpisodeOver)));
    }
    env.reset(None).unwrap();
    assert!(env.step(&[0.0], &[]).is_ok());
}

#[test]
fn actuator_gain_scales_the_applied_command_and_is_off_at_one() {
    assert!(Perturbations::default().is_none());
    assert_eq!(Perturbations::default().actuator_gain, 1.0);
    let weak = Perturbations {
        actuator_gain: 0.7,
        ..Default::default()
    };
    let mut plain = make("pendulum-v1", Perturbations::default());
    let mut env = make("pendulum-v1", weak);
    plain.reset(Some(3)).unwrap();
    env.reset(Some(3)).unwrap();
    for t in 0..50 {
        let a = (t as f64 * 0.2).sin() * 2.0;
        let want = plain.step(&[0.7 * a], &[]).unwrap();
        let want = (want.obs.to_vec(), want.applied_protagonist.to_vec());
        let got = env.step(&[a], &[]).unwrap();
        // The applied action is the scaled command (as v1 rounds it, to float32).
        assert_eq!(
            (got.obs.to_vec(), got.applied_protagonist.to_vec()),
            want,
            "step {t}"
        );
    }
    let bad = Perturbations {
        actuator_gain: -0.1,
        ..Default::default()
    };
    assert!(bad
        .validate()
        .unwrap_err()
        .to_string()
        .contains("actuator_gain"));
    // Old config files (no actuator_gain key) read as a healthy motor.
    let old: Perturbations = toml::from_str("obs_noise = 0.1").unwrap();
    assert_eq!(old.actuator_gain, 1.0);
}
