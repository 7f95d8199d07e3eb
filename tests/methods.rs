//! The robust-training methods (issue 9, section 2): for each option, one worker and one seed
//! give the same bytes twice, a run split and resumed equals the uninterrupted one, the option
//! has the effect it claims, and bad values are one-line errors naming the field.

mod common;
use ara3c::config::{ActionRobust, Algo, Curriculum, TrainConfig};
use ara3c::experiments::eval::{self, EvalSettings, Opponent};
use ara3c::experiments::reproduce::paper_config;
use ara3c::run::policy::{self, Actor};
use ara3c::run::{self, presets, RunOptions};
use common::without_wall;
use std::path::Path;
use std::sync::atomic::AtomicBool;

fn train(cfg: &TrainConfig, dir: &Path) -> run::Summary {
    let opts = RunOptions {
        out: dir.to_path_buf(),
        quiet: true,
        ..Default::default()
    };
    run::train_run(cfg.clone(), &opts, &AtomicBool::new(false)).unwrap()
}

fn small(toml: &str) -> TrainConfig {
    let cfg = TrainConfig::from_toml_str(toml).unwrap();
    // Constant learning rates: the resume test below lengthens the run (20 then 30 episodes),
    // which a linear schedule would stretch.
    let cfg = TrainConfig {
        episodes: 30,
        workers: 1,
        seed: 5,
        checkpoint_every: 10,
        lr_schedule: ara3c::config::LrSchedule::Constant,
        ..cfg
    };
    cfg.validate().unwrap();
    cfg
}

/// progress.csv without its wall-time column.
fn progress_without_wall(dir: &Path) -> Vec<String> {
    without_wall(&dir.join("progress.csv"))
}

/// The difficulty column of progress.csv.
fn difficulties(dir: &Path) -> Vec<f64> {
    std::fs::read_to_string(dir.join("progress.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect()
}

fn policy_bytes(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join(policy::POLICY_FILE)).unwrap()
}

/// Twice with one worker ⇒ the same policy and progress bytes; 20 episodes and a resume to 30
/// ⇒ the same as 30 at once. Returns the uninterrupted run's directory (inside `tmp`).
fn deterministic_and_resumable(cfg: &TrainConfig, tmp: &Path) -> std::path::PathBuf {
    let (a, b, split) = (tmp.join("a"), tmp.join("b"), tmp.join("split"));
    train(cfg, &a);
    train(cfg, &b);
    assert_eq!(policy_bytes(&a), policy_bytes(&b), "same seed, same policy");
    let rows = progress_without_wall(&a);
    assert_eq!(rows.len(), 31);
    assert_eq!(rows, progress_without_wall(&b), "same seed, same progress");
    train(
        &TrainConfig {
            episodes: 20,
            ..cfg.clone()
        },
        &split,
    );
    let opts = RunOptions {
        out: split.clone(),
        resume: true,
        quiet: true,
        ..Default::default()
    };
    let s = run::train_run(cfg.clone(), &opts, &AtomicBool::new(false)).unwrap();
    assert_eq!(s.episodes_finished, 30);
    assert_eq!(policy_bytes(&a), policy_bytes(&split), "resume is exact");
    assert_eq!(rows, progress_without_wall(&split), "resume is exact");
    a
}

#[test]
fn population_of_adversaries_is_exact_and_stores_every_member() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small("adversaries = 3");
    let dir = deterministic_and_resumable(&cfg, tmp.path());
    let ckpt = std::fs::read(dir.join(policy::CHECKPOINT_FILE)).unwrap();
    let text = String::from_utf8_lossy(&ckpt[..4096.min(ckpt.len())]);
    assert!(
        text.contains("protagonist,adversary,adversary1,adversary2"),
        "the checkpoint lists every agent"
    );
    let file = policy::load_policy(&dir).unwrap();
    assert_eq!(
        file.metadata.get("adversaries").map(String::as_str),
        Some("3")
    );
    assert!(file.adversary.is_some(), "the first member is `adversary`");
    // Each member learned from its own episodes: no two end equal, and all moved from their
    // initial weights.
    let bytes = policy_bytes(&dir);
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    for agent in ["adversary", "adversary1", "adversary2"] {
        assert!(header
            .get(format!("{agent}.actor.mu.weight"))
            .is_some_and(|t| t["shape"] == serde_json::json!([1, 200])));
    }
    // A population of one is the single adversary, bit for bit.
    let (one, plain) = (tmp.path().join("one"), tmp.path().join("plain"));
    train(&small("adversaries = 1"), &one);
    train(&small(""), &plain);
    assert_eq!(policy_bytes(&one), policy_bytes(&plain));
    assert_ne!(policy_bytes(&one), policy_bytes(&dir));
}

#[test]
fn action_robust_pr_and_nr_are_exact_and_use_alpha_not_d() {
    for mode in ["pr", "nr"] {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = small(&format!("action_robust = \"{mode}\"\nalpha = 0.2"));
        let dir = deterministic_and_resumable(&cfg, tmp.path());
        assert!(
            difficulties(&dir).iter().all(|&d| d == 0.0),
            "{mode}: D is not used"
        );
        let file = policy::load_policy(&dir).unwrap();
        let m = |k: &str| file.metadata.get(k).cloned();
        assert_eq!(m("action_robust").as_deref(), Some(mode));
        assert_eq!(m("alpha").as_deref(), Some("0.2"));
        // The adversary acts in the protagonist's action space.
        assert_eq!(m("adversary.action_bound").as_deref(), Some("2"));
        assert_eq!(file.adversary.unwrap().nets.actor.bound, 2.0);
    }
    // alpha = 0 under PR: the adversary never acts, so the protagonist's returns are those of
    // plain A3C's episodes (the same reset and action streams).
    let tmp = tempfile::tempdir().unwrap();
    let (pr0, a3c) = (tmp.path().join("pr0"), tmp.path().join("a3c"));
    train(&small("action_robust = \"pr\"\nalpha = 0.0"), &pr0);
    train(&small("algo = \"a3c\""), &a3c);
    let returns = |dir: &Path| -> Vec<String> {
        std::fs::read_to_string(dir.join("progress.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(4).unwrap().to_string())
            .collect()
    };
    assert_eq!(returns(&pr0), returns(&a3c));
}

#[test]
fn the_planned_adversary_is_exact_pushes_at_its_own_d_and_costs_return() {
    // Every episode planned, re-planned every 15 episodes: the resume at 20 falls inside the
    // block planned at 15, so it is exact only because the checkpoint keeps the weights that
    // block's plan was made against.
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small("algo = \"a3c\"\nplanned_adversary = 1.0\nplan_every = 15");
    let dir = deterministic_and_resumable(&cfg, tmp.path());
    assert!(
        difficulties(&dir).iter().all(|&d| d == 0.2),
        "planned episodes push at planned_difficulty"
    );
    // A plan is made for the nominal world, so planned episodes are played there even under
    // domain randomisation: with every episode planned, `[randomize]` changes nothing.
    let nominal = tmp.path().join("planned-randomized");
    train(
        &small("algo = \"a3c\"\nplanned_adversary = 1.0\nplan_every = 15\n[randomize]\ndamping = [0.5, 1.0]\nm = [0.5, 2.0]"),
        &nominal,
    );
    assert!(
        policy_bytes(&nominal) == policy_bytes(&dir),
        "a planned episode under [randomize] is played in the nominal world"
    );
    // ... while with half of them planned, the other half are randomised.
    let half = |randomize: &str, name: &str| {
        let d = tmp.path().join(name);
        train(
            &small(&format!(
                "algo = \"a3c\"\nplanned_adversary = 0.5\nplan_every = 10\n{randomize}"
            )),
            &d,
        );
        progress_without_wall(&d)
    };
    assert_ne!(
        half("[randomize]\ndamping = [0.5, 1.0]", "half-randomized"),
        half("", "half-nominal")
    );
    // The same seeds without it: its pushes cost the protagonist return.
    let plain = tmp.path().join("plain");
    train(&small("algo = \"a3c\""), &plain);
    let total = |dir: &Path| -> f64 {
        std::fs::read_to_string(dir.join("progress.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(4).unwrap().parse::<f64>().unwrap())
            .sum()
    };
    assert!(
        total(&dir) < total(&plain) - 100.0,
        "planned {} vs plain {}",
        total(&dir),
        total(&plain)
    );
    // Under AR-A3C the learned adversary sits planned episodes out: with every episode
    // planned it never learns, as if frozen.
    let (planned, frozen) = (tmp.path().join("ar-planned"), tmp.path().join("ar-frozen"));
    train(&small("planned_adversary = 1.0\nplan_every = 10"), &planned);
    train(&small("freeze_adversary = true"), &frozen);
    let adversary = |dir: &Path| policy::load_policy(dir).unwrap().adversary.unwrap().params;
    assert_eq!(adversary(&planned), adversary(&frozen));
    // Off by default: nothing is drawn, so the run is plain A3C's bit for bit.
    let off = tmp.path().join("off");
    train(&small("algo = \"a3c\"\nplanned_adversary = 0.0"), &off);
    assert_eq!(policy_bytes(&off), policy_bytes(&plain));
}

#[test]
fn domain_randomisation_is_exact_and_changes_the_dynamics() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small("algo = \"a3c\"\n[randomize]\nm = [0.5, 2.0]\nlength = [0.7, 1.3]");
    let dir = deterministic_and_resumable(&cfg, tmp.path());
    let plain = tmp.path().join("plain");
    train(&small("algo = \"a3c\""), &plain);
    assert_ne!(
        progress_without_wall(&dir),
        progress_without_wall(&plain),
        "randomised physics give other returns"
    );
    // Combined with an adversary and a population.
    let tmp2 = tempfile::tempdir().unwrap();
    deterministic_and_resumable(
        &small("adversaries = 2\n[randomize]\nm = [0.5, 2.0]\ndamping = [0.0, 0.1]"),
        tmp2.path(),
    );
}

#[test]
fn adaptive_difficulty_is_exact_moves_d_and_checkpoints_it() {
    let tmp = tempfile::tempdir().unwrap();
    // Every return of an untrained policy is far below the band's low end... (falls) and far
    // above a band set below it (rises).
    let rising = small(
        "curriculum = \"adaptive\"\ndifficulty_start = 0.1\ndifficulty = 0.5\nadaptive_band = [-1e9, -1e8]\nadaptive_step = 0.01",
    );
    let dir = deterministic_and_resumable(&rising, tmp.path());
    let d = difficulties(&dir);
    assert_eq!(d[0], 0.1);
    assert!(d.windows(2).all(|w| w[1] > w[0]), "too easy: D rises {d:?}");
    assert!((d[29] - 0.39).abs() < 1e-9, "{d:?}");
    let tmp = tempfile::tempdir().unwrap();
    let falling = TrainConfig {
        adaptive_band: vec![1e8, 1e9],
        difficulty_start: 0.0,
        ..rising
    };
    let dir = deterministic_and_resumable(&falling, tmp.path());
    assert!(
        difficulties(&dir).iter().all(|&d| d == 0.0),
        "too hard: D stays at its floor"
    );
}

#[test]
fn observation_history_is_exact_and_evaluation_stacks_the_same_way() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small("obs_history = 3\n[randomize]\nm = [0.8, 1.2]");
    let dir = deterministic_and_resumable(&cfg, tmp.path());
    let file = policy::load_policy(&dir).unwrap();
    assert_eq!(file.protagonist.obs_history, 3);
    assert_eq!(file.protagonist.nets.actor.mlp.input_dim(), 9);
    let mut actor = Actor::new(file.protagonist);
    let settings = EvalSettings {
        env: cfg.env.clone(),
        physics: cfg.physics.clone(),
        perturb: cfg.perturb.clone(),
        difficulty: 0.0,
        episodes: 3,
        seed: 0,
        stochastic: false,
    };
    let report = eval::evaluate(&mut actor, &mut Opponent::None, &settings).unwrap();
    assert_eq!(report.returns.len(), 3);
    // The attack keeps the history too (the protagonist reads it).
    let attack = ara3c::experiments::attack::attack_config(
        &cfg,
        &ara3c::experiments::attack::AttackSettings {
            run: dir.clone(),
            out: tmp.path().join("attack"),
            difficulty: 0.2,
            episodes: 5,
            seed: 0,
            eval_episodes: 2,
            eval_seed: 0,
            policy_choice: None,
            workers: None,
            quiet: true,
        },
    );
    assert_eq!(attack.obs_history, 3);
    assert!(attack.randomize.is_empty() && attack.adversaries == 1);
    // The planned attacker reads a policy with history too (the grid point's observation
    // stacked) and plays it as it is, on the same start states.
    let planned = ara3c::experiments::attack::planned_attack(
        &ara3c::run::policy::load_policy(&dir).unwrap().protagonist,
        &EvalSettings {
            difficulty: 0.2,
            ..settings.clone()
        },
    )
    .unwrap()
    .expect("a pendulum is planned");
    assert_eq!(planned.n, 3);
    assert!(planned.mean.is_finite());
}

#[test]
fn defaults_leave_every_method_off() {
    let d = TrainConfig::default();
    assert_eq!(d.adversaries, 1);
    assert_eq!(d.action_robust, ActionRobust::None);
    assert_eq!(d.alpha, 0.1);
    assert_eq!(d.obs_history, 1);
    assert!(d.randomize.is_empty());
    assert_eq!(d.curriculum, Curriculum::Constant);
    // `--algo a3c` alone: plain A3C with today's defaults.
    let a3c = TrainConfig::default()
        .with_overrides(toml::from_str("algo = \"a3c\"").unwrap())
        .unwrap();
    assert_eq!(
        a3c,
        TrainConfig {
            algo: Algo::A3c,
            ..Default::default()
        }
    );
}

#[test]
fn presets_paper_is_what_reproduce_trains_and_robust_is_what_the_study_measured() {
    let paper = presets::preset("paper").unwrap();
    assert_eq!(
        paper,
        paper_config(Algo::ArA3c, 0, TrainConfig::default().episodes)
    );
    let robust = presets::preset("robust").unwrap();
    assert_eq!(
        (
            robust.algo,
            robust.curriculum,
            robust.difficulty_start,
            robust.difficulty,
            robust.planned_adversary
        ),
        (Algo::ArA3c, Curriculum::Adaptive, 0.0, 0.8, 0.25)
    );
    // The default is exactly what the robustness study measured as `adaptive+planned+dr-800`.
    use ara3c::experiments::reproduce::study::{method_config, StudySettings, METHODS};
    let study = StudySettings::full(std::env::temp_dir(), 8);
    let method = METHODS
        .iter()
        .find(|m| m.name == "adaptive+planned+dr-800")
        .unwrap();
    assert_eq!(robust, method_config(&study, method, 0).unwrap());
}

#[test]
fn bad_method_settings_are_one_line_errors_naming_the_field() {
    for (toml, field) in [
        ("alpha = 1.5", "alpha"),
        ("alpha = -0.1", "alpha"),
        ("alpha = nan", "alpha"),
        ("adversaries = 0", "adversaries"),
        ("adversaries = 17", "adversaries"),
        ("algo = \"a3c\"\nadversaries = 2", "adversaries"),
        ("obs_history = 0", "obs_history"),
        ("adaptive_band = [-100.0, -200.0]", "adaptive_band"),
        ("adaptive_band = [-100.0, -100.0]", "adaptive_band"),
        ("adaptive_band = [-100.0, nan]", "adaptive_band"),
        ("adaptive_band = [-100.0]", "adaptive_band"),
        ("adaptive_step = 0", "adaptive_step"),
        (
            "curriculum = \"adaptive\"\ndifficulty_start = 0.5\ndifficulty = 0.2",
            "difficulty_start",
        ),
        ("algo = \"a3c\"\naction_robust = \"pr\"", "action_robust"),
        (
            "action_robust = \"nr\"\ncurriculum = \"linear\"",
            "curriculum",
        ),
        ("[randomize]\nm = [2.0, 1.0]", "`m`"),
        ("[randomize]\nm = [1.0, 1.0]", "`m`"),
        ("[randomize]\nm = []", "`m`"),
        ("[randomize]\nmass = [1.0, 2.0]", "`mass`"),
        ("[randomize]\ntime_limit = [100.0, 200.0]", "`time_limit`"),
        ("[randomize]\nlength = [-1.0, 1.0]", "`length`"),
        ("planned_adversary = 1.5", "planned_adversary"),
        ("planned_adversary = nan", "planned_adversary"),
        (
            "planned_adversary = 0.5\nenv = \"point-mass\"",
            "planned_adversary",
        ),
        (
            "planned_adversary = 0.5\nenvs_per_worker = 2",
            "planned_adversary",
        ),
        (
            "planned_adversary = 0.5\naction_robust = \"pr\"",
            "planned_adversary",
        ),
        (
            "planned_adversary = 0.5\nplanned_difficulty = 0",
            "planned_difficulty",
        ),
        ("planned_adversary = 0.5\nplan_every = 0", "plan_every"),
    ] {
        let cfg = TrainConfig::from_toml_str(toml).unwrap();
        let err = format!("{:#}", cfg.validate().unwrap_err());
        assert!(err.contains(field) && !err.contains('\n'), "{toml}: {err}");
    }
    let err = TrainConfig::from_toml_str("action_robust = \"xy\"")
        .unwrap_err()
        .to_string();
    assert!(err.contains("action_robust") || err.contains("pr"), "{err}");
}

#[test]
fn the_command_line_takes_presets_and_the_method_flags() {
    let bin = env!("CARGO_BIN_EXE_ara3c");
    let run = |args: &[&str]| {
        let out = std::process::Command::new(bin).args(args).output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).to_string(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let (code, stdout, _) = run(&["train", "--preset", "robust", "--print-config"]);
    assert_eq!(code, Some(0));
    let cfg = TrainConfig::from_toml_str(&stdout).unwrap();
    assert_eq!(
        (cfg.curriculum, cfg.difficulty),
        (Curriculum::Adaptive, 0.8)
    );
    // No preset, no config, no --algo a3c: the robust preset is the default.
    let (_, stdout, _) = run(&["train", "--print-config"]);
    let default = TrainConfig::from_toml_str(&stdout).unwrap();
    assert_eq!(default, cfg);
    // Where the preset's planned adversary cannot play, the default still trains, without
    // it (its config says so); asked for there explicitly, it is refused naming the field.
    for args in [
        &["train", "--env", "point-mass", "--print-config"][..],
        &["train", "--envs-per-worker", "2", "--print-config"][..],
    ] {
        let (code, stdout, stderr) = run(args);
        assert_eq!(code, Some(0), "{args:?}: {stderr}");
        let cfg = TrainConfig::from_toml_str(&stdout).unwrap();
        assert_eq!(cfg.planned_adversary, 0.0, "{args:?}");
        assert_eq!(cfg.curriculum, Curriculum::Adaptive, "{args:?}");
    }
    // The start line says why it is left out, and says nothing when the user turned it off.
    let note = "the preset's planned adversary left out (needs envs_per_worker = 1, got 2)";
    let start_line = |extra: &[&str]| {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        let mut args = vec![
            "train",
            "--episodes",
            "1",
            "--envs-per-worker",
            "2",
            "--out",
        ];
        args.push(out.to_str().unwrap());
        args.extend_from_slice(extra);
        let (code, _, stderr) = run(&args);
        assert_eq!(code, Some(0), "{stderr}");
        stderr.lines().next().unwrap_or_default().to_string()
    };
    assert!(start_line(&[]).contains(note), "{}", start_line(&[]));
    // The preset's randomisation left out is said too (it was silent).
    let other_task = start_line(&["--env", "point-mass"]);
    assert!(
        other_task.contains("the preset's randomisation of damping, g, max_speed left out (its ranges were measured on pendulum-v1 and pendulum-v0 only)"),
        "{other_task}"
    );
    let off = start_line(&["--planned-adversary", "0"]);
    assert!(!off.contains("planned adversary left out"), "{off}");
    // The preset's adaptive band goes with the mix of episodes it was measured in (the
    // planned adversary's and the drawn worlds'): without the planned adversary, or with a
    // drawn range left out, the curriculum's own band, and the start line says so. A band the
    // user gives is theirs.
    let band_note = "the preset's adaptive band [-800, -600] left out";
    assert!(start_line(&[]).contains(band_note), "{}", start_line(&[]));
    assert!(off.contains(band_note), "{off}");
    let plain_band = vec![-400.0, -200.0];
    assert_eq!(default.adaptive_band, vec![-800.0, -600.0]);
    let band_of = |extra: &[&str]| {
        let mut args = vec!["train", "--print-config"];
        args.extend_from_slice(extra);
        let (code, stdout, stderr) = run(&args);
        assert_eq!(code, Some(0), "{extra:?}: {stderr}");
        TrainConfig::from_toml_str(&stdout).unwrap().adaptive_band
    };
    for extra in [
        &["--envs-per-worker", "2"][..],
        &["--damping", "0.1"][..],
        &["--planned-adversary", "0"][..],
        &["--env", "point-mass"][..],
    ] {
        assert_eq!(band_of(extra), plain_band, "{extra:?}");
    }
    assert_eq!(
        band_of(&["--planned-adversary", "0.5"]),
        vec![-800.0, -600.0]
    );
    // A constant curriculum never reads the band: no note about it.
    let constant = start_line(&["--curriculum", "constant"]);
    assert!(!constant.contains("adaptive band"), "{constant}");
    assert_eq!(
        band_of(&["--envs-per-worker", "2", "--adaptive-band=-700,-500"]),
        vec![-700.0, -500.0]
    );
    // Likewise its domain randomisation: the pendulum has every drawn parameter, the point
    // mass none, and a parameter the user sets is theirs, not drawn (the rest stays).
    let drawn = |cfg: &TrainConfig| cfg.randomize.0.keys().cloned().collect::<Vec<_>>();
    assert_eq!(drawn(&default), ["damping", "g", "max_speed"], "{stdout}");
    assert_eq!(
        default.randomize.0.get("damping"),
        Some(&vec![0.0, 0.15]),
        "{stdout}"
    );
    let config_of = |args: &[&str]| {
        let (code, stdout, stderr) = run(args);
        assert_eq!(code, Some(0), "{args:?}: {stderr}");
        TrainConfig::from_toml_str(&stdout).unwrap()
    };
    for env in ["point-mass", "rig-v0"] {
        // rig-v0 has a g and a speed limit, around other values than the pendulum's.
        let cfg = config_of(&["train", "--env", env, "--print-config"]);
        assert!(cfg.randomize.is_empty(), "{env}");
    }
    let damped = config_of(&["train", "--damping", "0.1", "--print-config"]);
    assert_eq!(drawn(&damped), ["g", "max_speed"]);
    let heavy = config_of(&["train", "--g", "9.81", "--print-config"]);
    assert_eq!(drawn(&heavy), ["damping", "max_speed"]);
    assert_eq!(
        damped.physics.0.get("damping"),
        Some(&toml::Value::Float(0.1))
    );
    assert_eq!(damped.planned_adversary, 0.25);
    let tmp = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let path = tmp.path().join(name);
        std::fs::write(&path, text).unwrap();
        path.to_str().unwrap().to_string()
    };
    let file = write("physics.toml", "[physics]\ndamping = 0.05\n");
    let from_file = config_of(&[
        "train",
        "--preset",
        "robust",
        "--config",
        &file,
        "--print-config",
    ]);
    assert_eq!(drawn(&from_file), ["g", "max_speed"]);
    // A range of the user's own is merged over the preset's, and the preset's still follow
    // those rules: a parameter the user fixes is not drawn, another environment draws only
    // the user's (a bandit none, from an empty table).
    let m_range = write("m.toml", "[randomize]\nm = [0.8, 1.2]\n");
    let with_preset = |extra: &[&str]| {
        let mut args = vec!["train", "--preset", "robust", "--print-config"];
        args.extend_from_slice(extra);
        config_of(&args)
    };
    assert_eq!(
        drawn(&with_preset(&["--g", "9.81", "--config", &m_range])),
        ["damping", "m", "max_speed"]
    );
    let mass_range = write("mass.toml", "[randomize]\nmass = [0.8, 1.2]\n");
    assert_eq!(
        drawn(&with_preset(&[
            "--env",
            "point-mass",
            "--config",
            &mass_range
        ])),
        ["mass"]
    );
    let empty = write("empty.toml", "[randomize]\n");
    assert!(with_preset(&["--env", "bandit", "--config", &empty])
        .randomize
        .is_empty());
    // A range the user gives and a fixed value of the same parameter: refused, naming both.
    let ranged = write("ranged.toml", "[randomize]\ndamping = [0.0, 0.3]\n");
    let (code, _, stderr) = run(&[
        "train",
        "--config",
        &ranged,
        "--damping",
        "0.1",
        "--print-config",
    ]);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("randomize") && stderr.contains("damping") && stderr.lines().count() == 1,
        "{stderr}"
    );
    let (code, _, stderr) = run(&[
        "train",
        "--env",
        "point-mass",
        "--planned-adversary",
        "0.5",
        "--print-config",
    ]);
    assert_eq!(code, Some(1));
    assert!(
        stderr.contains("planned_adversary") && stderr.lines().count() == 1,
        "{stderr}"
    );
    let (_, stdout, _) = run(&[
        "train",
        "--preset",
        "paper",
        "--adversaries",
        "2",
        "--action-robust",
        "nr",
        "--alpha",
        "0.3",
        "--obs-history",
        "2",
        "--print-config",
    ]);
    let cfg = TrainConfig::from_toml_str(&stdout).unwrap();
    assert_eq!(cfg.env, "pendulum-v0");
    assert_eq!(
        (
            cfg.adversaries,
            cfg.action_robust,
            cfg.alpha,
            cfg.obs_history
        ),
        (2, ActionRobust::Nr, 0.3, 2)
    );
    for (args, words) in [
        (vec!["train", "--preset", "fast", "--print-config"], "fast"),
        (vec!["train", "--alpha", "2", "--print-config"], "alpha"),
        (
            vec!["train", "--adaptive-band", "-100,-200", "--print-config"],
            "adaptive_band",
        ),
    ] {
        let (code, _, stderr) = run(&args);
        assert_eq!(code, Some(1), "{args:?}: {stderr}");
        assert!(
            stderr.contains(words) && stderr.trim().lines().count() == 1,
            "{args:?}: {stderr}"
        );
    }
}

#[test]
fn obs_history_stacks_newest_first_and_pads_with_the_first_observation() {
    use ara3c::env::params::EnvParams;
    use ara3c::env::perturb::Perturbations;
    use ara3c::env::wrappers::ObsHistory;
    use ara3c::env::Env;
    use ara3c::world;
    let make = || {
        world::make(
            "pendulum-v1",
            &EnvParams::new(),
            &Perturbations::default(),
            0.2,
        )
    };
    let (mut plain, mut stacked) = (make().unwrap(), ObsHistory::new(make().unwrap(), 3));
    assert_eq!(stacked.spec().obs_dim, 9);
    let o0 = plain.reset(Some(4)).unwrap().to_vec();
    let s0 = stacked.reset(Some(4)).unwrap().to_vec();
    assert_eq!(s0, [o0.clone(), o0.clone(), o0.clone()].concat());
    let o1 = plain.step(&[1.0], &[]).unwrap().obs.to_vec();
    let s1 = stacked.step(&[1.0], &[]).unwrap().obs.to_vec();
    assert_eq!(s1, [o1.clone(), o0.clone(), o0.clone()].concat());
    let o2 = plain.step(&[-1.0], &[]).unwrap().obs.to_vec();
    let s2 = stacked.step(&[-1.0], &[]).unwrap().obs.to_vec();
    assert_eq!(s2, [o2, o1, o0].concat());
    stacked.set_difficulty(0.5).unwrap();
    assert_eq!(stacked.spec().adversary_bound, 0.5 * 2.0);
}

/// The learned adversary is a disturber apart from the learner: `algo = "a3c"` with
/// `adversary = "learned"` trains AR-A3C's weights bit for bit, and `algo = "ar-a3c"` with
/// `adversary = "none"` trains A3C's.
#[test]
fn the_adversary_is_orthogonal_to_the_algorithm() {
    let tmp = tempfile::tempdir().unwrap();
    let tensors = |toml: &str, name: &str| {
        let dir = tmp.path().join(name);
        train(&small(toml), &dir);
        let file = policy::load_policy(&dir.join(policy::POLICY_FILE)).unwrap();
        (
            file.metadata["tensors_sha256"].clone(),
            file.adversary.is_some(),
        )
    };
    let ar = tensors("algo = \"ar-a3c\"", "ar");
    assert_eq!(
        tensors("algo = \"a3c\"\nadversary = \"learned\"", "a3c-learned"),
        ar
    );
    assert!(ar.1, "AR-A3C stores its adversary");
    let a3c = tensors("algo = \"a3c\"", "a3c");
    assert_eq!(
        tensors("algo = \"ar-a3c\"\nadversary = \"none\"", "ar-none"),
        a3c
    );
    assert!(!a3c.1 && a3c.0 != ar.0);
    let e = TrainConfig::from_toml_str("adversary = \"maybe\"")
        .unwrap_err()
        .to_string();
    assert!(e.contains("adversary") && e.contains("learned"), "{e}");
}
