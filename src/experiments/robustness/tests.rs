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
        assert!(b
            .groups
            .iter()
            .any(|g| g.name == c.group && g.category == c.category));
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
        e.contains("no battery for point-mass")
            && e.contains("pendulum-v1")
            && e.contains("hover-3d")
            && !e.contains('\n'),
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
        direction: vec![1.0],
    };
    assert_eq!(impulse_of(&imp, 3, 7), impulse_of(&imp, 3, 7));
    let starts: Vec<usize> = (0..50).map(|i| impulse_of(&imp, 3, i).start).collect();
    assert!(starts.iter().all(|s| (50..150).contains(s)));
    assert!(starts.iter().any(|&s| s != starts[0]));
    let signs: Vec<f64> = (0..50)
        .map(|i| impulse_of(&imp, 3, i).force.as_slice()[0])
        .collect();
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

#[test]
fn the_pendulum_battery_from_its_profile_is_card_v4s() {
    // SHA-256 of the pendulum's battery (its conditions as JSON) as card v4 wrote it before
    // batteries came from task profiles; the profile adds only the impulses' direction, [1].
    use sha2::{Digest, Sha256};
    for env in ["pendulum-v1", "pendulum-v0"] {
        let b = battery(env).unwrap();
        let json = serde_json::to_string(&b.conditions).unwrap();
        let json = json.replace(",\"direction\":[1.0]", "");
        let hex: String = Sha256::digest(json.as_bytes())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(
            hex, "24d89386160ee6ad16e2889fe052b3d389780e4ae73658fa6b49ffee86321629",
            "{env}"
        );
    }
}

#[test]
fn a_task_with_a_card_profile_has_a_battery() {
    let b = battery("hover-3d").unwrap();
    let names: Vec<&str> = b.groups.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "mass",
            "gravity",
            "drag",
            "joint",
            "random torque",
            "inverse force",
            "impulse",
            "observation noise",
            "observation delay",
            "action delay",
            "actuator gain"
        ]
    );
    let joint = b.conditions.iter().find(|c| c.group == "joint").unwrap();
    assert!(
        joint.label.starts_with("m×") && joint.label.contains(" g×") && joint.label.contains(" c×"),
        "{}",
        joint.label
    );
    let imp = b.conditions.iter().find_map(|c| c.impulse.clone()).unwrap();
    assert_eq!(
        (imp.torque, imp.direction.clone()),
        (8.0, vec![1.0, 0.0, 0.0])
    );
    // Every world builds, the 3-D impulse included.
    for c in &b.conditions {
        let mut p = c.perturb.clone();
        if let Some(imp) = &c.impulse {
            p.impact = Some(impulse_of(imp, 0, 0));
        }
        world::make("hover-3d", &c.physics, &p, c.difficulty).unwrap();
    }
}
