//! The policy file format of `docs/policy-format.md`: the tensor names and shapes in the header,
//! and an independent reader (`tests/policy_reader.py`, Python standard library only) that must
//! compute the same μ, σ and V as ara3c.

use ara3c::config::{Algo, TrainConfig};
use ara3c::nn::{Activation, Workspace};
use ara3c::run::policy::{self, Actor};
use ara3c::run::{self, RunOptions};
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;

/// ara3c computes in f32 and the reader in f64: they agree to `REL_TOL` relative, or to `ABS_TOL`
/// where an output is near zero and cancellation in f32 leaves only a few significant digits (an
/// output of 2e-5 built from terms of size ~0.1 carries their absolute rounding error, ~1e-8).
const REL_TOL: f64 = 1e-5;
const ABS_TOL: f64 = 1e-6;

fn train(cfg: TrainConfig, dir: &Path) -> PathBuf {
    let opts = RunOptions {
        out: dir.to_path_buf(),
        quiet: true,
        ..Default::default()
    };
    run::train_run(cfg, &opts, &AtomicBool::new(false)).unwrap();
    dir.join(policy::POLICY_FILE)
}

/// The JSON header of a safetensors file (8-byte little-endian length, then JSON).
fn header(path: &Path) -> serde_json::Map<String, Value> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let v: Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    v.as_object().unwrap().clone()
}

/// The names and shapes the doc promises for one agent.
fn expected_tensors(
    agent: &str,
    obs_dim: usize,
    action_dim: usize,
    actor_hidden: &[usize],
    critic_hidden: &[usize],
    out: &mut BTreeMap<String, Vec<usize>>,
) {
    for (net, hidden, heads) in [
        (
            "actor",
            actor_hidden,
            vec![("mu", action_dim), ("sigma", action_dim)],
        ),
        ("critic", critic_hidden, vec![("value", 1)]),
    ] {
        let mut prev = obs_dim;
        for (k, &h) in hidden.iter().enumerate() {
            out.insert(format!("{agent}.{net}.hidden{k}.weight"), vec![h, prev]);
            out.insert(format!("{agent}.{net}.hidden{k}.bias"), vec![h]);
            prev = h;
        }
        for (head, d) in heads {
            out.insert(format!("{agent}.{net}.{head}.weight"), vec![d, prev]);
            out.insert(format!("{agent}.{net}.{head}.bias"), vec![d]);
        }
    }
}

fn check_header(path: &Path, cfg: &TrainConfig, adversary: bool) {
    let mut h = header(path);
    let meta = h
        .remove("__metadata__")
        .expect("the header has __metadata__");
    let meta = meta.as_object().unwrap();
    let m = |k: &str| {
        meta.get(k)
            .and_then(Value::as_str)
            .unwrap_or_else(|| panic!("metadata `{k}` is missing or not a string"))
            .to_string()
    };
    assert_eq!(m("format"), "ara3c-policy");
    assert_eq!(m("format_version"), "1");
    assert_eq!(m("activation"), cfg.activation.name());
    assert_eq!(m("sigma_floor").parse::<f64>().unwrap(), 1e-4);
    assert_eq!(m("env"), cfg.env);
    assert_eq!(m("algo"), cfg.algo.to_string());
    assert_eq!(
        m("protagonist.action_bound").parse::<f64>().unwrap(),
        ara3c::world::spec(&cfg.env, &cfg.physics)
            .unwrap()
            .action_bound()
    );
    if adversary {
        assert_eq!(m("adversary.action_bound").parse::<f64>().unwrap(), 1.0);
    } else {
        assert!(!meta.contains_key("adversary.action_bound"));
    }

    let mut expected = BTreeMap::new();
    let agents: &[&str] = if adversary {
        &["protagonist", "adversary"]
    } else {
        &["protagonist"]
    };
    for agent in agents {
        // The pendulum: observation [cos θ, sin θ, θ̇], one torque for either agent.
        expected_tensors(
            agent,
            3,
            1,
            &cfg.actor_hidden,
            &cfg.critic_hidden,
            &mut expected,
        );
    }
    let mut found = BTreeMap::new();
    let mut spans = Vec::new();
    for (name, info) in &h {
        assert_eq!(info["dtype"], "F32", "dtype of {name}");
        let shape: Vec<usize> = serde_json::from_value(info["shape"].clone()).unwrap();
        let [start, end]: [usize; 2] =
            serde_json::from_value(info["data_offsets"].clone()).unwrap();
        assert_eq!(
            end - start,
            4 * shape.iter().product::<usize>(),
            "byte length of {name}"
        );
        spans.push((start, end));
        found.insert(name.clone(), shape);
    }
    assert_eq!(
        found,
        expected,
        "tensor names and shapes of {}",
        path.display()
    );
    // The tensors tile the data section exactly.
    spans.sort();
    let n = u64::from_le_bytes(std::fs::read(path).unwrap()[..8].try_into().unwrap()) as usize;
    let data_len = std::fs::metadata(path).unwrap().len() as usize - 8 - n;
    let mut at = 0;
    for (s, e) in spans {
        assert_eq!(s, at, "gap or overlap in the data section");
        at = e;
    }
    assert_eq!(at, data_len, "the data section has trailing bytes");
}

/// Deterministic, varied observations of the pendulum (some far outside the training range, to
/// reach relu6's upper kink and saturate tanh).
fn observations() -> Vec<Vec<f64>> {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut obs = Vec::new();
    for i in 0..20 {
        let theta = (next() * 2.0 - 1.0) * std::f64::consts::PI;
        let speed = if i < 15 { 8.0 } else { 200.0 };
        let theta_dot = (next() * 2.0 - 1.0) * speed;
        obs.push(vec![theta.cos(), theta.sin(), theta_dot]);
    }
    obs.push(vec![1.0, 0.0, 0.0]);
    obs
}

fn run_reader(path: &Path, obs: &[Vec<f64>]) -> Vec<Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/policy_reader.py");
    let child = Command::new("python3")
        .arg(&script)
        .arg(path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let mut child = match child {
        Ok(c) => c,
        Err(e) => panic!(
            "cannot run `python3` ({e}): this test needs python3 on PATH (standard library \
             only) to run the independent reader tests/policy_reader.py"
        ),
    };
    {
        let mut stdin = child.stdin.take().unwrap();
        for o in obs {
            writeln!(stdin, "{}", serde_json::to_string(o).unwrap()).unwrap();
        }
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "policy_reader.py failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), obs.len(), "one output line per observation");
    rows
}

fn close(what: &str, ours: f64, theirs: f64) {
    let scale = ours.abs().max(theirs.abs());
    assert!(
        (ours - theirs).abs() <= REL_TOL * scale + ABS_TOL,
        "{what}: ara3c {ours} vs reader {theirs} (relative {:e})",
        (ours - theirs).abs() / scale.max(f64::MIN_POSITIVE)
    );
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// μ, σ and V of ara3c's own forward pass (the public `Actor` for μ and V; σ from the loaded
/// network itself, which `Actor` does not expose).
fn ara3c_outputs(actor: &mut Actor, obs: &[f64]) -> (Vec<f64>, Vec<f64>, f64) {
    let dim = actor.action_dim();
    let mut mu = vec![0.0; dim];
    actor.act(obs, None, &mut mu);
    let value = actor.value(obs);
    let net = &actor.agent.nets.actor;
    let mut obs32: Vec<f32> = Vec::with_capacity(obs.len());
    match &actor.agent.params.obs_norm {
        Some(n) => n.normalize_into(obs, &mut obs32),
        None => obs32.extend(obs.iter().map(|&x| x as f32)),
    }
    let (mut mu32, mut sigma32) = (vec![0.0f32; dim], vec![0.0f32; dim]);
    let mut ws = Workspace::new(&net.mlp);
    net.act(
        &actor.agent.params.actor,
        &obs32,
        &mut ws,
        &mut mu32,
        &mut sigma32,
    );
    let bound = net.bound as f32;
    for (a, &b) in mu.iter().zip(&mu32) {
        // (A linear head's mean is played clipped to the bound.)
        assert_eq!(
            *a,
            b.clamp(-bound, bound) as f64,
            "Actor::act and GaussianActor::act disagree"
        );
    }
    (mu, sigma32.iter().map(|&s| s as f64).collect(), value)
}

fn compare(dir: &Path, path: &Path) {
    let file = policy::load_policy(dir).unwrap();
    let mut protagonist = Actor::new(file.protagonist);
    let mut adversary = file.adversary.map(Actor::new);
    let obs = observations();
    let rows = run_reader(path, &obs);
    for (i, (o, row)) in obs.iter().zip(&rows).enumerate() {
        let (mu, sigma, value) = ara3c_outputs(&mut protagonist, o);
        let (rmu, rsigma) = (nums(&row["mu"]), nums(&row["sigma"]));
        assert_eq!(rmu.len(), mu.len());
        assert_eq!(rsigma.len(), sigma.len());
        for j in 0..mu.len() {
            close(&format!("obs {i} mu[{j}]"), mu[j], rmu[j]);
            close(&format!("obs {i} sigma[{j}]"), sigma[j], rsigma[j]);
        }
        close(
            &format!("obs {i} value"),
            value,
            row["value"].as_f64().unwrap(),
        );
        match adversary.as_mut() {
            Some(adv) => {
                let (amu, asigma, avalue) = ara3c_outputs(adv, o);
                let (rmu, rsigma) = (nums(&row["adv_mu"]), nums(&row["adv_sigma"]));
                for j in 0..amu.len() {
                    assert!(amu[j].abs() <= 1.0, "the adversary's μ is within ±1");
                    close(&format!("obs {i} adv_mu[{j}]"), amu[j], rmu[j]);
                    close(&format!("obs {i} adv_sigma[{j}]"), asigma[j], rsigma[j]);
                }
                close(
                    &format!("obs {i} adv_value"),
                    avalue,
                    row["adv_value"].as_f64().unwrap(),
                );
            }
            None => assert!(row.get("adv_mu").is_none(), "no adversary in the file"),
        }
    }
}

/// PPO's policy: a linear head with a free log σ and the observation normaliser, protagonist
/// and adversary (AR-PPO).
#[test]
fn ppo_with_its_normaliser_matches_the_doc_and_the_reader() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ppo");
    let source = ara3c::run::presets::ConfigSource {
        preset: None,
        config: None,
        resume: None,
    };
    let fields: toml::Table = "algo = \"ppo\"\nadversary = \"learned\"\nsteps = 4096\nworkers = 1"
        .parse()
        .unwrap();
    let cfg = ara3c::run::presets::train_config(source, fields).unwrap();
    let path = train(cfg, &dir);
    let file = policy::load_policy(&dir).unwrap();
    assert!(file.protagonist.params.obs_norm.is_some());
    assert!(!file
        .protagonist
        .nets
        .actor
        .log_std(&file.protagonist.params.actor)
        .is_empty());
    compare(&dir, &path);
}

#[test]
fn default_architecture_matches_the_doc_and_the_reader() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("default");
    let cfg = TrainConfig {
        episodes: 20,
        workers: 1,
        ..Default::default()
    };
    assert_eq!(cfg.algo, Algo::ArA3c, "the default run has an adversary");
    let path = train(cfg.clone(), &dir);
    check_header(&path, &cfg, true);
    compare(&dir, &path);
}

#[test]
fn other_architecture_matches_the_doc_and_the_reader() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("tanh");
    let cfg = TrainConfig {
        episodes: 20,
        workers: 1,
        seed: 7,
        actor_hidden: vec![16, 8],
        critic_hidden: vec![12, 6, 4],
        activation: Activation::Tanh,
        ..Default::default()
    };
    let path = train(cfg.clone(), &dir);
    check_header(&path, &cfg, true);
    compare(&dir, &path);
}

#[test]
fn a3c_relu_without_adversary_matches_the_doc_and_the_reader() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("a3c");
    let cfg = TrainConfig {
        algo: Algo::A3c,
        episodes: 20,
        workers: 1,
        seed: 11,
        actor_hidden: vec![32],
        critic_hidden: vec![],
        activation: Activation::Relu,
        ..Default::default()
    };
    let path = train(cfg.clone(), &dir);
    check_header(&path, &cfg, false);
    compare(&dir, &path);
}

#[test]
fn a_population_stores_every_adversary_and_the_reader_still_reads_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("population");
    let cfg = TrainConfig {
        episodes: 20,
        workers: 1,
        seed: 3,
        adversaries: 3,
        ..Default::default()
    };
    let path = train(cfg.clone(), &dir);
    let mut h = header(&path);
    let meta = h.remove("__metadata__").unwrap();
    assert_eq!(meta["adversaries"], "3");
    let mut expected = BTreeMap::new();
    for agent in ["protagonist", "adversary", "adversary1", "adversary2"] {
        expected_tensors(
            agent,
            3,
            1,
            &cfg.actor_hidden,
            &cfg.critic_hidden,
            &mut expected,
        );
        if agent != "protagonist" {
            assert_eq!(meta[format!("{agent}.action_bound")], "1");
        }
    }
    let found: BTreeMap<String, Vec<usize>> = h
        .iter()
        .map(|(n, info)| {
            (
                n.clone(),
                serde_json::from_value(info["shape"].clone()).unwrap(),
            )
        })
        .collect();
    assert_eq!(found, expected);
    // `adversary` is the population's first member; the reader sees protagonist + adversary.
    compare(&dir, &path);
}
