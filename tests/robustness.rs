//! The robustness card and the robustness study end to end on tiny trained runs: the documented
//! categories with finite numbers, the JSON's shape, common start states for every policy,
//! refusals, and the study's report in its quick form.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn ara3c(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(args)
        .output()
        .expect("run ara3c")
}

fn ok(args: &[&str]) -> String {
    let o = ara3c(args);
    assert!(
        o.status.success(),
        "ara3c {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn fails(args: &[&str]) -> String {
    let o = ara3c(args);
    assert!(!o.status.success(), "ara3c {args:?} should have failed");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Two tiny runs (A3C and AR-A3C, seed 0), trained once for the tests of this file.
fn runs() -> (&'static Path, &'static Path, &'static Path) {
    static RUNS: OnceLock<(tempfile::TempDir, PathBuf, PathBuf)> = OnceLock::new();
    let r = RUNS.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let (a, r) = (tmp.path().join("a3c"), tmp.path().join("ar"));
        for (dir, algo) in [(&a, "a3c"), (&r, "ar-a3c")] {
            ok(&[
                "train",
                "--algo",
                algo,
                "--episodes",
                "100",
                "--quiet",
                "--out",
                s(dir),
            ]);
        }
        (tmp, a, r)
    });
    (r.0.path(), &r.1, &r.2)
}

fn card(policies: &str, out: &Path, attack: &str) -> serde_json::Value {
    let text = ok(&[
        "robustness",
        "--policy",
        policies,
        "--out",
        s(out),
        "--episodes",
        "2",
        "--attack-episodes",
        attack,
        "--json",
    ]);
    serde_json::from_str(&text).unwrap()
}

#[test]
fn the_card_has_the_documented_categories_with_finite_numbers() {
    let (tmp, a, r) = runs();
    let out = tmp.join("card-two");
    let c = card(&format!("{},{}", s(a), s(r)), &out, "20");
    assert_eq!(c["card_version"], 4);
    assert_eq!(c["env"], "pendulum-v1");
    let battery = c["battery"].as_array().unwrap();
    assert_eq!(battery.len(), 64);
    let policies = c["policies"].as_array().unwrap();
    assert_eq!(policies.len(), 2);
    let finite = |v: &serde_json::Value| v.as_f64().is_some_and(f64::is_finite);
    for (p, method) in policies.iter().zip(["a3c", "ar-a3c"]) {
        assert_eq!(p["method"], method);
        let cats: Vec<&str> = p["categories"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["category"].as_str().unwrap())
            .collect();
        assert_eq!(
            cats,
            ["parameter-shifts", "disturbances", "sensing-actuation"]
        );
        for cat in p["categories"].as_array().unwrap() {
            for k in ["mean", "p10", "worst"] {
                assert!(finite(&cat[k]), "{k} of {cat}");
            }
            assert!(cat["worst"].as_f64() <= cat["mean"].as_f64());
            assert!(!cat["groups"].as_array().unwrap().is_empty());
        }
        for k in ["score", "worst"] {
            assert!(finite(&p[k]), "{k}");
        }
        assert!(finite(&p["clean"]["mean"]));
        assert!(finite(&p["exploitability"]["drop"]));
        // The planned attacker plays the same start states as the clean line, and its pushes
        // cost the policy return (a sign error would make them help).
        let planned = &p["planned_exploitability"];
        assert_eq!(planned["clean"], p["clean"]["mean"]);
        assert!(planned["drop"].as_f64().unwrap() > 10.0, "{planned}");
        assert_eq!(p["conditions"].as_array().unwrap().len(), 64);
        assert!(p["conditions"].as_array().unwrap().iter().all(finite));
        // The worst gap is the largest shortfall against the oracle, nominal world included.
        let oracle = &c["oracle"];
        let gaps: Vec<f64> = std::iter::once(
            oracle["clean"].as_f64().unwrap() - p["clean"]["mean"].as_f64().unwrap(),
        )
        .chain(
            oracle["conditions"]
                .as_array()
                .unwrap()
                .iter()
                .zip(p["conditions"].as_array().unwrap())
                .map(|(o, r)| o.as_f64().unwrap() - r.as_f64().unwrap()),
        )
        .collect();
        let largest = gaps.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!((p["worst_gap"].as_f64().unwrap() - largest).abs() < 1e-9);
        assert!(p["worst_gap_at"].as_str().unwrap().contains(": "));
    }
    // The oracle knows the physics: nominally it swings up (tiny trained runs here do not),
    // and twice the gravity defeats it too.
    let oracle = &c["oracle"];
    assert!(oracle["clean"].as_f64().unwrap() > -400.0, "{oracle}");
    let at = |group: &str, label: &str| {
        let i = battery
            .iter()
            .position(|b| b["group"] == group && b["label"] == label)
            .unwrap_or_else(|| panic!("{group} {label}"));
        oracle["conditions"][i].as_f64().unwrap()
    };
    assert!(at("gravity", "×2.00") < -800.0);
    // The controller that plans for the worst push loses little to it: it is the reference of
    // what robustness to the planned attacker is possible.
    let game = &oracle["game"];
    assert_eq!(game["difficulty"], 0.2);
    assert!(game["clean"].as_f64().unwrap() > -200.0, "{game}");
    assert!(game["drop"].as_f64().unwrap() < 60.0, "{game}");
    assert!(out.join("oracle.json").exists());
    // Methods grouped by algo, compared against the first, paired by seed (one pair: no CI).
    assert_eq!(c["methods"].as_array().unwrap().len(), 2);
    let cmp = c["comparisons"].as_array().unwrap();
    assert!(cmp.iter().any(|x| x["method"] == "ar-a3c"
        && x["baseline"] == "a3c"
        && x["metric"] == "exploitability"
        && x["higher_is_better"] == false));
    assert!(cmp
        .iter()
        .any(|x| x["metric"] == "planned exploitability" && x["higher_is_better"] == false));
    for f in ["card.json", "card.md", "card.png", "conditions.csv"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let md = std::fs::read_to_string(out.join("card.md")).unwrap();
    for needle in [
        "parameter shifts",
        "actuator gain",
        "Paired differences",
        "Planned attack at D = 0.2",
    ] {
        assert!(md.contains(needle), "{needle}");
    }
}

#[test]
fn every_policy_plays_the_same_start_states() {
    let (tmp, a, r) = runs();
    // The same policy under two labels: every difference is exactly zero.
    let c = card(
        &format!("first={},second={}", s(a), s(a)),
        &tmp.join("card-same"),
        "20",
    );
    let p = c["policies"].as_array().unwrap();
    assert_eq!(p[0]["conditions"], p[1]["conditions"]);
    assert_eq!(
        p[0]["exploitability"]["drop"],
        p[1]["exploitability"]["drop"]
    );
    assert_eq!(
        p[0]["planned_exploitability"],
        p[1]["planned_exploitability"]
    );
    for x in c["comparisons"].as_array().unwrap() {
        if x["metric"] != "wall seconds" {
            assert_eq!(x["difference"]["diff"], 0.0, "{x}");
        }
    }
    // A policy's card does not depend on the others on it (nor on their order).
    let alone = card(s(a), &tmp.join("card-alone"), "0");
    let mixed = card(&format!("{},{}", s(r), s(a)), &tmp.join("card-mixed"), "0");
    assert_eq!(
        alone["policies"][0]["conditions"],
        mixed["policies"][1]["conditions"]
    );
    assert_eq!(alone["policies"][0]["score"], mixed["policies"][1]["score"]);
    assert!(alone["policies"][0]["exploitability"].is_null());
}

#[test]
fn the_card_refuses_what_it_has_no_battery_for() {
    let (tmp, a, _) = runs();
    let pm = tmp.join("point-mass");
    ok(&[
        "train",
        "--env",
        "point-mass",
        "--episodes",
        "4",
        "--quiet",
        "--out",
        s(&pm),
    ]);
    let v0 = tmp.join("v0");
    ok(&[
        "train",
        "--env",
        "pendulum-v0",
        "--algo",
        "a3c",
        "--episodes",
        "4",
        "--quiet",
        "--out",
        s(&v0),
    ]);
    let out = tmp.join("refused");
    let e = fails(&["robustness", "--policy", s(&pm), "--out", s(&out)]);
    assert!(e.contains("no battery for point-mass"), "{e}");
    assert_eq!(e.trim().lines().count(), 1, "{e}");
    let e = fails(&[
        "robustness",
        "--policy",
        &format!("{},{}", s(a), s(&v0)),
        "--out",
        s(&out),
    ]);
    assert!(e.contains("compares policies of one environment"), "{e}");
    let e = fails(&[
        "robustness",
        "--policy",
        s(&tmp.join("nothing")),
        "--out",
        s(&out),
    ]);
    assert!(e.contains("not a run directory"), "{e}");
    let e = fails(&[
        "robustness",
        "--policy",
        s(a),
        "--episodes",
        "0",
        "--out",
        s(&out),
    ]);
    assert!(e.contains("--episodes"), "{e}");
    // A baseline that labels no policy would drop its comparisons without a word.
    let e = fails(&[
        "robustness",
        "--policy",
        s(a),
        "--baseline",
        "nope",
        "--out",
        s(&out),
    ]);
    assert!(
        e.contains("--baseline nope") && e.contains("the labels: a3c"),
        "{e}"
    );
    assert_eq!(e.trim().lines().count(), 1, "{e}");
}

#[test]
fn the_quick_study_writes_the_report_and_reuses_finished_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("study");
    let args = [
        "reproduce",
        "--study",
        "robustness",
        "--quick",
        "--seeds",
        "2",
        "--episodes",
        "60",
        "--out",
        s(&out),
        "--quiet",
    ];
    ok(&args);
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    for needle in [
        "# Robustness study",
        "| method | seeds | clean return | card score | worst case (gap) | worst return | exploitability | planned exploitability | wall s |",
        "| a3c | 2 |",
        "| ar-a3c | 2 |",
        "| ar-a3c-linear | 2 |",
        "## Against a3c (paired by seed)",
        "## Against dr (paired by seed)",
        "| dr | 2 |",
        "| pr-mdp | 2 |",
        "![robustness card](card.png)",
    ] {
        assert!(report.contains(needle), "{needle} missing from\n{report}");
    }
    // Two seeds: every method against A3C has an interval.
    let against_a3c = report.split("## Against a3c").nth(1).unwrap();
    let row = against_a3c
        .lines()
        .find(|l| l.starts_with("| ar-a3c-linear |"))
        .unwrap();
    assert!(row.contains('[') && row.contains(']'), "{row}");
    for f in [
        "card.png",
        "card.json",
        "runs/ar-a3c-linear-seed1/policy.safetensors",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    // Equal environment steps: 60 episodes × 200 steps for every method.
    assert!(
        report.contains("a3c 12000, ar-a3c 12000, ar-a3c-linear 12000, dr 12000"),
        "{report}"
    );
    // Run again: runs and cards are reused, so the report is the same.
    let cards: Vec<PathBuf> = std::fs::read_dir(out.join("policies"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    // One card per method and seed.
    assert_eq!(
        cards.len(),
        2 * ara3c::experiments::reproduce::study::METHODS.len()
    );
    let stamp = |p: &PathBuf| std::fs::metadata(p).and_then(|m| m.modified()).unwrap();
    let before: Vec<_> = cards.iter().map(stamp).collect();
    ok(&args);
    assert_eq!(
        std::fs::read_to_string(out.join("REPORT.md")).unwrap(),
        report
    );
    assert_eq!(before, cards.iter().map(stamp).collect::<Vec<_>>());
}
