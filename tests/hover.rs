//! The hovering mass (`hover-3d`): a task with a 3-D action on an asymmetric box (the lift only
//! pushes up, `low != -high`) and a 3-D adversary, added the documented way (one file, its `mod`
//! line, one registry line). Its physics, the box played in [-1, 1] and mapped onto the task's
//! units the same way in training and in every player, A3C training under each disturber, and
//! eval, attack and sweep on it.

mod common;
use ara3c::config::TrainConfig;
use ara3c::env::params::EnvParams;
use ara3c::env::perturb::Perturbations;
use ara3c::experiments::eval::{self, EvalSettings, Opponent};
use ara3c::run::policy::{self, Actor};
use ara3c::run::{self, RunOptions};
use ara3c::world;
use common::*;
use std::path::Path;
use std::sync::atomic::AtomicBool;

const NAME: &str = "hover-3d";

#[test]
fn the_box_is_asymmetric_and_the_physics_is_the_documented_one() {
    let spec = world::spec(NAME, &EnvParams::new()).unwrap();
    assert_eq!(
        (spec.obs_dim, spec.action_dim, spec.adversary_dim),
        (6, 3, 3)
    );
    assert_eq!(spec.action.low, vec![-4.0, -4.0, 0.0]);
    assert_eq!(spec.action.high, vec![4.0, 4.0, 19.62]);
    // An asymmetric box: policies act in [-1, 1].
    assert_eq!(spec.action_bound(), 1.0);
    let mut env = world::make(NAME, &EnvParams::new(), &Perturbations::default(), 0.5).unwrap();
    assert_eq!(env.spec().adversary_bound, 2.0);
    // At rest at the origin with the hover thrust: it stays there, exactly, and costs nothing.
    env.set_state(&[0.0; 6]).unwrap();
    let s = env.step(&[0.0, 0.0, 9.81], &[0.0, 0.0, 0.0]).unwrap();
    assert_eq!(s.obs, &[0.0; 6]);
    assert_eq!(s.reward, 0.0);
    // The box clips (no pulling down: lift ≥ 0), the wind is bounded per axis by D·max_wind.
    env.set_state(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
    let s = env.step(&[9.0, -9.0, -5.0], &[-7.0, 0.5, 7.0]).unwrap();
    assert_eq!(s.applied_protagonist, &[4.0, -4.0, 0.0]);
    assert_eq!(s.applied_adversary, &[-2.0, 0.5, 2.0]);
    // Semi-implicit Euler along x: v += (f + wind − drag v)/m · dt, then x += v dt.
    let vx = (4.0 - 2.0) * 0.05;
    assert!((s.obs[3] - vx).abs() < 1e-15 && (s.obs[0] - (1.0 + vx * 0.05)).abs() < 1e-15);
    // An external force is 3-D; a scalar one is refused, naming the length.
    env.set_external_force(&[0.0, 0.0, 1.0]).unwrap();
    let e = env.set_external_force(&[1.0]).unwrap_err().to_string();
    assert!(e.contains('3') && e.contains('1'), "{e}");
    // Leaving the ball of radius `bounds` terminates the episode.
    env.set_state(&[4.99, 0.0, 0.0, 10.0, 0.0, 0.0]).unwrap();
    assert!(env.step(&[0.0, 0.0, 9.81], &[]).unwrap().terminated);
    let mut bad = EnvParams::new();
    bad.set("max_lift", -1.0);
    let e = world::spec(NAME, &bad).unwrap_err().to_string();
    assert!(e.contains("max_lift"), "{e}");
}

fn config(algo: &str, extra: &str) -> TrainConfig {
    let toml = format!("env = \"{NAME}\"\nalgo = \"{algo}\"\n{extra}");
    let cfg = TrainConfig::from_toml_str(&toml).unwrap();
    let cfg = TrainConfig {
        episodes: 800,
        workers: 1,
        seed: 3,
        lr_schedule: ara3c::config::LrSchedule::Constant,
        ..cfg
    };
    cfg.validate().unwrap();
    cfg
}

fn train(cfg: &TrainConfig, dir: &Path) {
    let opts = RunOptions {
        out: dir.to_path_buf(),
        quiet: true,
        ..Default::default()
    };
    run::train_run(cfg.clone(), &opts, &AtomicBool::new(false)).unwrap();
}

/// The mean clean return of a run's policy over 20 episodes.
fn clean_return(dir: &Path) -> f64 {
    let file = policy::load_policy(&dir.join(policy::POLICY_FILE)).unwrap();
    let mut actor = Actor::new(file.protagonist);
    let settings = EvalSettings {
        env: NAME.into(),
        physics: EnvParams::new(),
        perturb: Perturbations::default(),
        difficulty: 0.0,
        episodes: 20,
        seed: 11,
        stochastic: false,
    };
    eval::evaluate(&mut actor, &mut Opponent::None, &settings)
        .unwrap()
        .stats
        .mean
}

#[test]
fn a3c_learns_to_hover_under_every_disturber() {
    let tmp = tempfile::tempdir().unwrap();
    // Untrained: the initial policy (one episode of learning), the yardstick.
    let start = tmp.path().join("start");
    train(
        &TrainConfig {
            episodes: 1,
            ..config("a3c", "")
        },
        &start,
    );
    let untrained = clean_return(&start);
    let mut learned = vec![];
    let mut weights = vec![];
    for (name, algo, extra) in [
        ("none", "a3c", ""),
        ("learned", "ar-a3c", "difficulty = 0.2"),
        ("population", "ar-a3c", "difficulty = 0.2\nadversaries = 2"),
        ("nr-mdp", "ar-a3c", "action_robust = \"nr\"\nalpha = 0.1"),
        (
            "randomisation",
            "a3c",
            "[randomize]\nmass = [0.7, 1.4]\ndrag = [0.2, 1.0]",
        ),
    ] {
        let dir = tmp.path().join(name);
        let cfg = config(algo, extra);
        train(&cfg, &dir);
        let file = policy::load_policy(&dir.join(policy::POLICY_FILE)).unwrap();
        // The box is recorded and the protagonist plays on it.
        assert_eq!(file.metadata["action_low"], "-4,-4,0", "{name}");
        assert_eq!(file.metadata["action_high"], "4,4,19.62", "{name}");
        assert_eq!(file.protagonist.nets.actor.bound, 1.0, "{name}");
        assert_eq!(file.adversary.is_some(), algo == "ar-a3c", "{name}");
        let r = clean_return(&dir);
        eprintln!("{name}: clean return {r:.3} (untrained {untrained:.1})");
        learned.push((name, r));
        weights.push(file.metadata["tensors_sha256"].clone());
    }
    // Each disturber changed what was learned (same seed, one worker: only it differs).
    let distinct: std::collections::BTreeSet<&String> = weights.iter().collect();
    assert_eq!(distinct.len(), weights.len(), "{weights:?}");
    // Hovering: at least 90 % of the untrained policy's cost gone, under every disturber (at
    // 800 episodes each is near −7 to −30; the untrained policy about −630).
    for (name, r) in learned {
        assert!(
            r > 0.1 * untrained,
            "{name}: {r:.1} did not learn to hover (untrained {untrained:.1})"
        );
    }
}

#[test]
fn a_policy_on_the_box_acts_in_the_tasks_units() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    train(
        &TrainConfig {
            episodes: 3,
            ..config("a3c", "")
        },
        &dir,
    );
    let file = policy::load_policy(&dir.join(policy::POLICY_FILE)).unwrap();
    let boxed = file
        .protagonist
        .action
        .clone()
        .expect("an asymmetric box rescales");
    let mut actor = Actor::new(file.protagonist.clone());
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
    let (mut lifts, mut out) = (vec![], [0.0; 3]);
    for i in 0..200 {
        let obs: Vec<f64> = (0..6)
            .map(|k| ((i * 7 + k) as f64 * 0.37).sin() * 3.0)
            .collect();
        actor.act(&obs, Some(&mut rng), &mut out);
        for k in 0..3 {
            assert!(out[k] >= boxed.low[k] && out[k] <= boxed.high[k], "{out:?}");
        }
        lifts.push(out[2]);
    }
    // Sampled actions cover the lift's range around hover, not [-1, 1].
    let mean = lifts.iter().sum::<f64>() / lifts.len() as f64;
    assert!(mean > 3.0 && mean < 17.0, "mean lift {mean}");
    assert!(lifts.iter().any(|&l| l > 1.5), "{lifts:?}");
}

#[test]
fn eval_attack_and_sweep_run_on_the_hovering_mass() {
    let tmp = tempfile::tempdir().unwrap();
    let p = |name: &str| tmp.path().join(name).to_str().unwrap().to_string();
    let run = p("run");
    ok(&[
        "train",
        "--env",
        NAME,
        "--algo",
        "ar-a3c",
        "--episodes",
        "20",
        "--quiet",
        "--out",
        &run,
    ]);
    let out = ok(&[
        "eval",
        "--policy",
        &run,
        "--episodes",
        "3",
        "--adversary",
        "own",
        "--obs-delay",
        "1",
    ]);
    assert!(out.contains(NAME) && out.contains("return: mean"), "{out}");
    // Under gravity past the lift the mass falls out of the bounds: every episode ends early,
    // and since the rewards are costs the shorter episodes flatter the return, which eval says.
    let o = ara3c(&["eval", "--policy", &run, "--episodes", "3", "--g", "30"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("3 of 3 terminated early"),
        "{}",
        stdout(&o)
    );
    assert!(
        stderr(&o).contains("warning: 3 of 3 episodes terminated early"),
        "{}",
        stderr(&o)
    );
    let json = ok(&[
        "eval",
        "--policy",
        &run,
        "--episodes",
        "3",
        "--g",
        "30",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["terminated_early"], 3, "{json}");
    assert!(v["lengths"][0].as_u64().unwrap() < 200, "{json}");
    // An impact is a 3-D force on this task; a torque (one value) is refused in one line.
    ok(&[
        "eval",
        "--policy",
        &run,
        "--episodes",
        "2",
        "--impact",
        "0,0,-20@50:5",
    ]);
    let o = ara3c(&[
        "eval",
        "--policy",
        &run,
        "--episodes",
        "2",
        "--impact",
        "6@50:5",
    ]);
    assert_clear_error(&o, "external force");
    let out = ok(&[
        "attack",
        "--policy",
        &run,
        "--episodes",
        "20",
        "--eval-episodes",
        "3",
        "--quiet",
        "--out",
        &p("attack"),
    ]);
    assert!(out.contains("return"), "{out}");
    ok(&[
        "sweep",
        "--policy",
        &run,
        "--param",
        "mass=0.5:2:3",
        "--episodes",
        "2",
        "--quiet",
        "--out",
        &p("sweep"),
    ]);
    let csv = std::fs::read_to_string(tmp.path().join("sweep/sweep.csv")).unwrap();
    assert!(
        csv.starts_with("policy,group,mass,") && csv.lines().count() == 4,
        "{csv}"
    );
    // The card, from the task's profile (no oracle plans this task: no worst gap).
    let out = ok(&[
        "robustness",
        "--policy",
        &run,
        "--episodes",
        "2",
        "--attack-episodes",
        "10",
        "--quiet",
        "--out",
        &p("card"),
    ]);
    let md = std::fs::read_to_string(tmp.path().join("card/card.md")).unwrap();
    assert!(
        md.contains("hover-3d") && md.contains("No oracle plans"),
        "{md}\n{out}"
    );
    let csv = std::fs::read_to_string(tmp.path().join("card/conditions.csv")).unwrap();
    assert!(csv.contains(",drag,") && csv.contains(",impulse,"), "{csv}");
}

/// A copy of the policy file `src` with its metadata changed by `edit` (its metadata checksum
/// dropped, as another tool's edit would: an edit under the checksum is refused for that
/// alone, see below).
fn with_metadata(
    src: &Path,
    dst: &Path,
    edit: impl FnOnce(&mut std::collections::HashMap<String, String>),
) {
    let bytes = std::fs::read(src).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    meta.remove(policy::METADATA_CHECKSUM_KEY);
    edit(&mut meta);
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = st.tensors();
    std::fs::write(dst, safetensors::serialize(views, Some(meta)).unwrap()).unwrap();
}

#[test]
fn a_box_that_does_not_fit_the_policy_is_refused_and_an_impact_before_the_run_opens() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let r = run.to_str().unwrap();
    ok(&[
        "train",
        "--env",
        NAME,
        "--algo",
        "a3c",
        "--episodes",
        "3",
        "--quiet",
        "--out",
        r,
    ]);
    let src = run.join(policy::POLICY_FILE);
    let bad = tmp.path().join("bad.safetensors");
    let b = bad.to_str().unwrap();
    for (edit, needle) in [
        (
            Box::new(|m: &mut std::collections::HashMap<String, String>| {
                m.insert("action_low".into(), "-4,0".into());
                m.insert("action_high".into(), "4,19.62".into());
            }) as Box<dyn FnOnce(&mut _)>,
            "have 2 value(s), but the protagonist writes 3",
        ),
        (
            Box::new(|m: &mut std::collections::HashMap<String, String>| {
                m.remove("action_high");
            }),
            "`action_high` is missing",
        ),
        (
            Box::new(|m: &mut std::collections::HashMap<String, String>| {
                m.insert("action_low".into(), "-4,-4,-1e308".into());
                m.insert("action_high".into(), "4,4,1e308".into());
            }),
            "finite range",
        ),
    ] {
        with_metadata(&src, &bad, edit);
        for cmd in [
            vec!["eval", "--policy", b, "--episodes", "1"],
            vec!["export", "--policy", b, "--onnx", "/dev/null"],
        ] {
            assert_clear_error(&ara3c(&cmd), needle);
        }
    }
    // An edit under the metadata checksum (here the activation) is refused for what it is.
    let bytes = std::fs::read(&src).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    assert!(meta.contains_key(policy::METADATA_CHECKSUM_KEY));
    meta.insert("activation".into(), "tanh".into());
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    std::fs::write(
        &bad,
        safetensors::serialize(st.tensors(), Some(meta)).unwrap(),
    )
    .unwrap();
    assert_clear_error(
        &ara3c(&["eval", "--policy", b, "--episodes", "1"]),
        "metadata does not match its checksum",
    );
    // An impact of the wrong dimension is refused before the run directory exists.
    let fresh = tmp.path().join("fresh");
    let o = ara3c(&[
        "train",
        "--env",
        NAME,
        "--episodes",
        "3",
        "--impact",
        "6@50:5",
        "--quiet",
        "--out",
        fresh.to_str().unwrap(),
    ]);
    assert_clear_error(&o, "takes an external force of 3");
    assert!(!fresh.exists(), "a refused run left {}", fresh.display());
}
