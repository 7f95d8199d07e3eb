//! `ara3c export --onnx`: the exported model, checked by ONNX's own checker and run in
//! onnxruntime (in the shared test venv), gives ara3c's own actions to 1e-5 on 1000
//! observations, for each hidden-layer activation, with and without an observation history,
//! deterministic (`action`) and stochastic (`mu`, `sigma`). ara3c's side is its library's
//! `Actor::act`, what `ara3c eval` plays, at every kernel level this CPU runs.

use ara3c::nn::{with_kernels, Kernels, Workspace};
use ara3c::run::policy::{load_policy, Actor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::process::Command;

mod common;
use common::{ara3c, ok, stderr};

const N: usize = 1000;
const TOLERANCE: f32 = 1e-5;

/// 1000 pendulum observations (cos θ, sin θ, θ̇ per stacked step): θ over the circle, θ̇ over
/// the task's ±8 rad/s, and every tenth row ten times larger, to drive the hidden units and
/// tanh into saturation.
fn observations(obs_dim: usize) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut obs = Vec::with_capacity(N * obs_dim);
    for row in 0..N {
        let scale = if row % 10 == 9 { 10.0 } else { 1.0 };
        for _ in 0..obs_dim / 3 {
            let theta: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let thetadot: f64 = rng.random_range(-8.0..8.0);
            obs.extend([theta.cos(), theta.sin(), thetadot].map(|x| x * scale));
        }
    }
    obs
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// Runs each model in onnxruntime on `obs` (one Python process for all); returns, per model,
/// its description and its outputs in order.
fn run_onnx(
    models: &[&Path],
    obs: &[f64],
    obs_dim: usize,
) -> Vec<(serde_json::Value, Vec<Vec<f32>>)> {
    let dir = models[0].parent().unwrap();
    let obs_file = dir.join("obs.f32");
    let bytes: Vec<u8> = obs.iter().flat_map(|&x| (x as f32).to_le_bytes()).collect();
    std::fs::write(&obs_file, bytes).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/onnx_run.py");
    let out = Command::new(common::python::python())
        .arg(&script)
        .arg(&obs_file)
        .args([N.to_string(), obs_dim.to_string()])
        .args(models)
        .output()
        .expect("run onnx_run.py");
    assert!(
        out.status.success(),
        "onnx_run.py failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(report.len(), models.len());
    models
        .iter()
        .zip(report)
        .map(|(model, info)| {
            let outputs = info["outputs"]
                .as_array()
                .unwrap()
                .iter()
                .map(|name| {
                    let mut path = model.as_os_str().to_owned();
                    path.push(format!(".{}", name.as_str().unwrap()));
                    read_f32(Path::new(&path))
                })
                .collect();
            (info, outputs)
        })
        .collect()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Trains a short run with `flags`, exports it both ways and compares with ara3c's actions.
fn check(name: &str, flags: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join(name);
    let run_s = run.to_str().unwrap();
    let mut args = vec!["train", "--out", run_s, "--workers", "1", "--quiet"];
    // PPO trains by steps (its flags give them); the A3C cases by episodes.
    if !flags.contains(&"ppo") {
        args.extend(["--episodes", "20"]);
    }
    args.extend(flags);
    ok(&args);
    let policy = load_policy(&run).unwrap();
    let obs_dim = policy.protagonist.nets.actor.mlp.input_dim();
    let bound = policy.protagonist.nets.actor.bound as f32;
    let obs = observations(obs_dim);

    let (model, stochastic) = (
        tmp.path().join("policy.onnx"),
        tmp.path().join("stochastic.onnx"),
    );
    let said = ok(&[
        "export",
        "--policy",
        run_s,
        "--onnx",
        model.to_str().unwrap(),
    ]);
    assert!(said.contains("opset 13"), "{said}");
    ok(&[
        "export",
        "--policy",
        run_s,
        "--onnx",
        stochastic.to_str().unwrap(),
        "--stochastic",
    ]);
    let mut results = run_onnx(&[&model, &stochastic], &obs, obs_dim).into_iter();
    let (info, outputs) = results.next().unwrap();

    // Deterministic: `action`, against `Actor::act` with no noise (what eval plays).
    assert_eq!(info["inputs"][0][0], "obs", "{info}");
    assert_eq!(info["inputs"][0][1][1], obs_dim, "{info}");
    assert_eq!(info["outputs"], serde_json::json!(["action"]), "{info}");
    assert_eq!(
        info["shapes"]["action"],
        serde_json::json!([N, 1]),
        "{info}"
    );
    assert_eq!(info["opset"], serde_json::json!([["", 13]]), "{info}");
    assert_eq!(info["metadata"]["env"], "pendulum-v1", "{info}");
    assert_eq!(
        info["metadata"]["obs_history"],
        (obs_dim / 3).to_string(),
        "{info}"
    );
    let onnx_action = &outputs[0];
    for level in Kernels::available_levels() {
        let ours: Vec<f32> = with_kernels(level, || {
            let mut actor = Actor::new(policy.protagonist.clone());
            let mut a = [0.0f64];
            obs.chunks_exact(obs_dim)
                .map(|o| {
                    actor.act(o, None, &mut a);
                    a[0] as f32
                })
                .collect()
        });
        let d = max_diff(&ours, onnx_action);
        assert!(d <= TOLERANCE, "{name}, {level} kernels: max |diff| {d}");
        // The check means something: the actions spread over the range.
        let (lo, hi) = ours
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        assert!(
            hi - lo > 0.1 * bound,
            "{name}: actions span only [{lo}, {hi}]"
        );
        assert!(ours.iter().all(|a| a.abs() <= bound));
    }

    // Stochastic: `mu` and `sigma`, against the actor's own head.
    let (info, outputs) = results.next().unwrap();
    assert_eq!(
        info["outputs"],
        serde_json::json!(["mu", "sigma"]),
        "{info}"
    );
    let actor = &policy.protagonist.nets.actor;
    let params = &policy.protagonist.params.actor;
    for level in Kernels::available_levels() {
        let (mu, sigma) = with_kernels(level, || {
            let mut ws = Workspace::new(&actor.mlp);
            let (mut m, mut s) = ([0.0f32], [0.0f32]);
            let (mut mus, mut sigmas) = (vec![], vec![]);
            for o in obs.chunks_exact(obs_dim) {
                // The networks read the observation through the policy's normaliser, if any.
                let mut o32 = Vec::with_capacity(obs_dim);
                match &policy.protagonist.params.obs_norm {
                    Some(n) => n.normalize_into(o, &mut o32),
                    None => o32.extend(o.iter().map(|&x| x as f32)),
                }
                let o = o32;
                actor.act(params, &o, &mut ws, &mut m, &mut s);
                mus.push(m[0]);
                sigmas.push(s[0]);
            }
            (mus, sigmas)
        });
        let (dm, ds) = (max_diff(&mu, &outputs[0]), max_diff(&sigma, &outputs[1]));
        assert!(
            dm <= TOLERANCE && ds <= TOLERANCE,
            "{name}, {level} kernels: max |diff| mu {dm}, sigma {ds}"
        );
        assert!(sigma.iter().all(|&s| s > 0.0));
    }
}

#[test]
fn onnx_matches_ara3c_relu6_default() {
    check("relu6", &[]);
}

#[test]
fn onnx_matches_ara3c_tanh_two_layers_with_history() {
    check(
        "tanh",
        &[
            "--activation",
            "tanh",
            "--actor-hidden",
            "64,32",
            "--obs-history",
            "2",
        ],
    );
}

#[test]
fn onnx_matches_ara3c_relu_without_hidden_layers_a3c() {
    check(
        "relu",
        &[
            "--algo",
            "a3c",
            "--activation",
            "relu",
            "--actor-hidden",
            "none",
        ],
    );
}

/// PPO's policy: a linear head with a free log σ, read through its observation normaliser,
/// which the exported graph holds (the model reads the raw observation).
#[test]
fn onnx_matches_ara3c_ppo_with_its_observation_normaliser() {
    check("ppo", &["--algo", "ppo", "--steps", "20480"]);
}

#[test]
fn export_refuses_bad_input_in_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let run_s = run.to_str().unwrap();
    ok(&["train", "--out", run_s, "--episodes", "2", "--quiet"]);
    let good = tmp.path().join("p.onnx");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![
                tmp.path().join("missing").display().to_string(),
                good.display().to_string(),
            ],
            "cannot read policy",
        ),
        (
            vec![
                run.join("checkpoint.safetensors").display().to_string(),
                good.display().to_string(),
            ],
            "not a valid ara3c policy",
        ),
        (
            vec![
                run_s.to_string(),
                tmp.path().join("p.txt").display().to_string(),
            ],
            "must end in .onnx",
        ),
        (
            vec![
                run_s.to_string(),
                tmp.path().join("no/such/dir/p.onnx").display().to_string(),
            ],
            "cannot write",
        ),
    ];
    for (args, expected) in cases {
        let o = ara3c(&["export", "--policy", &args[0], "--onnx", &args[1]]);
        let err = stderr(&o);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(
            err.contains(expected) && err.trim().lines().count() == 1 && !err.contains("panicked"),
            "{args:?}: {err}"
        );
    }
    // --policy-choice best without best.safetensors names the fix.
    let o = ara3c(&[
        "export",
        "--policy",
        run_s,
        "--policy-choice",
        "best",
        "--onnx",
        good.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("--eval-every"),
        "{}",
        stderr(&o)
    );
    assert!(!good.exists(), "no file is left by a failed export");
}

/// On an asymmetric action box (`hover-3d`: the lift in [0, max_lift]) the model's `action` is
/// on the box, as `Actor::act` plays it: the policy's [-1, 1] mapped affinely.
#[test]
fn onnx_maps_the_action_onto_an_asymmetric_box() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("hover");
    let run_s = run.to_str().unwrap();
    ok(&[
        "train",
        "--env",
        "hover-3d",
        "--out",
        run_s,
        "--episodes",
        "20",
        "--workers",
        "1",
        "--quiet",
    ]);
    let policy = load_policy(&run).unwrap();
    let boxed = policy.protagonist.action.clone().expect("the box rescales");
    let model = tmp.path().join("policy.onnx");
    ok(&[
        "export",
        "--policy",
        run_s,
        "--onnx",
        model.to_str().unwrap(),
    ]);
    // Positions and velocities of a few metres (per second), some ten times larger.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let obs: Vec<f64> = (0..N * 6)
        .map(|i| rng.random_range(-3.0..3.0) * if (i / 6) % 10 == 9 { 10.0 } else { 1.0 })
        .collect();
    let (info, outputs) = run_onnx(&[&model], &obs, 6).into_iter().next().unwrap();
    assert_eq!(
        info["shapes"]["action"],
        serde_json::json!([N, 3]),
        "{info}"
    );
    let mut actor = Actor::new(policy.protagonist.clone());
    let mut a = [0.0f64; 3];
    let ours: Vec<f32> = obs
        .chunks_exact(6)
        .flat_map(|o| {
            actor.act(o, None, &mut a);
            a.map(|x| x as f32)
        })
        .collect();
    // The lift's range is 19.62 N: the tolerance scales with it.
    let d = max_diff(&ours, &outputs[0]);
    assert!(d <= 20.0 * TOLERANCE, "max |diff| {d}");
    for row in ours.chunks_exact(3) {
        for (k, &a) in row.iter().enumerate() {
            let a = a as f64;
            assert!(
                a >= boxed.low[k] - 1e-4 && a <= boxed.high[k] + 1e-4,
                "{row:?}"
            );
        }
    }
    let lifts: Vec<f32> = ours.chunks_exact(3).map(|r| r[2]).collect();
    assert!(
        lifts.iter().any(|&l| l > 1.0),
        "the lift is in newtons, not in [-1, 1]"
    );
}
