//! The battery's shape, the refusals and the draws the card's common random numbers rest on.

use super::play::impulse_of;
use super::*;
use crate::world;

#[test]
fn the_pendulum_battery_is_the_documented_one() {
    let b = battery("pendulum-v1").unwrap();
    let count = |g: &str| b.conditions.iter().filter(|c| c.group == g).count();
    for (g, n) in [
        ("mass", 6),
        ("length", 6),
        ("gravity", 6),
        ("damping", 6),
        ("friction", 6),
        ("joint", JOINT_POINTS),
        ("random torque", 3),
        ("inverse force", 3),
        ("impulse", 2),
        ("observation noise", 3),
        ("observation delay", 2),
        ("action delay", 2),
        ("actuator gain", 3),
    ] {
        assert_eq!(count(g), n, "{g}");
    }
    assert_eq!(b.conditions.len(), 64);
    // Every group is in the figure's table, in its category.
    for c in &b.conditions {
        assert!(GROUPS
            .iter()
            .any(|&(g, cat, _, _)| g == c.group && cat == c.category));
    }
    let f = scale_factors();
    assert!((f[0] - 0.5).abs() < 1e-12 && (f[5] - 2.0).abs() < 1e-12);
    let top_damping = b.conditions.iter().rfind(|c| c.group == "damping").unwrap();
    assert!((top_damping.x - 0.3).abs() < 1e-12);
    // The same battery every time (the joint grid's seed is fixed), and every world builds.
    assert_eq!(battery("pendulum-v1").unwrap().conditions, b.conditions);
    for c in &b.conditions {
        let mut p = c.perturb.clone();
        if let Some(imp) = &c.impulse {
            p.impact = Some(impulse_of(imp, 0, 0));
        }
        world::make("pendulum-v1", &c.physics, &p, c.difficulty).unwrap();
    }
}

#[test]
fn other_environments_are_refused_in_one_line() {
    let e = battery("point-mass").unwrap_err().to_string();
    assert!(
        e.contains("no battery for point-mass") && !e.contains('\n'),
        "{e}"
    );
    assert!(battery("nope")
        .unwrap_err()
        .to_string()
        .contains("unknown environment"));
}

#[test]
fn impulses_depend_on_seed_and_episode_only() {
    let imp = Impulse {
        torque: 4.0,
        steps: 5,
        earliest: 50,
        latest: 150,
    };
    assert_eq!(impulse_of(&imp, 3, 7), impulse_of(&imp, 3, 7));
    let starts: Vec<usize> = (0..50).map(|i| impulse_of(&imp, 3, i).start).collect();
    assert!(starts.iter().all(|s| (50..150).contains(s)));
    assert!(starts.iter().any(|&s| s != starts[0]));
    let signs: Vec<f64> = (0..50).map(|i| impulse_of(&imp, 3, i).torque).collect();
    assert!(signs.contains(&4.0) && signs.contains(&-4.0));
}

#[test]
fn policy_specs_take_an_optional_label() {
    assert_eq!(
        PolicySpec::parse("dr=runs/dr-seed0"),
        PolicySpec {
            label: Some("dr".into()),
            run: "runs/dr-seed0".into()
        }
    );
    assert_eq!(PolicySpec::parse("runs/x=1").label, None);
    assert_eq!(PolicySpec::parse("runs/a").label, None);
}
