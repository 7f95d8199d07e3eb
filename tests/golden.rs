//! The environments reproduce Gymnasium's `Pendulum-v1` and gym's 2017 `Pendulum-v0` step for step
//! (golden data recorded from those implementations, in `../shared/golden/`).

use ara3c::env::golden::{self, Case};
use std::path::Path;

fn cases(file: &str) -> Vec<Case> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/golden")
        .join(file);
    golden::read_cases(&path).expect("golden data at ../shared/golden")
}

fn check_file(file: &str) {
    let cases = cases(file);
    assert!(cases.len() >= 5, "{file}: expected several cases");
    for case in &cases {
        let replayed = golden::replay(case).unwrap();
        let e = golden::compare(case, &replayed).unwrap();
        assert!(e.within_tolerance(), "{file} case {}: {e:?}", case.name);
    }
}

#[test]
fn pendulum_v1_matches_gymnasium() {
    check_file("pendulum-v1.jsonl");
}

#[test]
fn pendulum_v0_matches_gym_2017() {
    check_file("pendulum-v0.jsonl");
}

#[test]
fn pendulum_v0_states_are_bit_exact() {
    for case in cases("pendulum-v0.jsonl") {
        let replayed = golden::replay(&case).unwrap();
        assert_eq!(replayed.states, case.states, "case {}", case.name);
        assert_eq!(replayed.rewards, case.rewards, "case {}", case.name);
    }
}

#[test]
fn v1_observations_and_states_are_bit_exact() {
    for case in cases("pendulum-v1.jsonl") {
        let replayed = golden::replay(&case).unwrap();
        assert_eq!(replayed.states, case.states, "case {}", case.name);
        assert_eq!(replayed.obs, case.obs, "case {}", case.name);
    }
}

/// The two versions differ only in integration order; the golden data must tell them apart, or
/// the tests above would not prove which one we implement.
#[test]
fn swapping_versions_breaks_the_match() {
    for (file, other) in [("pendulum-v1.jsonl", "v0"), ("pendulum-v0.jsonl", "v1")] {
        let mut any_differs = false;
        for case in cases(file) {
            let swapped = Case {
                version: other.to_string(),
                ..case.clone()
            };
            let replayed = golden::replay(&swapped).unwrap();
            any_differs |= !golden::compare(&case, &replayed)
                .unwrap()
                .within_tolerance();
        }
        assert!(any_differs, "{file}: running it as {other} still matched");
    }
}

#[test]
fn corrupted_expectations_are_detected() {
    let mut case = cases("pendulum-v1.jsonl").remove(0);
    let replayed = golden::replay(&case).unwrap();
    case.states[17][1] += 1e-8;
    let e = golden::compare(&case, &replayed).unwrap();
    assert!(!e.within_tolerance());
    assert!((e.states - 1e-8).abs() < 1e-12);
}
