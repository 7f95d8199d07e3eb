//! The rig model (`rig-v0`): each physical effect it claims, checked so that breaking it fails.

mod common;

use ara3c::env::params::EnvParams;
use ara3c::env::pendulum::angle_normalize;
use ara3c::env::rig::{Rig, RigConfig};
use ara3c::env::Env;
use ara3c::world;
use std::f64::consts::PI;

fn rig(cfg: RigConfig) -> Rig {
    Rig::new(cfg).unwrap()
}

/// No friction, no latency, gravity almost off: effects can be read one at a time.
fn bare() -> RigConfig {
    RigConfig {
        motor_damping: 0.0,
        motor_friction: 0.0,
        latency_steps: 0,
        ..Default::default()
    }
}

#[test]
fn registered_and_shaped_like_the_pendulum() {
    let spec = world::spec("rig-v0", &EnvParams::new()).unwrap();
    assert_eq!(
        (spec.obs_dim, spec.action_dim, spec.action_bound()),
        (3, 1, 2.0)
    );
    assert_eq!(spec.time_limit, 250);
    assert!((spec.seconds_per_step.unwrap() - 1.0 / 30.0).abs() < 1e-15);
    let mut env = world::make("rig-v0", &EnvParams::new(), &Default::default(), 0.0).unwrap();
    let obs = env.reset(Some(3)).unwrap().to_vec();
    // At rest at the bottom: [cos, sin, 0] of an angle near π.
    assert!(
        obs[0] < -0.99 && obs[1].abs() < 0.03 && obs[2] == 0.0,
        "{obs:?}"
    );
    // A typo names the key and the environment.
    let mut p = EnvParams::new();
    p.set("rod_mas", 0.3);
    let err = world::spec("rig-v0", &p).unwrap_err().to_string();
    assert!(err.contains("rod_mas") && err.contains("rig-v0"), "{err}");
}

#[test]
fn energy_is_conserved_without_friction_and_only_lost_with_it() {
    // 100 s of free swinging from horizontal: the semi-implicit integrator keeps the energy
    // within 1 % of the swing's scale (G = 0.66 J) and does not drift (explicit Euler at the same
    // step would have gained many times the energy by then).
    let mut env = rig(RigConfig {
        time_limit: 3000,
        ..bare()
    });
    env.set_state(&[PI / 2.0, 0.0]).unwrap();
    let e0 = env.energy();
    let (mut early, mut late) = (0.0f64, 0.0f64);
    for k in 0..3000 {
        env.step(&[0.0], &[]).unwrap();
        let dev = (env.energy() - e0).abs();
        if k < 300 {
            early = early.max(dev);
        } else if k >= 2700 {
            late = late.max(dev);
        }
    }
    let g = RigConfig::default().gravity_torque();
    assert!(
        early.max(late) < 1e-2 * g,
        "energy off by {early}, later {late} J"
    );
    assert!(
        late < 1.5 * early + 1e-6 * g,
        "energy drifts: {early} then {late} J"
    );

    let mut env = rig(RigConfig::default());
    env.set_state(&[PI / 2.0, 0.0]).unwrap();
    let mut last = env.energy();
    let start = last;
    for _ in 0..250 {
        env.step(&[0.0], &[]).unwrap();
        let e = env.energy();
        assert!(e <= last + 1e-4 * g, "friction added energy: {last} -> {e}");
        last = e;
    }
    assert!(
        last < start - 0.05 * g,
        "friction lost too little: {start} -> {last}"
    );
}

/// The number of direction reversals of an energy-pumping (bang-bang) swing-up from rest, and
/// whether it reached the top within the time.
fn bang_bang_swings(cfg: RigConfig, steps: usize) -> (usize, bool) {
    let mut env = rig(RigConfig {
        time_limit: steps,
        ..cfg
    });
    let mut obs = env.set_state(&[PI, 0.0]).unwrap().to_vec();
    let (mut reversals, mut last_sign) = (0, 0.0f64);
    for _ in 0..steps {
        // Push along the measured velocity (from rest: one way), the fastest pump there is.
        let a = if obs[2] == 0.0 {
            2.0
        } else {
            2.0 * obs[2].signum()
        };
        obs = env.step(&[a], &[]).unwrap().obs.to_vec();
        let s = env.state();
        if s[1] != 0.0 {
            if last_sign != 0.0 && s[1].signum() != last_sign {
                reversals += 1;
            }
            last_sign = s[1].signum();
        }
        if angle_normalize(s[0]).abs() < 0.3 {
            return (reversals, true);
        }
    }
    (reversals, false)
}

#[test]
fn the_motor_cannot_lift_the_rod_directly_and_needs_at_least_three_swings() {
    let cfg = RigConfig::default();
    assert!(cfg.max_motor_torque() < cfg.gravity_torque());
    // Full current one way from rest: the rod never rises past horizontal.
    let mut env = rig(RigConfig {
        time_limit: 300,
        ..cfg.clone()
    });
    env.set_state(&[PI, 0.0]).unwrap();
    for _ in 0..300 {
        env.step(&[2.0], &[]).unwrap();
        let from_bottom = angle_normalize(env.state()[0] - PI).abs();
        assert!(from_bottom < PI / 2.0, "lifted to {from_bottom} rad");
    }
    let (reversals, up) = bang_bang_swings(cfg.clone(), 600);
    assert!(up, "the motor never got the rod up in 20 s");
    // A swing is a half-period: the rod reverses at least three times before it gets up.
    assert!(
        reversals >= 3,
        "up after {reversals} swings: the paper needs at least 3"
    );
    // The test can fail: a stronger motor lifts the rod in fewer swings.
    let strong = RigConfig {
        gear_ratio: 12.0,
        ..cfg
    };
    let (reversals, up) = bang_bang_swings(strong, 600);
    assert!(up && reversals < 3, "strong motor: {reversals} swings");
}

#[test]
fn the_encoder_quantises_the_angle_and_the_velocity_is_differenced_from_it() {
    for counts in [2000usize, 500] {
        let cfg = RigConfig {
            encoder_counts: counts,
            ..bare()
        };
        let q = 2.0 * PI / counts as f64;
        let dt = cfg.dt;
        let mut env = rig(cfg);
        env.set_state(&[PI / 3.0, 1.7]).unwrap();
        for _ in 0..60 {
            let obs = env.step(&[0.3], &[]).unwrap().obs.to_vec();
            let th = obs[1].atan2(obs[0]);
            let k = th / q;
            assert!(
                (k - k.round()).abs() < 1e-6,
                "angle {th} is not whole counts of {q}"
            );
            let kv = obs[2] * dt / q;
            assert!(
                (kv - kv.round()).abs() < 1e-6,
                "velocity {} is not counts/dt",
                obs[2]
            );
            // Within one count of the true angle.
            assert!(angle_normalize(th - env.state()[0]).abs() <= q / 2.0 + 1e-12);
        }
    }
    // Slower than one count per period: the estimate reads 0 or one count per period.
    let mut env = rig(RigConfig { g: 1e-9, ..bare() });
    env.set_state(&[0.0, 0.05]).unwrap();
    let one = 2.0 * PI / 2000.0 * 30.0;
    let mut seen = vec![];
    for _ in 0..30 {
        seen.push(env.step(&[0.0], &[]).unwrap().obs[2]);
    }
    assert!(
        seen.iter().all(|&v| v == 0.0 || (v - one).abs() < 1e-9),
        "{seen:?}"
    );
    assert!(seen.contains(&0.0) && seen.iter().any(|&v| v > 0.0));
}

#[test]
fn a_command_takes_effect_one_control_period_later() {
    let run = |latency: usize| {
        let mut env = rig(RigConfig {
            latency_steps: latency,
            ..bare()
        });
        env.set_state(&[PI, 0.0]).unwrap();
        let mut out = vec![];
        for a in [2.0, 0.0, 0.0] {
            let s = env.step(&[a], &[]).unwrap();
            out.push((s.applied_protagonist[0], env.state()[1]));
        }
        out
    };
    let delayed = run(1);
    assert_eq!(delayed[0].0, 0.0);
    assert!(
        delayed[0].1.abs() < 1e-9,
        "moved before the command arrived"
    );
    assert_eq!(delayed[1].0, 2.0);
    assert!(delayed[1].1 > 0.1);
    assert_eq!(delayed[2].0, 0.0);
    let immediate = run(0);
    assert_eq!(immediate[0].0, 2.0);
    assert!(immediate[0].1 > 0.1);
    let two = run(2);
    assert_eq!((two[0].0, two[1].0, two[2].0), (0.0, 0.0, 2.0));
}

#[test]
fn both_motors_friction_acts_viscous_and_coulomb() {
    // Gravity off: only friction decelerates a spinning rod.
    let flat = RigConfig { g: 1e-12, ..bare() };
    let inertia = flat.axis_inertia();
    let dt = flat.dt;
    // Coulomb: linear deceleration by 2c/I (two motors), then the rod stops and stays.
    let c = 0.008;
    let mut env = rig(RigConfig {
        motor_friction: c,
        ..flat.clone()
    });
    env.set_state(&[0.0, 1.0]).unwrap();
    env.step(&[0.0], &[]).unwrap();
    let expected = 1.0 - 2.0 * c / inertia * dt;
    assert!(
        (env.state()[1] - expected).abs() < 1e-9,
        "{} vs {expected}",
        env.state()[1]
    );
    for _ in 0..200 {
        env.step(&[0.0], &[]).unwrap();
        if env.state()[1] == 0.0 {
            break;
        }
    }
    assert_eq!(
        env.state()[1],
        0.0,
        "Coulomb friction never stopped the rod"
    );
    let th = env.state()[0];
    for _ in 0..30 {
        env.step(&[0.0], &[]).unwrap();
    }
    assert_eq!(
        env.state(),
        vec![th, 0.0, env.state()[2]],
        "the rod crept at rest"
    );
    // A current below the friction torque does not move it; above, it does.
    let below = 0.9 * 2.0 * c / flat.torque_per_amp() * 1000.0 / flat.ma_per_unit;
    env.step(&[below], &[]).unwrap();
    assert_eq!(env.state()[1], 0.0);
    env.step(&[2.0], &[]).unwrap();
    assert!(env.state()[1] > 0.0);

    // Viscous: exponential decay at 2b/I.
    let b = 5e-4;
    let mut env = rig(RigConfig {
        motor_damping: b,
        ..flat
    });
    env.set_state(&[0.0, 3.0]).unwrap();
    for _ in 0..30 {
        env.step(&[0.0], &[]).unwrap();
    }
    let expected = 3.0 * (-2.0 * b / inertia * 30.0 * dt).exp();
    let got = env.state()[1];
    assert!(
        (got - expected).abs() < 1e-3 * expected,
        "{got} vs {expected}"
    );
}

#[test]
fn the_speed_soft_limit_scales_the_command_and_clips_the_estimate() {
    let flat = RigConfig { g: 1e-12, ..bare() };
    for (mode, v0, want) in [
        ("scale", 15.0, 2.0 * 10.0 / 15.0),
        ("scale", -15.0, 2.0 * 10.0 / 15.0),
        ("original", -15.0, -2.0 * 10.0 / 15.0),
    ] {
        let mut p = EnvParams::of(&flat);
        p.set("soft_limit", mode);
        let mut env = rig(RigConfig::from_params(&p).unwrap());
        env.set_state(&[0.0, v0]).unwrap();
        // First step: the estimate is 0 (reset), no limit; it measures the speed.
        let obs = env.step(&[0.0], &[]).unwrap().obs.to_vec();
        assert_eq!(obs[2], 10.0 * v0.signum(), "the estimate is clipped to ±10");
        let s = env.step(&[2.0], &[]).unwrap();
        // The estimate is whole counts: allow one count of speed error.
        let got = s.applied_protagonist[0];
        assert!((got - want).abs() < 0.02, "{mode} at {v0}: {got} vs {want}");
    }
    // Under the limit nothing is scaled.
    let mut env = rig(flat);
    env.set_state(&[0.0, 5.0]).unwrap();
    env.step(&[0.0], &[]).unwrap();
    assert_eq!(env.step(&[2.0], &[]).unwrap().applied_protagonist[0], 2.0);
}

#[test]
fn the_reward_is_the_rig_controllers() {
    let mut env = rig(RigConfig::default());
    let obs = env.set_state(&[PI, 0.0]).unwrap().to_vec();
    let th = obs[1].atan2(obs[0]);
    let r = env.step(&[1.5], &[]).unwrap().reward;
    let want = -(th * th + 0.001 * 1.5 * 1.5);
    assert!((r - want).abs() < 1e-12, "{r} vs {want}");
    // The velocity weight is configurable (0.01 by default).
    let mut env = rig(RigConfig {
        velocity_cost: 0.1,
        ..bare()
    });
    env.set_state(&[0.0, 4.0]).unwrap();
    let obs = env.step(&[0.0], &[]).unwrap().obs.to_vec();
    let r = env.step(&[0.0], &[]).unwrap().reward;
    let th = obs[1].atan2(obs[0]);
    assert!((r + th * th + 0.1 * obs[2] * obs[2]).abs() < 1e-12);
}

#[test]
fn a_clog_slows_the_swing_as_the_physics_says() {
    // Small oscillations: period 2π·sqrt(I/G), I and G both with the clog.
    for clog in [0.0, 0.08] {
        let cfg = RigConfig {
            end_mass: clog,
            encoder_counts: 100_000_000,
            ..bare()
        };
        let want = 2.0 * PI * (cfg.axis_inertia() / cfg.gravity_torque()).sqrt();
        let dt = cfg.dt;
        let mut env = rig(RigConfig {
            time_limit: 1000,
            ..cfg
        });
        env.set_state(&[PI - 0.05, 0.0]).unwrap();
        let mut crossings = vec![];
        let mut last = env.state()[1];
        for k in 0..900 {
            env.step(&[0.0], &[]).unwrap();
            let w = env.state()[1];
            if last < 0.0 && w >= 0.0 {
                crossings.push(k as f64 * dt);
            }
            last = w;
        }
        let periods = crossings.len() - 1;
        let got = (crossings[periods] - crossings[0]) / periods as f64;
        assert!(
            (got / want - 1.0).abs() < 0.03,
            "clog {clog}: period {got} vs {want}"
        );
    }
    let base = RigConfig::default();
    let clogged = RigConfig {
        end_mass: 0.08,
        ..base.clone()
    };
    assert!(clogged.axis_inertia() > base.axis_inertia() * 1.8);
}

#[test]
fn an_impact_comes_through_the_adversary_motor_and_its_limit() {
    let mut env = rig(bare());
    env.set_state(&[PI, 0.0]).unwrap();
    env.set_external_force(&[0.1]).unwrap();
    let s = env.step(&[0.0], &[]).unwrap();
    let per_unit = RigConfig::default().max_motor_torque() / 2.0;
    assert!((s.applied_adversary[0] - 0.1 / per_unit).abs() < 1e-9);
    env.set_external_force(&[50.0]).unwrap();
    let s = env.step(&[0.0], &[]).unwrap();
    assert_eq!(
        s.applied_adversary[0], 2.0,
        "the motor's limit bounds an impact"
    );
    // The adversary's own action is bounded by D.
    env.set_external_force(&[0.0]).unwrap();
    env.set_difficulty(0.2).unwrap();
    let s = env.step(&[0.0], &[5.0]).unwrap();
    assert!((s.applied_adversary[0] - 0.4).abs() < 1e-12);
}

#[test]
fn the_thermal_budget_calls_for_a_cool_down_at_reset() {
    let cfg = RigConfig {
        thermal_limit_s: 10.0,
        thermal_current_ma: 3000.0,
        cooldown_s: 120.0,
        latency_steps: 0,
        time_limit: 250,
        ..Default::default()
    };
    let mut env = rig(cfg);
    // 250 steps at full current = 8.3 s: within the 10 s budget.
    env.reset(Some(0)).unwrap();
    for _ in 0..250 {
        env.step(&[2.0], &[]).unwrap();
    }
    let heat = env.state()[2];
    assert!((heat - 250.0 / 30.0 / 10.0).abs() < 1e-9, "{heat}");
    env.reset(Some(1)).unwrap();
    assert_eq!(env.thermal().pause_s, 0.0);
    assert_eq!(env.thermal().message(env.config()), None);
    for _ in 0..250 {
        env.step(&[2.0], &[]).unwrap();
    }
    assert!(env.state()[2] >= 1.0);
    env.reset(Some(2)).unwrap();
    let t = env.thermal();
    assert_eq!((t.pause_s, t.pauses), (120.0, 1));
    let msg = t.message(env.config()).unwrap();
    assert!(msg.contains("rest 120 s") && !msg.contains('\n'), "{msg}");
    assert_eq!(env.state()[2], 0.0, "the cool-down refills the budget");
    // Half the current heats a quarter as fast.
    for _ in 0..250 {
        env.step(&[1.0], &[]).unwrap();
    }
    assert!((env.state()[2] - 250.0 / 30.0 / 10.0 / 4.0).abs() < 1e-9);
    // Off: no budget.
    let mut env = rig(RigConfig {
        thermal_limit_s: 0.0,
        ..Default::default()
    });
    env.set_state(&[PI, 0.0, 5.0]).unwrap();
    env.reset(None).unwrap();
    assert_eq!(env.thermal().pauses, 0);
}

#[test]
fn a_params_file_is_read_first_and_flags_override_it() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("cal.toml");
    std::fs::write(&file, "torque_constant = 0.04\nmotor_friction = 0.01\n").unwrap();
    let mut p = EnvParams::new();
    p.set("params_file", file.to_str().unwrap());
    p.set("motor_friction", 0.02);
    let cfg = RigConfig::from_params(&p).unwrap();
    assert_eq!((cfg.torque_constant, cfg.motor_friction), (0.04, 0.02));
    // What a run records holds the values, not the path.
    let resolved = world::resolve("rig-v0", &p).unwrap();
    assert_eq!(
        resolved.get("torque_constant"),
        Some(&toml::Value::Float(0.04))
    );
    assert_eq!(
        resolved.get("params_file"),
        Some(&toml::Value::String(String::new()))
    );
    std::fs::write(&file, "torque_constnt = 0.04\n").unwrap();
    let err = RigConfig::from_params(&p).unwrap_err().to_string();
    assert!(err.contains("torque_constnt"), "{err}");
    p.set("params_file", "/nonexistent/cal.toml");
    let err = RigConfig::from_params(&p).unwrap_err().to_string();
    assert!(
        err.contains("params_file") && err.contains("/nonexistent"),
        "{err}"
    );
}

#[test]
fn calibration_recovers_known_parameters_from_a_noisy_log() {
    use ara3c::env::calibrate::{fit, log_csv, parse_log, synthetic_log};
    // A rig that differs from the defaults in everything the fit estimates.
    let truth = RigConfig {
        torque_constant: 0.026,
        rod_inertia: 6.4e-3,
        motor_damping: 9e-4,
        motor_friction: 5.5e-3,
        ..Default::default()
    };
    // Ten minutes at 30 Hz, quantised to 2000 counts, plus half a count of encoder jitter; read
    // back through the CSV so the file format is what is fitted.
    let rows = synthetic_log(&truth, 600.0, 0.5, 7).unwrap();
    let rows = parse_log(&log_csv(&rows)).unwrap();
    // The fit starts from the defaults: it holds only the mass, length, gear and rotor.
    let f = fit(&rows, &RigConfig::default()).unwrap();
    for (name, got, want) in [
        ("torque_constant", f.torque_constant, truth.torque_constant),
        ("rod_inertia", f.rod_inertia, truth.rod_inertia),
        ("motor_damping", f.motor_damping, truth.motor_damping),
        ("motor_friction", f.motor_friction, truth.motor_friction),
    ] {
        let err = (got / want - 1.0).abs();
        assert!(
            err < 0.05,
            "{name}: fitted {got:e}, true {want:e} ({:.1} % off); {f:?}",
            100.0 * err
        );
    }
    assert!(f.r_squared > 0.99, "{f:?}");
    // The defaults are not the truth: fitting them would have failed the 5 % check.
    let d = RigConfig::default();
    assert!((d.motor_damping / truth.motor_damping - 1.0).abs() > 0.05);
}

#[test]
fn calibration_refuses_a_log_it_cannot_fit() {
    use ara3c::env::calibrate::{fit, LogRow};
    let still: Vec<LogRow> = (0..300)
        .map(|k| LogRow {
            t: k as f64 / 30.0,
            theta: PI,
            current_protagonist_ma: 0.0,
            current_adversary_ma: 0.0,
        })
        .collect();
    let err = fit(&still, &RigConfig::default()).unwrap_err().to_string();
    assert!(err.contains("windows of motion"), "{err}");
    let mut gap = still.clone();
    gap[100].t += 1.0;
    let err = fit(&gap, &RigConfig::default()).unwrap_err().to_string();
    assert!(err.contains("evenly spaced"), "{err}");
}

// ---- The command line on the rig: train, eval, recover, sweep, calibrate, fine-tune. ----

use common::{ara3c, ok, stderr, stdout};

#[test]
fn train_eval_recover_and_sweep_the_clog_on_the_rig() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("rig");
    let r = run.to_str().unwrap();
    ok(&[
        "train",
        "--env",
        "rig-v0",
        "--episodes",
        "6",
        "--workers",
        "1",
        "--quiet",
        "--out",
        r,
    ]);
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(
        cfg.contains("env = \"rig-v0\"") && cfg.contains("encoder_counts = 2000"),
        "{cfg}"
    );
    let out = ok(&["eval", "--policy", r, "--episodes", "2", "--json"]);
    assert!(out.contains("mean"), "{out}");
    let rec = tmp.path().join("recover");
    ok(&[
        "recover",
        "--policy",
        r,
        "--episodes",
        "2",
        "--steps",
        "120",
        "--impact",
        "0.18@40:5",
        "--out",
        rec.to_str().unwrap(),
    ]);
    let csv = std::fs::read_to_string(rec.join("recover.csv")).unwrap();
    assert_eq!(csv.lines().count(), 121, "{csv}");
    let sw = tmp.path().join("sweep");
    ok(&[
        "sweep",
        "--policy",
        r,
        "--param",
        "end_mass=0.02:0.08:4",
        "--episodes",
        "2",
        "--quiet",
        "--out",
        sw.to_str().unwrap(),
    ]);
    let points: Vec<String> = std::fs::read_dir(&sw)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(points.iter().any(|f| f.ends_with(".csv")), "{points:?}");
    // A pendulum-only parameter is refused on the rig in one line.
    let o = ara3c(&["train", "--env", "rig-v0", "--m", "2", "--print-config"]);
    assert!(
        !o.status.success() && stderr(&o).contains("`m`") && stderr(&o).lines().count() == 1,
        "{}",
        stderr(&o)
    );
}

#[test]
fn calibrate_writes_a_file_the_rig_loads() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log.csv");
    let params = tmp.path().join("cal.toml");
    ok(&[
        "rig",
        "log",
        "--out",
        log.to_str().unwrap(),
        "--seconds",
        "300",
        "--noise-counts",
        "0.5",
        "--torque-constant",
        "0.026",
    ]);
    ok(&[
        "rig",
        "calibrate",
        "--log",
        log.to_str().unwrap(),
        "--out",
        params.to_str().unwrap(),
    ]);
    let printed = ok(&[
        "train",
        "--env",
        "rig-v0",
        "--params-file",
        params.to_str().unwrap(),
        "--print-config",
    ]);
    let cfg: toml::Table = toml::from_str(&printed).unwrap();
    let k = cfg["physics"]["torque_constant"].as_float().unwrap();
    assert!((k / 0.026 - 1.0).abs() < 0.05, "fitted torque constant {k}");
    let o = ara3c(&["rig", "calibrate", "--log", "/nonexistent.csv"]);
    assert!(
        !o.status.success() && stderr(&o).contains("/nonexistent.csv"),
        "{}",
        stderr(&o)
    );
}

fn read_checkpoint(run: &std::path::Path) -> ara3c::algo::TrainState {
    use ara3c::run::policy;
    let cfg = ara3c::run::read_run_config(run).unwrap();
    let spec = world::spec(&cfg.env, &cfg.physics).unwrap();
    policy::load_checkpoint(
        &run.join(policy::CHECKPOINT_FILE),
        &cfg,
        ara3c::algo::initial_state(&cfg, &spec),
    )
    .unwrap()
}

#[test]
fn init_from_fine_tunes_a_simulation_run_on_the_rig_with_the_original_settings() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = tmp.path().join("sim");
    let s = sim.to_str().unwrap();
    ok(&[
        "train",
        "--preset",
        "paper",
        "--episodes",
        "8",
        "--workers",
        "1",
        "--quiet",
        "--out",
        s,
    ]);
    // The simulation policy plays on the rig model as it is (another environment's defaults).
    let out = ok(&[
        "eval",
        "--policy",
        s,
        "--env",
        "rig-v0",
        "--episodes",
        "2",
        "--json",
    ]);
    assert!(out.contains("rig-v0"), "{out}");
    let rig_run = tmp.path().join("rig");
    let r = rig_run.to_str().unwrap();
    // Defaults printed: the rig fine-tuning settings over the origin's networks.
    let printed = ok(&["train", "--init-from", s, "--print-config"]);
    let cfg = ara3c::config::TrainConfig::from_toml_str(&printed).unwrap();
    assert_eq!(
        (cfg.env.as_str(), cfg.episodes, cfg.gamma, cfg.difficulty),
        ("rig-v0", 300, 0.6, 0.2)
    );
    assert_eq!((cfg.adversary_start, cfg.freeze_adversary), (100, true));
    assert_eq!(
        cfg.physics.get("time_limit"),
        Some(&toml::Value::Integer(250))
    );
    assert!(cfg.init_from.ends_with("sim"), "{}", cfg.init_from);
    // `ara3c finetune RUN` says the same.
    assert_eq!(ok(&["finetune", s, "--print-config"]), printed);
    // On a rig (one rod: one worker) a run trained with two workers is fine-tuned with one,
    // unless two are asked for (then refused, as before).
    let two = tmp.path().join("two");
    let t = two.to_str().unwrap();
    ok(&[
        "train",
        "--preset",
        "paper",
        "--episodes",
        "4",
        "--workers",
        "2",
        "--quiet",
        "--out",
        t,
    ]);
    let config_of = |args: &[&str]| ara3c::config::TrainConfig::from_toml_str(&ok(args)).unwrap();
    assert_eq!(config_of(&["finetune", t, "--print-config"]).workers, 2);
    let rig = "rig://ws://127.0.0.1:9";
    assert_eq!(
        config_of(&["finetune", t, "--env", rig, "--print-config"]).workers,
        1
    );
    let o = ara3c(&[
        "finetune",
        t,
        "--env",
        rig,
        "--workers",
        "2",
        "--print-config",
    ]);
    assert!(!o.status.success(), "{}", stdout(&o));
    // Run 3 episodes of it.
    let o = ara3c(&[
        "train",
        "--init-from",
        s,
        "--episodes",
        "3",
        "--workers",
        "1",
        "--out",
        r,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("fine-tuning the agents of"),
        "{}",
        stderr(&o)
    );
    let origin: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rig_run.join("origin.json")).unwrap())
            .unwrap();
    assert_eq!(origin["env"], "pendulum-v0");
    assert_eq!(origin["episodes"], 8);
    assert_eq!(
        origin["agents"],
        serde_json::json!(["protagonist", "adversary"])
    );
    // The adversary is the origin's, untouched; the protagonist started there and learned.
    let (before, after) = (read_checkpoint(&sim), read_checkpoint(&rig_run));
    let params =
        |st: &ara3c::algo::TrainState, name: &str| st.agent(name).unwrap().global.params.clone();
    assert_eq!(params(&before, "adversary"), params(&after, "adversary"));
    let (p0, p1) = (
        params(&before, "protagonist"),
        params(&after, "protagonist"),
    );
    assert_ne!(p0, p1, "the protagonist did not learn");
    let moved = p0
        .actor
        .iter()
        .zip(&p1.actor)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(
        moved < 0.05,
        "the protagonist did not start from the origin (moved {moved})"
    );
    // The weights the fine-tuning starts from are exactly the origin's.
    let cfg = ara3c::run::read_run_config(&rig_run).unwrap();
    let spec = world::spec(&cfg.env, &cfg.physics).unwrap();
    let (start, _) = ara3c::run::finetune::initial_state(&cfg, &spec).unwrap();
    assert_eq!(params(&start, "protagonist"), p0);
    assert_eq!(params(&start, "adversary"), params(&before, "adversary"));
}

#[test]
fn init_from_refuses_mismatched_shapes_in_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    let pm = tmp.path().join("pm");
    let p = pm.to_str().unwrap();
    ok(&[
        "train",
        "--env",
        "point-mass",
        "--episodes",
        "2",
        "--workers",
        "1",
        "--quiet",
        "--out",
        p,
    ]);
    let out = tmp.path().join("ft");
    let o = ara3c(&[
        "train",
        "--init-from",
        p,
        "--episodes",
        "2",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(
        !o.status.success() && err.contains("observation size is 4") && err.lines().count() == 1,
        "{err}"
    );
    let sim = tmp.path().join("sim");
    ok(&[
        "train",
        "--env",
        "pendulum-v0",
        "--episodes",
        "2",
        "--workers",
        "1",
        "--quiet",
        "--out",
        sim.to_str().unwrap(),
    ]);
    let o = ara3c(&[
        "train",
        "--init-from",
        sim.to_str().unwrap(),
        "--actor-hidden",
        "64",
        "--episodes",
        "2",
        "--quiet",
        "--out",
        tmp.path().join("ft2").to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(
        !o.status.success() && err.contains("networks") && err.lines().count() == 1,
        "{err}"
    );
    let o = ara3c(&["train", "--init-from", "/nonexistent/run", "--print-config"]);
    assert!(
        !o.status.success() && stderr(&o).contains("/nonexistent/run"),
        "{}",
        stderr(&o)
    );
}

/// `reproduce --rig` at a tiny size: the report's structure, the figure, and the cache (a
/// rerun recomputes nothing; other evaluation settings recompute the returns, not the runs; a
/// retrained simulation run gets its fine-tuning redone from the new checkpoint).
#[test]
fn the_rig_stage_reports_every_method_and_reuses_what_it_finished() {
    use ara3c::experiments::reproduce::{rig_stage, RigSettings, RIG_METHODS};
    use std::sync::atomic::AtomicBool;
    let dir = tempfile::tempdir().unwrap();
    let mut s = RigSettings::new(dir.path().to_path_buf(), 2);
    s.sim_episodes = 3;
    s.rig_episodes = 2;
    s.eval_episodes = 2;
    s.impact_episodes = 2;
    s.impact_steps = 40;
    s.quiet = true;
    let stop = AtomicBool::new(false);
    let path = rig_stage(&s, &stop).unwrap();
    let report = std::fs::read_to_string(&path).unwrap();
    for section in [
        "## Transfer",
        "twin zero-shot (rosbridge)",
        "drop (zero-shot − pendulum-v0)",
        "## Figure 5 on the rig",
        "## Figure 7 on the rig",
        "![transfer, clog, impact](rig-transfer.png)",
    ] {
        assert!(report.contains(section), "{section} missing:\n{report}");
    }
    assert_eq!(RIG_METHODS.len(), 3);
    for m in RIG_METHODS {
        // A summary row, two per-seed rows, a differences row, two clog rows, two impact rows.
        let rows = report
            .lines()
            .filter(|l| l.starts_with(&format!("| {} |", m.name)))
            .count();
        assert_eq!(rows, 8, "{}:\n{report}", m.name);
    }
    assert!(report.contains("[95% CI"), "two seeds give intervals");
    let png = std::fs::read(dir.path().join("rig-transfer.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let measured = dir.path().join("measured");
    let files = || -> Vec<(String, std::time::SystemTime)> {
        let mut v: Vec<_> = std::fs::read_dir(&measured)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                let t = e.metadata().unwrap().modified().unwrap();
                (e.file_name().to_string_lossy().into_owned(), t)
            })
            .collect();
        v.sort();
        v
    };
    // Per method and seed: 4 returns, the twin, 8 clogs, 2 impacts.
    let first = files();
    assert_eq!(first.len(), 3 * 2 * 15, "{first:?}");
    let summary = |run: &str| {
        std::fs::metadata(dir.path().join("runs").join(run).join("summary.json"))
            .unwrap()
            .modified()
            .unwrap()
    };
    let ft_time = summary("ft-ar-a3c-seed1");
    let strip = |r: &str| {
        r.lines()
            .map(|l| l.split(" This report took").next().unwrap().to_string())
            .collect::<Vec<_>>()
    };

    std::thread::sleep(std::time::Duration::from_millis(20));
    let again = std::fs::read_to_string(rig_stage(&s, &stop).unwrap()).unwrap();
    assert_eq!(files(), first, "a rerun recomputes nothing");
    assert_eq!(strip(&again), strip(&report));
    assert_eq!(summary("ft-ar-a3c-seed1"), ft_time, "nor retrains");

    // Other evaluation episodes: the returns are measured again, the runs are kept.
    s.eval_episodes = 3;
    rig_stage(&s, &stop).unwrap();
    let now = files();
    let changed = |name: &str| {
        let t = |v: &[(String, std::time::SystemTime)]| v.iter().find(|f| f.0 == name).unwrap().1;
        t(&now) != t(&first)
    };
    assert!(changed("a3c-seed0-sim.json") && changed("robust-seed1-fine-tuned-clog80g.json"));
    assert!(
        !changed("a3c-seed0-fine-tuned-impact.json"),
        "impacts do not depend on it"
    );
    assert_eq!(summary("ft-ar-a3c-seed1"), ft_time);

    // A simulation run retrained: its fine-tuning starts again from the new checkpoint.
    let sim = dir.path().join("runs/sim-ar-a3c-seed1");
    std::fs::remove_dir_all(&sim).unwrap();
    rig_stage(&s, &stop).unwrap();
    let origin: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("runs/ft-ar-a3c-seed1/origin.json")).unwrap(),
    )
    .unwrap();
    let ckpt = std::fs::read(sim.join("checkpoint.safetensors")).unwrap();
    assert_eq!(
        origin["checkpoint_sha256"].as_str().unwrap(),
        ara3c::run::policy::sha256_hex(&ckpt)
    );
}
