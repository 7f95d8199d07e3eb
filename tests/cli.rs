//! The command line end to end: the README's commands in reduced form, and bad input that must
//! give one clear line and a non-zero exit, never a panic.

mod common;
use common::*;
use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn golden(file: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/golden")
        .join(file)
        .display()
        .to_string()
}

#[test]
fn replay_check_passes_on_golden_data_and_fails_on_corrupted_data() {
    for file in ["pendulum-v1.jsonl", "pendulum-v0.jsonl"] {
        let o = ara3c(&["env", "replay", "--input", &golden(file), "--check"]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stdout(&o).contains("within tolerance"));
    }
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(golden("pendulum-v0.jsonl")).unwrap();
    let mut case: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let r0 = case["rewards"][3].as_f64().unwrap();
    case["rewards"][3] = serde_json::json!(r0 + 1e-6);
    let bad = tmp.path().join("bad.jsonl");
    std::fs::write(&bad, format!("{case}\n")).unwrap();
    let o = ara3c(&["env", "replay", "--input", bad.to_str().unwrap(), "--check"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stdout(&o).contains("1.000e-6"), "{}", stdout(&o));
}

#[test]
fn replay_output_has_the_golden_format() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.jsonl");
    let o = ara3c(&[
        "env",
        "replay",
        "--input",
        &golden("pendulum-v1.jsonl"),
        "--output",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Checking our own output against itself must pass, and it must match the golden file.
    let o = ara3c(&["env", "replay", "--input", out.to_str().unwrap(), "--check"]);
    assert!(o.status.success());
    let ours: Vec<serde_json::Value> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let theirs: Vec<serde_json::Value> = std::fs::read_to_string(golden("pendulum-v1.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(ours.len(), theirs.len());
    for (a, b) in ours.iter().zip(&theirs) {
        assert_eq!(a["name"], b["name"]);
        assert_eq!(a["states"], b["states"]);
        assert_eq!(
            a["obs"].as_array().unwrap().len(),
            b["obs"].as_array().unwrap().len()
        );
    }
}

#[test]
fn env_list_names_environments_and_parameters() {
    let o = ara3c(&["env", "list"]);
    let s = stdout(&o);
    for word in [
        "pendulum-v1",
        "pendulum-v0",
        "end_mass",
        "actuator_noise",
        "single-actuator",
        "impact",
    ] {
        assert!(s.contains(word), "{word} missing from:\n{s}");
    }
}

/// The README's main job (training with the defaults), reduced, then evaluation of its result.
#[test]
fn readme_train_then_eval() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let o = ara3c(&["train", "--episodes", "60", "--out", d]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("done: 60 episodes"), "{}", stderr(&o));
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(cfg.contains("curriculum = \"adaptive\""), "{cfg}");
    // `--algo a3c` alone stays plain A3C with the defaults.
    let o = ara3c(&["train", "--algo", "a3c", "--print-config"]);
    assert!(
        stdout(&o).contains("curriculum = \"constant\""),
        "{}",
        stdout(&o)
    );
    for f in [
        "config.toml",
        "progress.csv",
        "policy.safetensors",
        "checkpoint.safetensors",
        "summary.json",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    let o = ara3c(&["eval", "--policy", d, "--episodes", "5", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["returns"].as_array().unwrap().len(), 5);
    let mean = v["stats"]["mean"].as_f64().unwrap();
    assert!((-2000.0..=0.0).contains(&mean), "{mean}");
    let o = ara3c(&[
        "eval",
        "--policy",
        d,
        "--episodes",
        "5",
        "--adversary",
        d,
        "--end-mass",
        "0.04",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        // The default trains the robust preset: adaptive D up to 0.8, the run's bound.
        stdout(&o).contains("adversary: trained, D = 0.8") && stdout(&o).contains("end_mass=0.04"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn print_config_round_trips_and_flags_override() {
    let o = ara3c(&[
        "train",
        "--print-config",
        "--gamma",
        "0.95",
        "--actor-hidden",
        "64,64",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let cfg = ara3c::config::TrainConfig::from_toml_str(&stdout(&o)).unwrap();
    assert_eq!(cfg.gamma, 0.95);
    assert_eq!(cfg.actor_hidden, vec![64, 64]);
    assert_eq!(cfg.critic_lr, 1e-3);
}

#[test]
fn bad_input_is_one_clear_line() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("bad.toml");
    std::fs::write(&cfg, "episodes = 10\nlearning_rate = 3\n").unwrap();
    assert_clear_error(
        &ara3c(&["train", "--config", cfg.to_str().unwrap()]),
        "learning_rate",
    );
    assert_clear_error(
        &ara3c(&["train", "--actor-lr", "nan", "--print-config"]),
        "actor_lr",
    );
    assert_clear_error(
        &ara3c(&["train", "--workers", "0", "--print-config"]),
        "workers",
    );
    assert_clear_error(&ara3c(&["train", "--m", "-1", "--print-config"]), "`m`");
    assert_clear_error(
        &ara3c(&["eval", "--policy", "/nonexistent/run"]),
        "/nonexistent/run",
    );
    let junk = tmp.path().join("junk.safetensors");
    std::fs::write(&junk, b"not a policy at all").unwrap();
    assert_clear_error(
        &ara3c(&["eval", "--policy", junk.to_str().unwrap()]),
        "junk.safetensors",
    );
    assert_clear_error(
        &ara3c(&["train", "--resume", tmp.path().to_str().unwrap()]),
        "not a run directory",
    );
    let empty = tmp.path().join("empty.jsonl");
    std::fs::write(&empty, "{\"name\": 1}\n").unwrap();
    assert_clear_error(
        &ara3c(&[
            "env",
            "replay",
            "--input",
            empty.to_str().unwrap(),
            "--check",
        ]),
        "empty.jsonl:1",
    );
    assert_clear_error(
        &ara3c(&["eval", "--policy", "/x", "--impact", "3@x"]),
        // A perturbation is named as one, not as a parameter of the environment.
        "invalid perturbation `impact`",
    );
}

fn wait_for(path: &Path, timeout: Duration) {
    let start = Instant::now();
    while !path.exists() {
        assert!(
            start.elapsed() < timeout,
            "{} never appeared",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// SIGTERM saves a checkpoint and exits 130; kill -9 loses at most one checkpoint interval;
/// both resume.
#[test]
fn signals_save_and_kill_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    for (signal, name) in [("-TERM", "term"), ("-KILL", "kill")] {
        let dir = tmp.path().join(name);
        let d = dir.to_str().unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_ara3c"))
            .args([
                "train",
                "--episodes",
                "100000000",
                "--checkpoint-every",
                "50",
                "--quiet",
                "--out",
                d,
            ])
            .spawn()
            .unwrap();
        wait_for(&dir.join("checkpoint.safetensors"), Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(200));
        let pid = child.id().to_string();
        assert!(Command::new("kill")
            .args([signal, &pid])
            .status()
            .unwrap()
            .success());
        let status = child.wait().unwrap();
        if name == "term" {
            assert_eq!(status.code(), Some(130));
        } else {
            assert!(!status.success());
        }
        // Resume to a few episodes past the checkpoint.
        let rows = std::fs::read_to_string(dir.join("progress.csv"))
            .unwrap()
            .lines()
            .count();
        assert!(rows > 50, "episodes were recorded");
        let cfg_text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
        assert!(cfg_text.contains("episodes = 100000000"));
        let o = ara3c(&[
            "train",
            "--resume",
            d,
            "--episodes",
            &(rows + 100).to_string(),
            "--quiet",
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let text = std::fs::read_to_string(dir.join("progress.csv")).unwrap();
        let episodes: Vec<usize> = text
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect();
        let mut sorted = episodes.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(
            sorted.len(),
            episodes.len(),
            "{name}: an episode was recorded twice"
        );
        assert_eq!(
            sorted,
            (0..rows + 100).collect::<Vec<_>>(),
            "{name}: every episode exactly once"
        );
    }
}

/// Signals repeated in a burst (`timeout`, a process manager, Ctrl-C pressed twice) still let
/// the run write its final checkpoint, policy and summary: a later signal never aborts the save.
#[test]
fn repeated_signals_do_not_abort_the_final_save() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("burst");
    let mut child = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args([
            "train",
            "--episodes",
            "100000000",
            "--quiet",
            "--out",
            dir.to_str().unwrap(),
        ])
        .spawn()
        .unwrap();
    wait_for(&dir.join("checkpoint.safetensors"), Duration::from_secs(60));
    let pid = child.id().to_string();
    for _ in 0..5 {
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
    }
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    assert!(dir.join("policy.safetensors").exists(), "no policy written");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["interrupted"], true);
}

/// The AVX2 builds of the kernels give the same numbers as the portable ones: the same
/// one-worker run trained both ways produces the same policy file, byte for byte.
/// The policy bytes of a one-worker run trained at kernel level `level` (`ARA3C_KERNELS`), or
/// with `ARA3C_NO_SIMD=1` when `level` is None.
fn train_at_level(dir: &Path, level: Option<&str>, extra: &[&str]) -> Vec<u8> {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ara3c"));
    cmd.args([
        "train",
        "--workers",
        "1",
        "--quiet",
        "--out",
        dir.to_str().unwrap(),
    ]);
    cmd.args(extra);
    cmd.env_remove("ARA3C_NO_SIMD").env_remove("ARA3C_KERNELS");
    match level {
        Some(l) => cmd.env("ARA3C_KERNELS", l),
        None => cmd.env("ARA3C_NO_SIMD", "1"),
    };
    let o = cmd.output().unwrap();
    assert!(o.status.success(), "{level:?}: {}", stderr(&o));
    std::fs::read(dir.join("policy.safetensors")).unwrap()
}

/// The exact kernel levels (portable, AVX2, and the old `ARA3C_NO_SIMD` switch) train the same
/// policy, byte for byte; the `fma` level trains the same policy as itself run again (its
/// determinism: per build and CPU feature set). Levels this CPU lacks are skipped.
#[test]
fn exact_kernel_levels_train_the_same_policy_and_fma_repeats_itself() {
    let tmp = tempfile::tempdir().unwrap();
    let ep = ["--episodes", "20"];
    let portable = train_at_level(&tmp.path().join("portable"), Some("portable"), &ep);
    let no_simd = train_at_level(&tmp.path().join("no-simd"), None, &ep);
    assert_eq!(portable, no_simd, "ARA3C_NO_SIMD=1 is the portable level");
    for level in ara3c::nn::Kernels::available_levels() {
        let a = train_at_level(
            &tmp.path().join(format!("{level}-a")),
            Some(level.name()),
            &ep,
        );
        if level.exact() {
            assert_eq!(a, portable, "{level} vs portable");
        } else {
            let b = train_at_level(
                &tmp.path().join(format!("{level}-b")),
                Some(level.name()),
                &ep,
            );
            assert_eq!(a, b, "{level} twice");
        }
    }
}

/// What the `fma` level changes (fused rounding, polynomial tanh/softplus) does not change what
/// training learns: on the bandit with a known optimum (see `tests/train.rs`), the protagonist's
/// μ ends as close to it as with the exact kernels.
#[test]
fn fma_level_converges_like_the_exact_ones() {
    if !ara3c::nn::Kernels::Fma.available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let args = [
        "--env",
        "bandit",
        "--episodes",
        "20000",
        "--t-max",
        "1",
        "--actor-lr",
        "1e-3",
        "--reward-offset",
        "0",
        "--reward-scale",
        "1",
        "--algo",
        "a3c",
    ];
    for level in ["fma", "avx2"] {
        if !level.parse::<ara3c::nn::Kernels>().unwrap().available() {
            continue;
        }
        let dir = tmp.path().join(level);
        train_at_level(&dir, Some(level), &args);
        let file = ara3c::run::policy::load_policy(&dir).unwrap();
        let mut actor = ara3c::run::policy::Actor::new(file.protagonist);
        let mut mu = [0.0];
        actor.act(&[1.0], None, &mut mu);
        let target = ara3c::env::bandit::TARGET;
        assert!(
            (mu[0] - target).abs() < 0.1,
            "{level}: mu = {}, best {target}",
            mu[0]
        );
    }
}

/// An unknown or unavailable `ARA3C_KERNELS` is one error line, before any training.
#[test]
fn a_bad_kernel_level_is_one_error_line() {
    let o = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(["bench", "--episodes", "1", "--repeat", "1"])
        .env("ARA3C_KERNELS", "sse9")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.starts_with("error: ") && err.contains("portable, avx2, fma"),
        "{err}"
    );
}

/// Either a result (exit 0) or exactly one `error: …` line on standard error; never a panic
/// (exit 101).
fn result_or_one_error_line(o: &Output, what: &str) {
    assert_ne!(o.status.code(), Some(101), "{what} panicked: {}", stderr(o));
    if !o.status.success() {
        let err = stderr(o);
        let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        assert!(
            lines.len() == 1 && lines[0].starts_with("error: "),
            "{what}: not one error line: {err}"
        );
    }
}

/// The bandit (no state, no angle, no external force): every command that takes a run gives a
/// result or one clear line. `plot --trace` and `recover` used to panic (exit 101) here.
#[test]
fn every_command_on_the_bandit_gives_a_result_or_one_error_line() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("bandit");
    let r = run.to_str().unwrap();
    let o = ara3c(&[
        "train",
        "--env",
        "bandit",
        "--episodes",
        "50",
        "--quiet",
        "--out",
        r,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let trace = tmp.path().join("trace.png");
    let o = ara3c(&["plot", "--trace", r, "--out", trace.to_str().unwrap()]);
    assert!(o.status.success(), "plot --trace: {}", stderr(&o));
    let csv = std::fs::read_to_string(tmp.path().join("trace.csv")).unwrap();
    assert!(
        csv.starts_with("step,time,protagonist_a,adversary_b,reward\n"),
        "{csv}"
    );
    assert!(
        !tmp.path().join("trace-phase.png").exists(),
        "no angle, no phase portrait"
    );
    let o = ara3c(&["recover", "--policy", r, "--episodes", "2"]);
    assert_clear_error(&o, "theta");
    result_or_one_error_line(&o, "recover");
    let o = ara3c(&[
        "recover", "--policy", r, "--impact", "1@0:1", "--steps", "1",
    ]);
    result_or_one_error_line(&o, "recover --impact");
    let out = tmp.path().join("sweep");
    for args in [
        vec!["eval", "--policy", r, "--episodes", "3"],
        vec![
            "eval",
            "--policy",
            r,
            "--episodes",
            "3",
            "--obs-delay",
            "2",
            "--actuator-noise",
            "0.1",
        ],
        vec!["eval", "--policy", r, "--impact", "1@0:1"],
        vec!["eval", "--policy", r, "--g", "-10"],
        vec![
            "sweep",
            "--policy",
            r,
            "--param",
            "difficulty=0:1:3",
            "--adversary",
            "random",
            "--episodes",
            "2",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ],
        vec![
            "sweep",
            "--policy",
            r,
            "--param",
            "obs_noise=0:0.2:2",
            "--episodes",
            "2",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ],
        vec![
            "sweep",
            "--policy",
            r,
            "--param",
            "length=0.5:1:2",
            "--episodes",
            "2",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ],
        vec![
            "plot",
            "--runs",
            r,
            "--out",
            tmp.path().join("c.png").to_str().unwrap(),
        ],
    ] {
        result_or_one_error_line(&ara3c(&args), &args.join(" "));
    }
    // Errors that name what is wrong.
    assert_clear_error(
        &ara3c(&["eval", "--policy", r, "--impact", "1@0:1"]),
        "external force",
    );
    assert_clear_error(&ara3c(&["eval", "--policy", r, "--g", "-10"]), "`g`");
    // Counts that cannot be held are refused before any work (was an allocation abort), and an
    // impact of 0 steps is not a silent no-op.
    assert_clear_error(
        &ara3c(&["eval", "--policy", r, "--episodes", "100000000000"]),
        "--episodes 100000000000",
    );
    assert_clear_error(
        &ara3c(&["eval", "--policy", r, "--impact", "6@100:0"]),
        "0 steps",
    );
    assert_clear_error(
        &ara3c(&[
            "sweep",
            "--policy",
            r,
            "--param",
            "length=0.5:1:2",
            "--episodes",
            "2",
        ]),
        "cannot sweep `length` on bandit",
    );
}

#[test]
fn environment_flags_and_toml_use_one_name_per_parameter() {
    // Negative values after a space, the rod length as `--length`, perturbations as flags.
    let o = ara3c(&[
        "train",
        "--print-config",
        "--g",
        "-10",
        "--length",
        "2",
        "--obs-delay",
        "3",
        "--impact",
        "-6@10:2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let cfg = ara3c::config::TrainConfig::from_toml_str(&stdout(&o)).unwrap();
    assert_eq!(cfg.physics.get("g"), Some(&toml::Value::Float(-10.0)));
    assert_eq!(cfg.physics.get("length"), Some(&toml::Value::Float(2.0)));
    assert_eq!(cfg.perturb.obs_delay, 3);
    assert_eq!(cfg.perturb.impact.unwrap().force.as_slice(), &[-6.0]);
    // The old TOML name `l` is still read.
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("c.toml");
    std::fs::write(&file, "[physics]\nl = 0.5\n").unwrap();
    let o = ara3c(&[
        "train",
        "--config",
        file.to_str().unwrap(),
        "--print-config",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Parameters of another environment, or bad perturbations, are one clear line.
    assert_clear_error(
        &ara3c(&["train", "--max-force", "2", "--print-config"]),
        "pendulum-v1 has no such parameter",
    );
    assert_clear_error(
        &ara3c(&["train", "--obs-noise", "-1", "--print-config"]),
        "obs_noise",
    );
    assert_clear_error(
        &ara3c(&["train", "--obs-delay", "-1", "--print-config"]),
        "obs-delay",
    );
    std::fs::write(&file, "[physics]\nobs_noise = 0.1\n").unwrap();
    assert_clear_error(
        &ara3c(&[
            "train",
            "--config",
            file.to_str().unwrap(),
            "--print-config",
        ]),
        "[perturb]",
    );
}

/// A run directory records every value the run used (the environment's defaults included), and
/// a resume compares those values: a flag that restates a default is no change, a real change is
/// refused with the field named.
#[test]
fn config_records_resolved_physics_and_resume_names_changed_fields() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let o = ara3c(&["train", "--episodes", "20", "--quiet", "--out", d]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    let cfg: toml::Table = toml::from_str(&text).unwrap();
    let physics = cfg["physics"].as_table().unwrap();
    for key in [
        "g",
        "m",
        "length",
        "dt",
        "max_speed",
        "max_torque",
        "time_limit",
        "end_mass",
    ] {
        assert!(physics.contains_key(key), "{key} missing from {text}");
    }
    let o = ara3c(&[
        "train",
        "--resume",
        d,
        "--episodes",
        "30",
        "--g",
        "10",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = ara3c(&[
        "train",
        "--resume",
        d,
        "--episodes",
        "40",
        "--m",
        "2",
        "--quiet",
    ]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("physics.m: 1.0 -> 2.0"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    // Without --quiet too, a refused command prints its error alone: the start line comes
    // only once the run is open.
    for (args, needle) in [
        (
            &["--resume", d, "--episodes", "40", "--m", "2"][..],
            "physics.m",
        ),
        (&["--episodes", "20", "--out", d][..], "already holds a run"),
        // The change is named, not the planned adversary it would leave unable to play.
        (
            &["--resume", d, "--episodes", "40", "--envs-per-worker", "2"][..],
            "envs_per_worker: 1 -> 2",
        ),
    ] {
        let o = ara3c(&[&["train"][..], args].concat());
        assert_clear_error(&o, needle);
        assert_eq!(stderr(&o).lines().count(), 1, "{}", stderr(&o));
    }
}

/// A run directory is locked while it trains: a second `train` into it is refused with a
/// message naming the holder, and nothing it wrote mixes into the first run's files.
#[test]
fn a_second_train_into_a_running_directory_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("busy");
    let d = dir.to_str().unwrap();
    let mut first = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(["train", "--episodes", "100000000", "--quiet", "--out", d])
        .spawn()
        .unwrap();
    wait_for(&dir.join("progress.csv"), Duration::from_secs(60));
    // config.toml is written just after progress.csv: without it a resume is refused earlier.
    wait_for(&dir.join("config.toml"), Duration::from_secs(60));
    let o = ara3c(&["train", "--resume", d, "--quiet"]);
    let err = stderr(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("in use by another ara3c") && err.contains(&format!("pid {}", first.id())),
        "{err}"
    );
    let o = ara3c(&["train", "--episodes", "10", "--quiet", "--out", d]);
    assert!(!o.status.success(), "{}", stderr(&o));
    let _ = Command::new("kill")
        .args(["-TERM", &first.id().to_string()])
        .status();
    assert_eq!(first.wait().unwrap().code(), Some(130));
    // Every episode once: the refused runs wrote nothing.
    let text = std::fs::read_to_string(dir.join("progress.csv")).unwrap();
    let mut episodes: Vec<usize> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    episodes.sort();
    assert_eq!(episodes, (0..episodes.len()).collect::<Vec<_>>());
    // Released at exit: the run resumes.
    let n = episodes.len() + 20;
    let o = ara3c(&[
        "train",
        "--resume",
        d,
        "--episodes",
        &n.to_string(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Resuming a finished run is a no-op that says so (the summary is not rewritten with
/// 0 steps/s); a run stopped before its first checkpoint restarts from its config; a config.toml
/// edited after training is refused on resume, naming the field.
#[test]
fn resume_of_finished_unstarted_and_edited_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("done");
    let d = dir.to_str().unwrap();
    let o = ara3c(&["train", "--episodes", "20", "--quiet", "--out", d]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = std::fs::read(dir.join("summary.json")).unwrap();
    for extra in [vec![], vec!["--episodes", "10"], vec!["--episodes", "20"]] {
        let mut args = vec!["train", "--resume", d];
        args.extend(extra);
        let o = ara3c(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stderr(&o).contains("nothing to do"), "{}", stderr(&o));
        assert_eq!(std::fs::read(dir.join("summary.json")).unwrap(), summary);
    }
    // Stopped before its first checkpoint: only config.toml and the progress header exist.
    let fresh = tmp.path().join("fresh");
    std::fs::create_dir_all(&fresh).unwrap();
    std::fs::copy(dir.join("config.toml"), fresh.join("config.toml")).unwrap();
    let f = fresh.to_str().unwrap();
    let o = ara3c(&["train", "--resume", f]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("starting it again"), "{}", stderr(&o));
    assert!(fresh.join("policy.safetensors").exists());
    // config.toml edited after the run: the checkpoint remembers what it was trained with.
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    std::fs::write(
        dir.join("config.toml"),
        cfg.replace("actor_lr = 0.0001", "actor_lr = 0.01"),
    )
    .unwrap();
    let o = ara3c(&["train", "--resume", d, "--episodes", "40", "--quiet"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("actor_lr: 0.0001 -> 0.01"),
        "{}",
        stderr(&o)
    );
}

/// Long commands other than `train` stop on the first SIGTERM too: exit 130, a line saying what
/// was done, and (for a sweep) the finished points saved.
#[test]
fn eval_and_sweep_stop_on_a_signal_with_their_partial_result() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let r = run.to_str().unwrap();
    let o = ara3c(&["train", "--episodes", "20", "--quiet", "--out", r]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = tmp.path().join("sweep");
    let rec = tmp.path().join("recover");
    for (args, needle) in [
        (
            vec!["eval", "--policy", r, "--episodes", "100000000"],
            "evaluation stopped after",
        ),
        (
            vec![
                "sweep",
                "--policy",
                r,
                "--param",
                "m=0.5:2:1000",
                "--episodes",
                "2000",
                "--quiet",
                "--out",
                out.to_str().unwrap(),
            ],
            "sweep stopped after",
        ),
        (
            vec![
                "recover",
                "--policy",
                r,
                "--episodes",
                "10000",
                "--steps",
                "1000",
                "--out",
                rec.to_str().unwrap(),
            ],
            "recovery measurement stopped after",
        ),
    ] {
        let child = Command::new(env!("CARGO_BIN_EXE_ara3c"))
            .args(&args)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(1500));
        let pid = child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let o = child.wait_with_output().unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(130), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    assert!(csv.starts_with("policy,group,m,"), "{csv}");
    // The recovery curve of the episodes played, one row per step.
    let csv = std::fs::read_to_string(rec.join("recover.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1001, "{}", &csv[..200.min(csv.len())]);
    assert!(rec.join("recover.png").exists());
}

/// Found by a review: an adversary trained on another environment, and a seed too large for a
/// config file, were panics; both are one-line errors now.
#[test]
fn mismatched_adversary_and_oversized_seed_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let (pend, pm) = (tmp.path().join("pend"), tmp.path().join("pm"));
    for (dir, env) in [(&pend, "pendulum-v1"), (&pm, "point-mass")] {
        let o = ara3c(&[
            "train",
            "--env",
            env,
            "--episodes",
            "10",
            "--quiet",
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    for (a, b) in [(&pend, &pm), (&pm, &pend)] {
        let o = ara3c(&[
            "eval",
            "--policy",
            a.to_str().unwrap(),
            "--adversary",
            b.to_str().unwrap(),
            "--episodes",
            "2",
        ]);
        assert_clear_error(&o, "another environment");
    }
    let cfg = tmp.path().join("seed.toml");
    std::fs::write(&cfg, "seed = 18446744073709551615\n").unwrap();
    let o = ara3c(&["train", "--config", cfg.to_str().unwrap(), "--print-config"]);
    assert_clear_error(&o, "seed");
}

/// A run of a few episodes in `dir`, for the checks below that need a policy.
fn tiny_run(dir: &Path) -> String {
    let d = dir.to_str().unwrap().to_string();
    ok(&[
        "train",
        "--episodes",
        "10",
        "--workers",
        "1",
        "--quiet",
        "--out",
        &d,
    ]);
    d
}

/// A policy from a run that stopped early is easy to mistake for the finished run's: eval,
/// attack and fine-tuning say so. A fine-tune shorter than its adversary's start is warned
/// about too (its adversary would never act).
#[test]
fn unfinished_runs_and_an_adversary_that_never_acts_are_warned_about() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tiny_run(&tmp.path().join("run"));
    let stopped = "stopped after 10 of its 1000 episodes";
    // The command's standard error; it must succeed.
    let warned = |args: &[&str]| {
        let o = ara3c(args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        stderr(&o)
    };
    let eval = ["eval", "--policy", &run, "--episodes", "1"];
    let err = warned(&eval);
    assert!(!err.contains("stopped after"), "{err}");
    // What a run stopped by a signal leaves in its summary (`train` writes it so on SIGINT).
    let path = Path::new(&run).join("summary.json");
    let mut summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    summary["episodes_planned"] = 1000.into();
    summary["interrupted"] = true.into();
    std::fs::write(&path, summary.to_string()).unwrap();
    let err = warned(&eval);
    assert!(err.contains(stopped), "{err}");
    let (attack, tuned) = (tmp.path().join("attack"), tmp.path().join("tuned"));
    let err = warned(&[
        "attack",
        "--policy",
        &run,
        "--episodes",
        "4",
        "--eval-episodes",
        "1",
        "--quiet",
        "--out",
        attack.to_str().unwrap(),
    ]);
    assert!(err.contains(stopped), "{err}");
    let err = warned(&[
        "train",
        "--init-from",
        &run,
        "--env",
        "pendulum-v1",
        "--episodes",
        "20",
        "--quiet",
        "--out",
        tuned.to_str().unwrap(),
    ]);
    assert!(err.contains(stopped), "{err}");
    assert!(
        err.contains("adversary_start = 100 is not below episodes = 20: the adversary never acts"),
        "{err}"
    );
}

/// A value refused by a field-table flag (checked after clap's own parsing) is reported with
/// the usage of the subcommand it was given to, like clap's own errors, and in words: not the
/// top level's `ara3c <COMMAND>`, not serde's debug text.
#[test]
fn flag_value_errors_show_their_subcommands_usage_in_words() {
    for (args, needle, usage) in [
        (
            &["train", "--actor-lr", "abc"][..],
            "--actor-lr",
            "Usage: ara3c train",
        ),
        (
            &["eval", "--policy", "x", "--impact", "5"][..],
            "FORCE@STEP:STEPS",
            "Usage: ara3c eval",
        ),
    ] {
        let o = ara3c(args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_clear_error(&o, needle);
        assert!(err.contains(usage), "{args:?}: {err}");
        assert!(!err.contains("<COMMAND>"), "{args:?}: {err}");
        assert!(!err.contains("\n\n\n"), "{args:?}: {err}");
        assert!(!err.contains("untagged"), "{args:?}: {err}");
    }
}

/// Counts of zero that mean nothing are refused while the command line is parsed, before any
/// work (the attack used to train its attacker, then fail), each naming its flag.
#[test]
fn meaningless_zero_counts_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tiny_run(&tmp.path().join("run"));
    let png = tmp.path().join("p.png");
    let png = png.to_str().unwrap();
    for (args, flag) in [
        (
            &["plot", "--runs", &run, "--stride", "0", "--out", png][..],
            "--stride",
        ),
        (
            &["bench", "--repeat", "0", "--episodes", "1"][..],
            "--repeat",
        ),
        (
            &["bench", "--workers", "0", "--episodes", "1"][..],
            "--workers",
        ),
        (
            &["bench", "--envs-per-worker", "0", "--episodes", "1"][..],
            "--envs-per-worker",
        ),
        (
            &["eval", "--policy", &run, "--episodes", "0"][..],
            "--episodes",
        ),
        (
            &["recover", "--policy", &run, "--steps", "0"][..],
            "--steps",
        ),
        (
            &["attack", "--policy", &run, "--eval-episodes", "0"][..],
            "--eval-episodes",
        ),
        (
            &["attack", "--policy", &run, "--episodes", "0"][..],
            "--episodes",
        ),
    ] {
        assert_clear_error(&ara3c(args), flag);
    }
    // A `--compare` that is no ara3c build is refused before this build's first run.
    for other in ["/nonexistent/ara3c", "/bin/true"] {
        let o = ara3c(&[
            "bench",
            "--episodes",
            "1",
            "--repeat",
            "1",
            "--compare",
            other,
        ]);
        assert_clear_error(&o, "--compare");
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(
            !stdout.contains("run 1"),
            "measured before the error: {stdout}"
        );
    }
    let rep = tmp.path().join("rep");
    let rep = rep.to_str().unwrap();
    for flag in ["--episodes", "--seeds"] {
        let o = ara3c(&["reproduce", "--quick", flag, "0", "--out", rep]);
        assert_clear_error(&o, flag);
    }
    assert!(!Path::new(rep).exists());
    // Nothing was trained or written.
    assert!(!Path::new(&run).join("attack-d0.2-seed0").exists());
    assert!(!Path::new(png).exists());
    // plot has no use for --episodes (curves show every episode, a trace is one episode).
    let o = ara3c(&["plot", "--runs", &run, "--episodes", "5", "--out", png]);
    assert_clear_error(&o, "--episodes does not apply to plot");
}

/// Accepted but probably not meant: a difficulty that no adversary uses, or above 1, is said
/// on standard error; a negative number after a space is a value, as with `=`.
#[test]
fn odd_evaluation_inputs_are_warned_about() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tiny_run(&tmp.path().join("run"));
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "--policy", &run, "--episodes", "2"];
        args.extend_from_slice(extra);
        let o = ara3c(&args);
        assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
        stderr(&o)
    };
    let err = eval(&["--difficulty", "0.3"]);
    assert!(
        err.contains("warning: --difficulty 0.3 has no effect with --adversary none"),
        "{err}"
    );
    let err = eval(&["--difficulty", "1.5", "--adversary", "random"]);
    assert!(
        err.contains("warning: --difficulty 1.5 is above 1"),
        "{err}"
    );
    let err = eval(&["--adversary", "inverse", "--inverse-k", "-3"]);
    assert!(!err.contains("warning"), "{err}");
    assert_clear_error(
        &ara3c(&[
            "eval",
            "--policy",
            &run,
            "--adversary",
            "random",
            "--difficulty",
            "NaN",
        ]),
        "--difficulty must be a number",
    );
    let o = ara3c(&["attack", "--policy", &run, "--difficulty", "-0.1"]);
    assert_clear_error(&o, "difficulty");
    assert!(
        !stderr(&o).contains("unexpected argument"),
        "{}",
        stderr(&o)
    );
    // A refused attack prints its error alone (no start line first), naming the path given.
    assert_eq!(stderr(&o).trim().lines().count(), 1, "{}", stderr(&o));
    let o = ara3c(&["attack", "--policy", "/nonexistent-ara3c/run"]);
    assert_clear_error(&o, "--policy /nonexistent-ara3c/run: no such run directory");
    assert_eq!(stderr(&o).trim().lines().count(), 1, "{}", stderr(&o));
    let o = ara3c(&["train", "--difficulty", "1.5", "--print-config"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("warning: difficulty 1.5 is above 1"),
        "{}",
        stderr(&o)
    );
    // A difficulty that no disturber reads: A3C has no learned adversary (the README's example).
    let o = ara3c(&[
        "train",
        "--algo",
        "a3c",
        "--difficulty",
        "0.5",
        "--print-config",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("warning: --difficulty 0.5 is read by nothing"),
        "{}",
        stderr(&o)
    );
    let o = ara3c(&[
        "train",
        "--algo",
        "a3c",
        "--adversary",
        "learned",
        "--difficulty",
        "0.5",
        "--print-config",
    ]);
    assert!(
        o.status.success() && !stderr(&o).contains("warning"),
        "{}",
        stderr(&o)
    );
}

/// A run listed twice would count as two seeds; a flag fixing the swept parameter would be
/// overridden at every point; `reproduce --config` setting what each run sets itself would be
/// ignored. All three are refused, naming what to change.
#[test]
fn duplicate_runs_and_silently_overridden_settings_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tiny_run(&tmp.path().join("run"));
    let out = tmp.path().join("out");
    let out = out.to_str().unwrap();
    let twice = format!("{run},{run}/");
    let o = ara3c(&[
        "sweep",
        "--policy",
        &twice,
        "--param",
        "end_mass=0:0.1:2",
        "--out",
        out,
    ]);
    assert_clear_error(&o, "twice");
    let png = tmp.path().join("plot").join("p.png");
    let png = png.to_str().unwrap();
    assert_clear_error(&ara3c(&["plot", "--runs", &twice, "--out", png]), "twice");
    let o = ara3c(&["robustness", "--policy", &twice, "--out", out, "--quiet"]);
    assert_clear_error(&o, "twice");
    // An empty list is named as such (it was "chart '…' has no series").
    let o = ara3c(&["plot", "--runs", ",", "--out", png]);
    assert_clear_error(&o, "--runs names no run");
    let sweep = |extra: &[&str]| {
        let mut args = vec!["sweep", "--policy", &run, "--episodes", "1", "--out", out];
        args.extend_from_slice(extra);
        ara3c(&args)
    };
    assert_clear_error(
        &sweep(&["--param", "end_mass=0:0.1:2", "--end-mass", "0.05"]),
        "drop --end-mass",
    );
    assert_clear_error(
        &sweep(&[
            "--param",
            "difficulty=0:1:2",
            "--adversary",
            "random",
            "--difficulty",
            "0.3",
        ]),
        "drop --difficulty",
    );
    assert!(!Path::new(out).exists());
    let cfg = tmp.path().join("r.toml");
    std::fs::write(&cfg, "seed = 3\ndifficulty = 0.3\n").unwrap();
    let o = ara3c(&[
        "reproduce",
        "--quick",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out,
    ]);
    assert_clear_error(&o, "`seed`");
    assert!(!Path::new(out).exists());
}

/// Sizes that would exhaust memory are refused before anything is allocated (they were an
/// abort: "memory allocation of … bytes failed").
#[test]
fn memory_bound_requests_are_refused_before_allocating() {
    let o = ara3c(&["train", "--actor-hidden", "65536,65536", "--print-config"]);
    assert_clear_error(&o, "actor_hidden");
    let tmp = tempfile::tempdir().unwrap();
    let run = tiny_run(&tmp.path().join("run"));
    let out = tmp.path().join("rec");
    let o = ara3c(&[
        "recover",
        "--policy",
        &run,
        "--steps",
        "100000000000",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_clear_error(&o, "--steps");
}

/// A process killed while writing a progress row leaves a cut row (`5` of `59,…`); the resume
/// drops it, says so, and keeps every complete row: it used to pass for episode 5.
#[test]
fn a_progress_row_cut_by_a_kill_is_dropped_on_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    ok(&[
        "train",
        "--episodes",
        "20",
        "--workers",
        "1",
        "--quiet",
        "--checkpoint-every",
        "10",
        "--out",
        d,
    ]);
    let csv = dir.join("progress.csv");
    let mut text = std::fs::read_to_string(&csv).unwrap();
    text.push('5');
    std::fs::write(&csv, &text).unwrap();
    let o = ara3c(&["train", "--resume", d, "--episodes", "30", "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("incomplete row"), "{}", stderr(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    let columns = text.lines().next().unwrap().split(',').count();
    let mut episodes: Vec<usize> = text
        .lines()
        .skip(1)
        .map(|l| {
            assert_eq!(l.split(',').count(), columns, "{l}");
            l.split(',').next().unwrap().parse().unwrap()
        })
        .collect();
    episodes.sort();
    assert_eq!(episodes, (0..30).collect::<Vec<_>>());
}

/// Standard output that is full, or a pipe its reader closed (`ara3c env list | head -1`), used
/// to be a panic with a backtrace (`println!` panics on a write error).
#[test]
fn a_full_or_closed_standard_output_is_not_a_panic() {
    if Path::new("/dev/full").exists() {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_ara3c"))
            .args(["env", "list"])
            .stdout(full)
            .output()
            .unwrap();
        assert_clear_error(&o, "cannot write to standard output");
    }
    let mut child = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(["env", "list"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
}

/// A finished run whose checkpoint is gone is not trained again over its results; a resume
/// whose progress.csv is gone says so.
#[test]
fn a_resume_without_its_checkpoint_or_progress_is_not_silent() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let r = run.to_str().unwrap();
    ok(&[
        "train",
        "--algo",
        "a3c",
        "--episodes",
        "20",
        "--checkpoint-every",
        "10",
        "--quiet",
        "--out",
        r,
    ]);
    let policy = std::fs::read(run.join("policy.safetensors")).unwrap();
    let progress = std::fs::read(run.join("progress.csv")).unwrap();
    std::fs::rename(run.join("checkpoint.safetensors"), tmp.path().join("ckpt")).unwrap();
    let o = ara3c(&["train", "--resume", r, "--episodes", "30", "--quiet"]);
    assert_clear_error(&o, "no checkpoint.safetensors but holds policy.safetensors");
    assert_eq!(
        std::fs::read(run.join("policy.safetensors")).unwrap(),
        policy
    );
    assert_eq!(std::fs::read(run.join("progress.csv")).unwrap(), progress);
    // The checkpoint back, the progress gone: the resume goes on and says what is missing.
    std::fs::rename(tmp.path().join("ckpt"), run.join("checkpoint.safetensors")).unwrap();
    std::fs::remove_file(run.join("progress.csv")).unwrap();
    let o = ara3c(&["train", "--resume", r, "--episodes", "30", "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("progress.csv is missing")
            && stderr(&o).contains("starts at episode 20"),
        "{}",
        stderr(&o)
    );
}
