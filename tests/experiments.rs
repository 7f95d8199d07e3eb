//! The robustness commands end to end on small trained runs: attack, sweep, recover, plot, and
//! the one-command reproduction in its quick form.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Two small runs (A3C and AR-A3C), trained once for all tests of this file.
fn runs() -> (&'static Path, &'static Path) {
    static RUNS: OnceLock<(tempfile::TempDir, PathBuf, PathBuf)> = OnceLock::new();
    let r = RUNS.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let (a, r) = (tmp.path().join("a3c"), tmp.path().join("ar"));
        ok(&[
            "train",
            "--algo",
            "a3c",
            "--episodes",
            "300",
            "--quiet",
            "--out",
            a.to_str().unwrap(),
        ]);
        ok(&[
            "train",
            "--episodes",
            "300",
            "--quiet",
            "--out",
            r.to_str().unwrap(),
        ]);
        (tmp, a, r)
    });
    (&r.1, &r.2)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn attack_reports_clean_own_and_best_response() {
    let (_, ar) = runs();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("attack");
    let text = ok(&[
        "attack",
        "--policy",
        s(ar),
        "--episodes",
        "200",
        "--eval-episodes",
        "5",
        "--out",
        s(&out),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for k in ["clean", "own_adversary", "best_response", "planned"] {
        assert_eq!(v[k]["n"], 5, "{k}: {text}");
    }
    // The planned attacker's pushes cost the protagonist return.
    assert!(
        v["planned"]["mean"].as_f64().unwrap() < v["clean"]["mean"].as_f64().unwrap() - 10.0,
        "{text}"
    );
    assert_eq!(v["attacker_training"]["episodes_finished"], 200);
    // The attacker's run froze the protagonist: its policy is unchanged.
    let original = ara3c::run::policy::load_policy(ar).unwrap().protagonist;
    let attacked = ara3c::run::policy::load_policy(&out).unwrap().protagonist;
    assert_eq!(original.params, attacked.params);
    for f in [
        "progress.csv",
        "attack.json",
        "attack-curve.png",
        "attack-curve.csv",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
}

/// The attacker is one recipe, whatever trained the run: attacking a fine-tuned run (its
/// adversary frozen, held off at the start) that trained with a planned adversary and a linear
/// learning rate gives an attacker that learns from every episode at a constant rate. Before,
/// the attack of such a run was refused ("no agent would learn"), and a planned run's attacker
/// left a quarter of its episodes to the planned adversary (card v3).
#[test]
fn the_attacker_learns_from_every_episode_whatever_trained_the_run() {
    let (_, ar) = runs();
    let tmp = tempfile::tempdir().unwrap();
    let tuned = tmp.path().join("tuned");
    ok(&[
        "train",
        "--init-from",
        s(ar),
        "--env",
        "pendulum-v1",
        "--planned-adversary",
        "0.25",
        "--lr-schedule",
        "linear",
        "--episodes",
        "40",
        "--quiet",
        "--out",
        s(&tuned),
    ]);
    let cfg = ara3c::run::read_run_config(&tuned).unwrap();
    assert!(cfg.freeze_adversary && cfg.adversary_start > 0 && cfg.planned_adversary > 0.0);
    // The fine-tuning preset's γ is the rig's 0.6.
    assert_eq!(cfg.gamma, 0.6);
    let out = tmp.path().join("attack");
    let text = ok(&[
        "attack",
        "--policy",
        s(&tuned),
        "--episodes",
        "30",
        "--eval-episodes",
        "2",
        "--out",
        s(&out),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["attacker_training"]["episodes_finished"], 30, "{text}");
    let attack = ara3c::run::read_run_config(&out).unwrap();
    assert!(
        attack.freeze_protagonist && !attack.freeze_adversary,
        "{attack:?}"
    );
    assert_eq!(attack.adversary_start, 0);
    assert_eq!(attack.planned_adversary, 0.0);
    assert_eq!(attack.lr_schedule, ara3c::config::LrSchedule::Constant);
    assert!(attack.init_from.is_empty());
    // The attacker learns with the defaults' hyperparameters, not the run's.
    let recipe = ara3c::config::TrainConfig::default();
    assert_eq!(
        (attack.gamma, attack.t_max, attack.actor_lr),
        (recipe.gamma, recipe.t_max, recipe.actor_lr)
    );
    // The adversary pushed at D from the first episode (the run's adversary_start held it at 0).
    let progress = std::fs::read_to_string(out.join("progress.csv")).unwrap();
    let difficulties: Vec<&str> = progress
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap())
        .collect();
    assert_eq!(difficulties, vec!["0.2"; 30], "{progress}");
    // An attack of another length in that folder is refused, not reused as this one.
    let o = ara3c(&[
        "attack",
        "--policy",
        s(&tuned),
        "--episodes",
        "20",
        "--out",
        s(&out),
    ]);
    assert_clear_error(&o, "holds an attack of 30 attacker episodes, not 20");
    // Other settings are named, with what to do (not the --resume advice of `train`).
    let o = ara3c(&[
        "attack",
        "--policy",
        s(&tuned),
        "--episodes",
        "30",
        "--difficulty",
        "0.3",
        "--out",
        s(&out),
    ]);
    assert_clear_error(&o, "holds an attack with other settings (difficulty: 0.2");
    assert!(!stderr(&o).contains("--resume"), "{}", stderr(&o));
}

#[test]
fn sweep_writes_csv_and_png_with_one_row_per_point() {
    let (a, ar) = runs();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sweep");
    let list = format!("{},{}", s(a), s(ar));
    ok(&[
        "sweep",
        "--policy",
        &list,
        "--param",
        "end_mass=0:0.08:3",
        "--episodes",
        "4",
        "--quiet",
        "--out",
        s(&out),
    ]);
    let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 3, "{csv}");
    assert!(csv.starts_with("policy,group,end_mass,n,mean"));
    assert!(std::fs::read(out.join("sweep.png"))
        .unwrap()
        .starts_with(b"\x89PNG"));
    // Grouped by algorithm: one line per algorithm.
    let out2 = tmp.path().join("by-algo");
    ok(&[
        "sweep",
        "--policy",
        &list,
        "--param",
        "difficulty=0:1:2",
        "--adversary",
        "inverse",
        "--episodes",
        "4",
        "--by-algo",
        "--quiet",
        "--out",
        s(&out2),
    ]);
    let groups = std::fs::read_to_string(out2.join("sweep-groups.csv")).unwrap();
    assert!(
        groups.contains("\na3c,0,") && groups.contains("\nar-a3c,1,"),
        "{groups}"
    );
    // Two policies per algorithm: each group lists each value once, in increasing order (the
    // groups CSV once repeated every row per policy, and the lines ran back from D = 1 to 0).
    // The second of each is a copy (a run listed twice is refused).
    let copy = |run: &Path, name: &str| {
        let to = tmp.path().join(name);
        std::fs::create_dir_all(&to).unwrap();
        for f in std::fs::read_dir(run).unwrap() {
            let f = f.unwrap();
            if f.file_type().unwrap().is_file() {
                std::fs::copy(f.path(), to.join(f.file_name())).unwrap();
            }
        }
        to
    };
    let (a2, ar2) = (copy(a, "a3c-copy"), copy(ar, "ar-copy"));
    let twice = format!("{},{},{},{}", s(a), s(&a2), s(ar), s(&ar2));
    let out3 = tmp.path().join("by-algo-2");
    ok(&[
        "sweep",
        "--policy",
        &twice,
        "--param",
        "difficulty=0:1:3",
        "--adversary",
        "inverse",
        "--episodes",
        "2",
        "--by-algo",
        "--quiet",
        "--out",
        s(&out3),
    ]);
    let groups = std::fs::read_to_string(out3.join("sweep-groups.csv")).unwrap();
    let rows: Vec<Vec<&str>> = groups
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 2 * 3, "{groups}");
    for algo in ["a3c", "ar-a3c"] {
        let xs: Vec<f64> = rows
            .iter()
            .filter(|r| r[0] == algo)
            .map(|r| r[1].parse().unwrap())
            .collect();
        assert_eq!(xs, vec![0.0, 0.5, 1.0], "{algo}: {groups}");
        assert!(
            rows.iter().filter(|r| r[0] == algo).all(|r| r[2] == "2"),
            "{groups}"
        );
    }
    // A difficulty sweep with no adversary is refused, and so is an unknown parameter.
    let o = ara3c(&["sweep", "--policy", s(a), "--param", "difficulty=0:1:3"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--adversary"));
    let o = ara3c(&["sweep", "--policy", s(a), "--param", "mass=0:1:3"]);
    assert!(
        !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("cannot sweep `mass`")
    );
}

#[test]
fn recover_reports_per_step_rewards_and_recovery() {
    let (_, ar) = runs();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("rec");
    let text = ok(&[
        "recover",
        "--policy",
        s(ar),
        "--impact",
        "4@100:5",
        "--steps",
        "300",
        "--episodes",
        "3",
        "--json",
        "--out",
        s(&out),
    ]);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["per_step"].as_array().unwrap().len(), 300);
    assert_eq!(v["recovery_seconds"].as_array().unwrap().len(), 3);
    let csv = std::fs::read_to_string(out.join("recover.csv")).unwrap();
    assert_eq!(csv.lines().count(), 301);
    assert!(out.join("recover.png").exists());
    let o = ara3c(&[
        "recover",
        "--policy",
        s(ar),
        "--impact",
        "4@500:5",
        "--steps",
        "300",
    ]);
    assert!(
        !o.status.success()
            && String::from_utf8_lossy(&o.stderr).contains("impact starts at step 500")
    );
}

#[test]
fn plot_draws_curves_and_traces() {
    let (a, ar) = runs();
    let tmp = tempfile::tempdir().unwrap();
    let curves = tmp.path().join("curves.png");
    ok(&[
        "plot",
        "--runs",
        &format!("{},{}", s(a), s(ar)),
        "--out",
        s(&curves),
    ]);
    let csv = std::fs::read_to_string(tmp.path().join("curves.csv")).unwrap();
    assert!(
        csv.contains("\na3c,0,1,") && csv.contains("\nar-a3c,0,1,"),
        "{}",
        &csv[..200.min(csv.len())]
    );
    let trace = tmp.path().join("trace.png");
    ok(&[
        "plot",
        "--trace",
        s(ar),
        "--adversary",
        "own",
        "--out",
        s(&trace),
    ]);
    assert!(tmp.path().join("trace-phase.png").exists());
    let rows = std::fs::read_to_string(tmp.path().join("trace.csv")).unwrap();
    assert_eq!(rows.lines().count(), 201);
    // The trained adversary acted: some adversary torque is non-zero and within ±D·max_torque.
    let adv: Vec<f64> = rows
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(5).unwrap().parse().unwrap())
        .collect();
    // The default run trains the robust preset: D up to 0.8, so torques within 0.8 × 2 N m.
    assert!(adv.iter().any(|&x| x != 0.0) && adv.iter().all(|x| x.abs() <= 1.6 + 1e-9));
}

#[test]
fn reproduce_quick_writes_the_report_and_reuses_finished_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("paper");
    let args = [
        "reproduce",
        "--out",
        s(&out),
        "--quick",
        "--seeds",
        "2",
        "--episodes",
        "400",
        "--quiet",
    ];
    ok(&args);
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    for needle in [
        "## Figure 2b",
        "## Figure 5",
        "## Figure 7",
        "## Figure 8",
        "## Best-response attack",
        "## The paper's claims, here",
    ] {
        assert!(report.contains(needle), "{needle} missing");
    }
    assert_eq!(
        report.matches("\n- **").count(),
        5,
        "one sentence per claim"
    );
    for f in [
        "fig2a-training.png",
        "fig2b-inverse.png",
        "fig2b-trained.png",
        "fig5-mass.png",
        "fig7-impact.png",
        "fig8-trace.png",
        "fig5-mass.csv",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    // Run again: finished runs and cached stages are reused (their files are not rewritten),
    // so the report is the same.
    let stamp = |p: PathBuf| std::fs::metadata(&p).and_then(|m| m.modified()).unwrap();
    let reused = [
        out.join("runs/a3c-seed0/policy.safetensors"),
        out.join("runs/ar-a3c-seed1/summary.json"),
        out.join("fig2b-trained.json"),
        out.join("attack-ar-a3c-seed0.json"),
    ];
    let before: Vec<_> = reused.iter().cloned().map(stamp).collect();
    ok(&args);
    assert_eq!(
        std::fs::read_to_string(out.join("REPORT.md")).unwrap(),
        report
    );
    let after: Vec<_> = reused.iter().cloned().map(stamp).collect();
    assert_eq!(before, after, "finished work was redone");
    // Other training settings into the same folder are refused, not mixed in.
    let cfg = tmp.path().join("d04.toml");
    std::fs::write(&cfg, "difficulty = 0.4\n").unwrap();
    let mut other = args.to_vec();
    other.extend(["--config", s(&cfg)]);
    let o = ara3c(&other);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("trained with other settings"));
    // The same folder without --quick: every cached evaluation was made with 30 episodes and
    // 1000 attacker episodes, so each is recomputed with the full settings, not reused.
    let full = [
        "reproduce",
        "--out",
        s(&out),
        "--seeds",
        "2",
        "--episodes",
        "400",
        "--quiet",
    ];
    ok(&full);
    let mass: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("fig5-mass.json")).unwrap())
            .unwrap();
    assert!(mass["value"]
        .as_array()
        .unwrap()
        .iter()
        .all(|p| p["stats"]["n"] == 100));
    let attack: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("attack-a3c-seed1.json")).unwrap())
            .unwrap();
    assert_eq!(attack["value"]["attacker_episodes"], 3000);
    assert_eq!(attack["value"]["best_response"]["n"], 100);
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(report.contains("100 evaluation episodes per point"));
    assert!(report.contains("3000 attacker episodes per run"));
}

#[test]
fn reproduce_with_one_seed_gives_no_intervals_and_no_verdicts() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("one");
    ok(&[
        "reproduce",
        "--out",
        s(&out),
        "--quick",
        "--seeds",
        "1",
        "--episodes",
        "200",
        "--quiet",
    ]);
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert_eq!(
        report.matches("no verdict: fewer than 2 seeds").count(),
        5,
        "{report}"
    );
    assert!(!report.contains("held"), "{report}");
    assert!(!report.contains("95% CI"), "{report}");
    // No degenerate interval such as [17.58, 17.58] anywhere.
    for line in report.lines() {
        if let Some(open) = line.find('[') {
            let inner = &line[open + 1..line[open..].find(']').map_or(line.len(), |c| open + c)];
            if let Some((a, b)) = inner.split_once(", ") {
                assert_ne!(a.trim(), b.trim(), "degenerate interval in: {line}");
            }
        }
    }
}
