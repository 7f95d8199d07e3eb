//! The reference implementation's verdict: DeepMind's `dm-env-rpc` Python package runs its own
//! compliance suite (`dm_env_rpc.v1.compliance`: Step, Reset, ResetWorld, CreateDestroyWorld,
//! JoinLeaveWorld) and a dm_env client episode against `ara3c serve`; and the other way
//! round, Gymnasium's own Pendulum-v1 served by `examples/gym_pendulum_server.py` passes the same
//! suite and is a working `RemoteEnv` for ara3c.
//!
//! The test makes its own virtual environment under `target/` and reuses it while it has the
//! packages, so only the first run downloads. Without Python or PyPI it fails, loudly: a
//! skipped compliance check must not look like a passed one.

use ara3c::env::Env;
use ara3c::remote::RemoteEnv;
use common::server::Server;
use std::path::Path;
use std::process::Command;

mod common;

/// Runs tests/python/compliance_test.py against `addr`; returns its summary.
fn compliance(python: &Path, addr: &str, kind: &str) -> String {
    let suite = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/compliance_test.py");
    let out = Command::new(python)
        .arg(&suite)
        .env("ARA3C_SERVER", addr)
        .env("ARA3C_SERVER_KIND", kind)
        .output()
        .expect("run the compliance suite");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "compliance suite failed ({kind}):\n{text}"
    );
    // absltest prints "Ran N tests"; the five suites hold over 40.
    let ran: usize = text
        .lines()
        .find_map(|l| {
            l.strip_prefix("Ran ")?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or(0);
    assert!(ran >= 40, "only {ran} compliance tests ran:\n{text}");
    let summary = text.lines().rev().take(3).collect::<Vec<_>>().join(" | ");
    eprintln!("{kind}: {summary}");
    summary
}

#[test]
fn the_reference_compliance_suite_passes_against_ara3c_serve() {
    let python = common::python::python();
    let mut server = Server::ara3c(&["serve", "--env", "pendulum-v1", "--listen", "127.0.0.1:0"]);
    let addr = server.addr.clone();
    let result = std::panic::catch_unwind(|| compliance(&python, &addr, "ara3c"));
    server.kill();
    let summary = result.unwrap();
    assert!(!summary.contains("skipped"), "{summary}");
}

#[test]
fn gymnasiums_pendulum_served_from_python_is_compliant_and_a_working_remote_env() {
    let python = common::python::python();
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/gym_pendulum_server.py");
    let mut server = Server::start(Command::new(&python).arg(example).args(["--port", "0"]));
    let addr = server.addr.clone();
    let result = std::panic::catch_unwind(|| {
        compliance(&python, &addr, "gym");
        let url = format!("dm-env-rpc://{addr}");
        let mut env = RemoteEnv::connect(&url, 0.25).unwrap();
        let s = env.spec().clone();
        assert_eq!((s.obs_dim, s.action_dim, s.adversary_dim), (3, 1, 1));
        assert_eq!(
            (s.action_bound(), s.adversary_bound, s.time_limit),
            (2.0, 0.5, 200)
        );
        let first = env.reset(Some(4)).unwrap().to_vec();
        assert_eq!(
            env.reset(Some(4)).unwrap(),
            first.as_slice(),
            "seeded resets differ"
        );
        let mut steps = 0;
        loop {
            // Past both bounds: the client clips to the spec, Gymnasium clips the sum.
            let st = env.step(&[3.0], &[-0.9]).unwrap();
            steps += 1;
            assert!((-16.3..=0.0).contains(&st.reward), "reward {}", st.reward);
            assert_eq!(st.applied_protagonist, [2.0]);
            assert!(
                (st.applied_adversary[0] + 0.5).abs() < 1e-6,
                "{:?}",
                st.applied_adversary
            );
            assert!(!st.terminated);
            if st.truncated {
                break;
            }
        }
        assert_eq!(steps, 200);
        // After the episode: the trait's order rules, then a fresh episode.
        assert!(env.step(&[0.0], &[]).is_err());
        env.reset(None).unwrap();
        env.step(&[0.0], &[]).unwrap();
    });
    server.kill();
    result.unwrap();
}

/// Episodes of the CI training run over Gymnasium, and the gain of the deterministic mean
/// return it must show. Measured (seed 1, debug build): −1573.9 after 1 episode, −1042.0 after
/// 200 (a gain of 532); 150 leaves room for thread timing with two workers.
const TRAIN_EPISODES: &str = "200";
const LEARNED_GAIN: f64 = 150.0;

/// The per-episode returns of `ara3c eval --policy RUN --json ARGS`.
fn eval_returns(run: &Path, args: &[&str]) -> Vec<f64> {
    let out = common::ok(&[&["eval", "--policy", run.to_str().unwrap(), "--json"], args].concat());
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    v["returns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_f64().unwrap())
        .collect()
}

#[test]
fn a3c_over_gymnasiums_pendulum_learns_and_evaluates_like_the_local_pendulum_v1() {
    let python = common::python::python();
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/gym_pendulum_server.py");
    let mut server = Server::start(Command::new(&python).arg(example).args(["--port", "0"]));
    let addr = server.addr.clone();
    let result = std::panic::catch_unwind(|| {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("dm-env-rpc://{addr}");
        // The same 20 evaluation episodes (seed 0) before and after training, over the remote
        // environment: the learning is real if the deterministic policy got much better.
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let mut scores = vec![];
        for (name, episodes) in [("start", "1"), ("trained", TRAIN_EPISODES)] {
            let run = dir.path().join(name);
            common::ok(&[
                "train",
                "--algo",
                "a3c",
                "--quiet",
                "--env",
                &url,
                "--episodes",
                episodes,
                "--workers",
                "2",
                "--seed",
                "1",
                "--out",
                run.to_str().unwrap(),
            ]);
            scores.push(mean(&eval_returns(&run, &["--episodes", "20"])));
        }
        eprintln!("deterministic eval over Gymnasium: {scores:?}");
        assert!(
            scores[1] > scores[0] + LEARNED_GAIN,
            "no learning: {scores:?} (mean return before, after)"
        );
        // One policy, Gymnasium over the wire vs ara3c's pendulum-v1 here, from the same
        // initial states: the same returns. (Per seed the initial states differ: Gymnasium draws
        // them with NumPy's PCG64, ara3c with ChaCha8; so the states are pinned by the ranges.)
        let run = dir.path().join("trained");
        for (theta, thetadot) in [("3.1", "0.0"), ("-2.5", "0.8"), ("0.4", "-1.0")] {
            let remote =
                format!("{url}?init_theta={theta},{theta}&init_thetadot={thetadot},{thetadot}");
            let r = eval_returns(&run, &["--episodes", "2", "--env", &remote]);
            let l = eval_returns(
                &run,
                &[
                    "--episodes",
                    "2",
                    "--env",
                    "pendulum-v1",
                    &format!("--init-theta={theta},{theta}"),
                    &format!("--init-thetadot={thetadot},{thetadot}"),
                ],
            );
            assert_eq!(r.len(), 2);
            for (a, b) in r.iter().zip(&l) {
                assert!(
                    (a - b).abs() < 1e-6,
                    "θ0 {theta}, θ̇0 {thetadot}: {r:?} vs {l:?}"
                );
            }
        }
    });
    server.kill();
    result.unwrap();
}
