//! Behaviour of the two-player pendulum beyond the golden trajectories: the adversary, the actuator
//! models, physical variations, resets and bad input. Noise, delays and impacts are wrappers:
//! `tests/wrappers.rs`.

use ara3c::env::params::EnvParams;
use ara3c::env::pendulum::{ActuatorModel, Pendulum, PendulumConfig, Version};
use ara3c::env::perturb::Perturbations;
use ara3c::env::{Env, EnvError};
use ara3c::world;
use proptest::prelude::*;

fn pendulum(cfg: PendulumConfig) -> Pendulum {
    Pendulum::new(Version::V1, cfg, "pendulum-v1").unwrap()
}

fn game(cfg: PendulumConfig, difficulty: f64) -> Pendulum {
    let mut env = pendulum(cfg);
    env.set_difficulty(difficulty).unwrap();
    env
}

#[test]
fn bad_actions_are_errors_and_leave_the_state_alone() {
    let mut env = pendulum(PendulumConfig::default());
    env.set_state(&[1.0, 0.5]).unwrap();
    for (p, a) in [
        (vec![f64::NAN], vec![]),
        (vec![f64::INFINITY], vec![]),
        (vec![], vec![]),
        (vec![0.1, 0.2], vec![]),
        (vec![0.1], vec![f64::NEG_INFINITY]),
        (vec![0.1], vec![1.0, 2.0]),
    ] {
        let err = env.step(&p, &a).unwrap_err();
        assert!(
            matches!(
                err,
                EnvError::NonFiniteAction { .. } | EnvError::ActionLength { .. }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("action"), "{err}");
        assert_eq!(env.state(), vec![1.0, 0.5]);
    }
}

#[test]
fn invalid_parameters_name_the_field() {
    let cases: Vec<(PendulumConfig, &str)> = vec![
        (
            PendulumConfig {
                m: 0.0,
                ..Default::default()
            },
            "`m`",
        ),
        (
            PendulumConfig {
                m: -1.0,
                ..Default::default()
            },
            "`m`",
        ),
        (
            PendulumConfig {
                dt: 0.0,
                ..Default::default()
            },
            "`dt`",
        ),
        (
            PendulumConfig {
                length: f64::NAN,
                ..Default::default()
            },
            "`length`",
        ),
        (
            PendulumConfig {
                end_mass: -0.02,
                ..Default::default()
            },
            "`end_mass`",
        ),
        (
            PendulumConfig {
                time_limit: 0,
                ..Default::default()
            },
            "`time_limit`",
        ),
        (
            PendulumConfig {
                init_theta: [1.0, -1.0],
                ..Default::default()
            },
            "`init_theta`",
        ),
    ];
    for (cfg, field) in cases {
        let err = Pendulum::new(Version::V1, cfg, "pendulum-v1")
            .err()
            .expect("must fail");
        assert!(err.to_string().contains(field), "{err} should name {field}");
    }
}

#[test]
fn unknown_environment_is_a_clear_error() {
    let err = world::make(
        "cartpole",
        &EnvParams::new(),
        &Perturbations::default(),
        0.0,
    )
    .err()
    .unwrap();
    assert!(err.to_string().contains("cartpole"));
    assert!(world::spec("cartpole", &EnvParams::new()).is_err());
}

#[test]
fn parameters_come_from_the_generic_table_and_bad_keys_name_key_and_env() {
    // `length` is the name, `l` (earlier versions) is still read.
    for key in ["length", "l"] {
        let p: EnvParams = toml::from_str(&format!("{key} = 2.0")).unwrap();
        assert_eq!(
            PendulumConfig::from_params(&p, "pendulum-v1")
                .unwrap()
                .length,
            2.0
        );
    }
    for (text, needles) in [
        ("mass = 1.0", ["`mass`", "pendulum-v1"]),
        ("g = \"ten\"", ["`g`", "pendulum-v1"]),
        ("obs_noise = 0.1", ["`obs_noise`", "[perturb]"]),
        ("m = 0.0", ["`m`", "positive"]),
    ] {
        let p: EnvParams = toml::from_str(text).unwrap();
        let err = world::spec("pendulum-v1", &p).unwrap_err().to_string();
        for n in needles {
            assert!(err.contains(n), "{text}: {err} should name {n}");
        }
    }
}

#[test]
fn the_spec_is_known_without_building_and_matches_the_built_one() {
    for e in world::ENVIRONMENTS {
        let spec = world::spec(e.name, &EnvParams::new()).unwrap();
        let env = world::make(e.name, &EnvParams::new(), &Perturbations::default(), 0.0).unwrap();
        assert_eq!(&spec, env.spec(), "{}", e.name);
        assert_eq!(spec.name, e.name);
        assert_eq!(spec.action_names.len(), spec.action_dim, "{}", e.name);
        assert_eq!(spec.adversary_names.len(), spec.adversary_dim, "{}", e.name);
        assert_eq!(spec.state_names.len(), env.state().len(), "{}", e.name);
    }
    let p: EnvParams = toml::from_str("max_torque = 3.0\ndt = 0.01").unwrap();
    let spec = world::spec("pendulum-v0", &p).unwrap();
    assert_eq!(
        (spec.action_bound(), spec.seconds_per_step),
        (3.0, Some(0.01))
    );
    assert_eq!(spec.state_index("thetadot"), Some(1));
}

#[test]
fn step_before_reset_and_after_truncation_are_errors() {
    let mut env = pendulum(PendulumConfig {
        time_limit: 3,
        ..Default::default()
    });
    assert_eq!(env.step(&[0.0], &[]).unwrap_err(), EnvError::NotReset);
    env.reset(Some(1)).unwrap();
    for t in 1..=3 {
        let s = env.step(&[0.0], &[]).unwrap();
        assert!(!s.terminated);
        assert_eq!(s.truncated, t == 3);
    }
    assert_eq!(env.step(&[0.0], &[]).unwrap_err(), EnvError::EpisodeOver);
    env.reset(None).unwrap();
    assert!(env.step(&[0.0], &[]).is_ok());
}

#[test]
fn default_time_limit_is_200_steps() {
    let mut env = pendulum(PendulumConfig::default());
    env.reset(Some(3)).unwrap();
    let mut n = 0;
    loop {
        n += 1;
        if env.step(&[0.5], &[]).unwrap().truncated {
            break;
        }
    }
    assert_eq!(n, 200);
}

#[test]
fn seeded_reset_is_reproducible_and_within_ranges() {
    let cfg = PendulumConfig {
        init_theta: [0.2, 0.3],
        init_thetadot: [-0.05, 0.0],
        ..Default::default()
    };
    let mut a = pendulum(cfg.clone());
    let mut b = pendulum(cfg);
    let oa = a.reset(Some(42)).unwrap().to_vec();
    let ob = b.reset(Some(42)).unwrap().to_vec();
    assert_eq!(oa, ob);
    let mut seen = std::collections::HashSet::new();
    for _ in 0..200 {
        a.reset(None).unwrap();
        let s = a.state();
        assert!(
            (0.2..=0.3).contains(&s[0]) && (-0.05..=0.0).contains(&s[1]),
            "{s:?}"
        );
        seen.insert(s[0].to_bits());
    }
    assert!(
        seen.len() > 190,
        "reset(None) must continue the random stream"
    );
    let oc = b.reset(Some(43)).unwrap().to_vec();
    assert_ne!(oa, oc);
}

#[test]
fn observation_is_cos_sin_thetadot() {
    let mut env = Pendulum::new(Version::V0, PendulumConfig::default(), "pendulum-v0").unwrap();
    let obs = env.set_state(&[0.7, -1.25]).unwrap().to_vec();
    assert_eq!(obs, vec![0.7f64.cos(), 0.7f64.sin(), -1.25]);
}

/// Difficulty 0 leaves the plain task: the adversary's torque is clipped to nothing.
#[test]
fn zero_difficulty_silences_the_adversary() {
    let mut plain = pendulum(PendulumConfig::default());
    let mut game = pendulum(PendulumConfig::default());
    plain.set_state(&[2.0, 0.1]).unwrap();
    game.set_state(&[2.0, 0.1]).unwrap();
    for t in 0..50 {
        let a = ((t as f64) * 0.37).sin() * 2.0;
        let r1 = plain.step(&[a], &[]).unwrap().reward;
        let s = game.step(&[a], &[1.5]).unwrap();
        assert_eq!(s.applied_adversary, &[0.0]);
        assert_eq!(r1, s.reward);
    }
    assert_eq!(plain.state(), game.state());
}

#[test]
fn single_actuator_clips_the_sum_and_charges_it() {
    let mut env = game(PendulumConfig::default(), 0.5);
    // Protagonist at the limit pushing +, adversary pushing + too: the sum saturates at 2.
    env.set_state(&[0.0, 0.0]).unwrap();
    let s = env.step(&[2.0], &[5.0]).unwrap();
    assert_eq!(s.applied_protagonist, &[2.0]);
    assert_eq!(s.applied_adversary, &[0.0]);
    // Opposing: 2 - 1 = 1 reaches the pendulum and the cost is 0.001 * 1^2.
    env.set_state(&[0.0, 0.0]).unwrap();
    let s = env.step(&[2.0], &[-5.0]).unwrap();
    assert_eq!(s.applied_adversary, &[-1.0]);
    assert!((s.reward + 0.001).abs() < 1e-9, "{}", s.reward);
    let expected_thdot = 3.0 * 1.0 * 0.05; // 3/(m l^2) * u * dt
    assert!((env.state()[1] - expected_thdot).abs() < 1e-7);
}

#[test]
fn two_motors_clip_each_and_charge_the_protagonist() {
    let cfg = PendulumConfig {
        actuator: ActuatorModel::TwoMotors,
        ..Default::default()
    };
    let mut env = game(cfg, 0.5);
    env.set_state(&[0.0, 0.0]).unwrap();
    let s = env.step(&[2.0], &[5.0]).unwrap();
    assert_eq!(s.applied_protagonist, &[2.0]);
    assert_eq!(s.applied_adversary, &[1.0]);
    assert!((s.reward + 0.001 * 4.0).abs() < 1e-7, "{}", s.reward);
    assert!(
        (env.state()[1] - 3.0 * 3.0 * 0.05).abs() < 1e-6,
        "3 N m reached the rod"
    );
}

/// With an end mass the dynamics are those of a rod plus a point mass, derived independently here.
#[test]
fn end_mass_follows_rod_plus_point_mass_physics() {
    let (m, l, g, mc, dt) = (1.0, 1.0, 10.0, 0.08, 0.05);
    let cfg = PendulumConfig {
        end_mass: mc,
        ..Default::default()
    };
    let mut env = Pendulum::new(Version::V0, cfg, "pendulum-v0").unwrap();
    let (th, thd, u) = (0.9_f64, -0.3_f64, 1.1_f64);
    env.set_state(&[th, thd]).unwrap();
    env.step(&[u], &[]).unwrap();
    let inertia = m * l * l / 3.0 + mc * l * l;
    let acc = ((m * g * l / 2.0 + mc * g * l) * th.sin() + u) / inertia;
    let newthd = thd + acc * dt;
    let s = env.state();
    assert!((s[1] - newthd).abs() < 1e-12);
    assert!((s[0] - (th + newthd * dt)).abs() < 1e-12);
}

#[test]
fn heavier_end_mass_swings_slower_under_the_same_torque() {
    let mut speeds = vec![];
    for mc in [0.0, 0.02, 0.04, 0.08] {
        let mut env = pendulum(PendulumConfig {
            end_mass: mc,
            ..Default::default()
        });
        env.set_state(&[std::f64::consts::PI, 0.0]).unwrap();
        for _ in 0..5 {
            env.step(&[2.0], &[]).unwrap();
        }
        speeds.push(env.state()[1]);
    }
    assert!(speeds.windows(2).all(|w| w[1] < w[0]), "{speeds:?}");
}

#[test]
fn damping_and_friction_slow_a_spinning_pendulum() {
    let spin = |cfg: PendulumConfig| {
        let mut env = pendulum(PendulumConfig { g: 0.0, ..cfg });
        env.set_state(&[0.0, 4.0]).unwrap();
        for _ in 0..20 {
            env.step(&[0.0], &[]).unwrap();
        }
        env.state()[1]
    };
    let free = spin(PendulumConfig::default());
    assert_eq!(free, 4.0);
    let damped = spin(PendulumConfig {
        damping: 0.1,
        ..Default::default()
    });
    // Exact: thdot_{k+1} = thdot_k (1 - 3 b dt), 20 times.
    assert!(
        (damped - 4.0 * (1.0 - 3.0 * 0.1 * 0.05f64).powi(20)).abs() < 1e-9,
        "{damped}"
    );
    let rubbed = spin(PendulumConfig {
        friction: 0.2,
        ..Default::default()
    });
    assert!(
        (rubbed - (4.0 - 20.0 * 3.0 * 0.2 * 0.05)).abs() < 1e-9,
        "{rubbed}"
    );
}

#[test]
fn set_difficulty_rejects_bad_values_and_moves_the_bound() {
    let mut env = pendulum(PendulumConfig::default());
    assert!(env.set_difficulty(f64::NAN).is_err());
    assert!(env.set_difficulty(-0.1).is_err());
    env.set_difficulty(0.25).unwrap();
    assert_eq!(env.spec().adversary_bound, 0.5);
}

proptest! {
    /// Whatever the players ask, the torques that reach the rod respect the bounds, and the reward
    /// stays in gym's range.
    #[test]
    fn torques_respect_bounds(
        th in -10.0f64..10.0, thd in -8.0f64..8.0,
        p in -50.0f64..50.0, a in -50.0f64..50.0, d in 0.0f64..1.5, two in any::<bool>(),
    ) {
        let actuator = if two { ActuatorModel::TwoMotors } else { ActuatorModel::SingleActuator };
        let mut env = game(PendulumConfig { actuator, ..Default::default() }, d);
        env.set_state(&[th, thd]).unwrap();
        let s = env.step(&[p], &[a]).unwrap();
        let (ap, aa) = (s.applied_protagonist[0], s.applied_adversary[0]);
        prop_assert!(ap.abs() <= 2.0);
        prop_assert!(aa.abs() <= 2.0 * d + 1e-6);
        if !two { prop_assert!((ap + aa).abs() <= 2.0 + 1e-6); }
        let worst = std::f64::consts::PI.powi(2) + 0.1 * 64.0 + 0.001 * 4.0;
        prop_assert!(s.reward <= 0.0 && s.reward >= -worst - 1e-6, "{}", s.reward);
        prop_assert!(env.state()[1].abs() <= 8.0);
    }
}
