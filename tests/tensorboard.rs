//! `--tensorboard DIR`: the event files, read back by TensorBoard's own reader
//! (`EventAccumulator`, in the shared test venv), hold every episode's scalars at the right
//! steps with the values of `progress.csv` and `evals.csv`; a resumed run drops what its first
//! session wrote past the checkpoint, as `progress.csv` does.

use ara3c::run::tensorboard::{proto, tfrecord};
use prost::Message;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

mod common;
use common::{ara3c, ok, stderr};

/// Every scalar TensorBoard reads from `logdir`: tag → [(step, value)], and the file count.
fn read_back(logdir: &Path) -> (BTreeMap<String, Vec<(i64, f64)>>, usize) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/tensorboard_read.py");
    let out = Command::new(common::python::python())
        .arg(&script)
        .arg(logdir)
        .output()
        .expect("run tensorboard_read.py");
    assert!(
        out.status.success(),
        "tensorboard_read.py failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["file_version"], 2.0, "{v}");
    let tags = v["tags"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(tag, points)| {
            let points = points
                .as_array()
                .unwrap()
                .iter()
                .map(|p| (p[0].as_i64().unwrap(), p[1].as_f64().unwrap()))
                .collect();
            (tag.clone(), points)
        })
        .collect();
    (tags, v["files"].as_u64().unwrap() as usize)
}

/// A CSV file as rows of named fields.
fn csv(path: &Path) -> Vec<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

/// TensorBoard stores scalars as f32.
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * b.abs().max(1.0)
}

/// The scalars of `tag` must be the CSV column `column`, one per row, at step `episode + 1`.
fn matches_progress(
    tags: &BTreeMap<String, Vec<(i64, f64)>>,
    rows: &[BTreeMap<String, String>],
    tag: &str,
    column: &str,
) {
    let points = tags
        .get(tag)
        .unwrap_or_else(|| panic!("no tag {tag}: {:?}", tags.keys()));
    let mut rows: Vec<_> = rows.iter().collect();
    rows.sort_by_key(|r| r["episode"].parse::<usize>().unwrap());
    assert_eq!(points.len(), rows.len(), "{tag}");
    for ((step, value), row) in points.iter().zip(rows) {
        let episode: i64 = row["episode"].parse().unwrap();
        let expected: f64 = row[column].parse().unwrap();
        assert_eq!(*step, episode + 1, "{tag}");
        assert!(
            close(*value, expected),
            "{tag} at {step}: {value} vs {expected}"
        );
    }
}

#[test]
fn event_files_hold_the_runs_curves() {
    let tmp = tempfile::tempdir().unwrap();
    let (run, tb) = (tmp.path().join("run"), tmp.path().join("tb"));
    // Two workers: episodes finish out of order; the default adaptive curriculum moves D.
    // Without the preset's planned adversary, so that the learned adversary learns (and
    // logs its losses) in every episode.
    ok(&[
        "train",
        "--planned-adversary",
        "0",
        "--out",
        run.to_str().unwrap(),
        "--episodes",
        "40",
        "--workers",
        "2",
        "--eval-every",
        "20",
        "--eval-episodes",
        "2",
        "--tensorboard",
        tb.to_str().unwrap(),
        "--quiet",
    ]);
    let (tags, files) = read_back(&tb);
    assert_eq!(files, 1);
    let rows = csv(&run.join("progress.csv"));
    assert_eq!(rows.len(), 40);
    for (tag, column) in [
        ("episode/protagonist_return", "protagonist_return"),
        ("episode/adversary_return", "adversary_return"),
        ("episode/moving_average", "moving_average"),
        ("train/difficulty", "difficulty"),
    ] {
        matches_progress(&tags, &rows, tag, column);
    }
    // Both agents learn every episode on the simultaneous schedule: a loss and an entropy each.
    for agent in ["protagonist", "adversary"] {
        for what in ["actor_loss", "critic_loss", "entropy"] {
            let tag = format!("{agent}/{what}");
            let points = &tags[&tag];
            let steps: Vec<i64> = points.iter().map(|p| p.0).collect();
            assert_eq!(steps, (1..=40).collect::<Vec<_>>(), "{tag}");
            assert!(points.iter().all(|p| p.1.is_finite()), "{tag}");
        }
        // The critic's loss is a squared error, not a constant.
        let c = &tags[&format!("{agent}/critic_loss")];
        assert!(c.iter().all(|p| p.1 >= 0.0) && c.iter().any(|p| p.1 != c[0].1));
    }
    let rate = &tags["time/steps_per_second"];
    assert_eq!(rate.len(), 40);
    assert!(rate.iter().all(|p| p.1 > 0.0), "{rate:?}");
    // The evaluations, at the watermark evals.csv records.
    let evals = csv(&run.join("evals.csv"));
    for (tag, column) in [("eval/mean", "mean"), ("eval/clean_mean", "clean_mean")] {
        let points = &tags[tag];
        assert_eq!(points.len(), evals.len(), "{tag}");
        for ((step, value), row) in points.iter().zip(&evals) {
            assert_eq!(step.to_string(), row["episode"], "{tag}");
            assert!(close(*value, row[column].parse().unwrap()), "{tag}");
        }
    }
}

#[test]
fn a_resumed_run_drops_what_was_written_past_its_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let (run, tb) = (tmp.path().join("run"), tmp.path().join("tb"));
    let (run_s, tb_s) = (run.to_str().unwrap(), tb.to_str().unwrap());
    ok(&[
        "train",
        "--out",
        run_s,
        "--episodes",
        "10",
        "--workers",
        "1",
        "--tensorboard",
        tb_s,
        "--quiet",
    ]);
    // What a session killed after its checkpoint at 10 episodes would have left: episodes
    // 10..13 in the event file, which the resumed session trains again.
    let first = std::fs::read_dir(&tb)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let mut bytes = std::fs::read(&first).unwrap();
    for step in 11..=13 {
        let event = proto::Event {
            wall_time: 0.0,
            step,
            what: Some(proto::event::What::Summary(proto::Summary {
                value: vec![proto::summary::Value {
                    tag: "episode/protagonist_return".into(),
                    value: Some(proto::summary::value::Value::SimpleValue(999.0)),
                    ..Default::default()
                }],
            })),
            source_metadata: None,
        };
        bytes.extend(tfrecord(&event.encode_to_vec()));
    }
    std::fs::write(&first, bytes).unwrap();
    // The resumed run takes --tensorboard from its config.toml.
    ok(&["train", "--resume", run_s, "--episodes", "20", "--quiet"]);
    let (tags, files) = read_back(&tb);
    assert_eq!(files, 2);
    let rows = csv(&run.join("progress.csv"));
    assert_eq!(rows.len(), 20);
    matches_progress(
        &tags,
        &rows,
        "episode/protagonist_return",
        "protagonist_return",
    );
    matches_progress(&tags, &rows, "train/difficulty", "difficulty");
    assert!(tags["episode/protagonist_return"]
        .iter()
        .all(|p| p.1 != 999.0));

    // --tensorboard may change on resume; anything else may not.
    let tb2 = tmp.path().join("tb2");
    ok(&[
        "train",
        "--resume",
        run_s,
        "--episodes",
        "22",
        "--tensorboard",
        tb2.to_str().unwrap(),
        "--quiet",
    ]);
    let (tags, _) = read_back(&tb2);
    let steps: Vec<i64> = tags["episode/moving_average"].iter().map(|p| p.0).collect();
    assert_eq!(steps, [21, 22]);
}

#[test]
fn a_tensorboard_path_that_is_a_file_is_one_line_before_training() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("tb");
    std::fs::write(&file, "").unwrap();
    let run = tmp.path().join("run");
    let o = ara3c(&[
        "train",
        "--out",
        run.to_str().unwrap(),
        "--episodes",
        "5",
        "--tensorboard",
        file.to_str().unwrap(),
        "--quiet",
    ]);
    let err = stderr(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("--tensorboard")
            && err.contains("not a directory")
            && err.trim().lines().count() == 1,
        "{err}"
    );
    assert!(!run.join("policy.safetensors").exists());
}
