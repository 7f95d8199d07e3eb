//! Environments over dm_env_rpc, Rust client ↔ Rust server: a remote pendulum is the local one
//! bit for bit, bad requests get errors while the server goes on serving others, and a server
//! that dies is an `EnvError::Connection`, never a panic.

use ara3c::env::params::EnvParams;
use ara3c::env::pendulum::PendulumConfig;
use ara3c::env::perturb::Perturbations;
use ara3c::env::{registry, Env, EnvError};
use ara3c::remote::proto::environment_client::EnvironmentClient;
use ara3c::remote::proto::environment_request::Payload as Req;
use ara3c::remote::proto::environment_response::Payload as Resp;
use ara3c::remote::proto::*;
use ara3c::remote::{tensors, uid, RemoteEnv, ServeConfig, ServerHandle};
use rand::{Rng, SeedableRng};
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn server(env: &str, physics: EnvParams, token: Option<&str>) -> ServerHandle {
    served(env, physics, Perturbations::default(), token)
}

fn served(
    env: &str,
    physics: EnvParams,
    perturb: Perturbations,
    token: Option<&str>,
) -> ServerHandle {
    ServerHandle::start(
        ServeConfig {
            env: env.into(),
            physics,
            perturb,
            difficulty: 0.0,
            token: token.map(String::from),
        },
        "127.0.0.1:0".parse().unwrap(),
    )
    .unwrap()
}

fn same(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Plays the same episodes (seeds, actions past the bounds, an adversary) on both and demands
/// identical bits.
fn assert_identical(remote: &mut dyn Env, local: &mut dyn Env, episodes: u64, steps: usize) {
    assert_eq!(remote.spec().obs_dim, local.spec().obs_dim);
    assert_eq!(remote.spec().action_bound, local.spec().action_bound);
    assert_eq!(remote.spec().adversary_bound, local.spec().adversary_bound);
    assert_eq!(remote.spec().time_limit, local.spec().time_limit);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for ep in 0..episodes {
        let seed = if ep % 2 == 0 { Some(100 + ep) } else { None };
        let r0 = remote.reset(seed).unwrap().to_vec();
        let l0 = local.reset(seed).unwrap().to_vec();
        assert!(same(&r0, &l0), "reset {ep}: {r0:?} vs {l0:?}");
        for t in 0..steps {
            let p = [rng.random_range(-3.0..3.0)];
            let a = [rng.random_range(-1.0..1.0)];
            let a: &[f64] = if t % 3 == 0 { &[] } else { &a };
            let r = remote.step(&p, a).unwrap();
            let (ro, rr, rt, rd, rap, raa) = (
                r.obs.to_vec(),
                r.reward,
                r.terminated,
                r.truncated,
                r.applied_protagonist.to_vec(),
                r.applied_adversary.to_vec(),
            );
            let l = local.step(&p, a).unwrap();
            assert!(
                same(&ro, l.obs),
                "episode {ep} step {t}: obs {ro:?} vs {:?}",
                l.obs
            );
            assert_eq!(
                rr.to_bits(),
                l.reward.to_bits(),
                "episode {ep} step {t}: reward"
            );
            assert_eq!(
                (rt, rd),
                (l.terminated, l.truncated),
                "episode {ep} step {t}"
            );
            assert!(same(&rap, l.applied_protagonist), "applied protagonist");
            assert!(same(&raa, l.applied_adversary), "applied adversary");
            if rt || rd {
                break;
            }
        }
    }
}

#[test]
fn a_remote_pendulum_is_the_local_one_bit_for_bit() {
    for name in ["pendulum-v1", "pendulum-v0"] {
        let srv = server(name, EnvParams::new(), None);
        // Physics from the URL's world settings, the same physics locally.
        let url = srv.url("m=1.3&damping=0.05&end_mass=0.2&init_theta=-1,1&time_limit=60");
        let physics = EnvParams::of(&PendulumConfig {
            m: 1.3,
            damping: 0.05,
            end_mass: 0.2,
            init_theta: [-1.0, 1.0],
            time_limit: 60,
            ..PendulumConfig::default()
        });
        let none = Perturbations::default();
        let mut remote = registry::make(&url, &EnvParams::new(), &none, 0.3).unwrap();
        let mut local = registry::make(name, &physics, &none, 0.3).unwrap();
        assert_identical(remote.as_mut(), local.as_mut(), 4, 70);
        // A new difficulty between episodes reaches the server.
        remote.set_difficulty(0.8).unwrap();
        local.set_difficulty(0.8).unwrap();
        assert_identical(remote.as_mut(), local.as_mut(), 2, 70);
    }
    // The bandit terminates (discount 0) rather than truncates.
    let srv = server("bandit", EnvParams::new(), None);
    let none = Perturbations::default();
    let mut remote = registry::make(&srv.url(""), &EnvParams::new(), &none, 0.5).unwrap();
    let mut local = registry::make("bandit", &EnvParams::new(), &none, 0.5).unwrap();
    assert_identical(remote.as_mut(), local.as_mut(), 3, 2);
}

#[test]
fn served_perturbations_and_parameters_are_the_local_wrappers_bit_for_bit() {
    // The server's own parameters and perturbations (the serve flags), a perturbation and a
    // parameter from the URL's world settings over them.
    let mut served_physics = EnvParams::new();
    served_physics.set("length", 1.2);
    let served_perturb = Perturbations {
        actuator_gain: 0.8,
        obs_noise: 0.01,
        impact: Some("3@5:4".parse().unwrap()),
        ..Perturbations::default()
    };
    let srv = served(
        "pendulum-v1",
        served_physics.clone(),
        served_perturb.clone(),
        None,
    );
    let url = srv.url("obs_delay=2&m=1.1&time_limit=40");
    let mut physics = served_physics;
    physics.set("m", 1.1);
    physics.set("time_limit", 40);
    let perturb = Perturbations {
        obs_delay: 2,
        ..served_perturb
    };
    let mut remote =
        registry::make(&url, &EnvParams::new(), &Perturbations::default(), 0.3).unwrap();
    let mut local = registry::make("pendulum-v1", &physics, &perturb, 0.3).unwrap();
    assert_identical(remote.as_mut(), local.as_mut(), 3, 45);
    assert_eq!(remote.spec().action_names, vec!["protagonist".to_string()]);
    assert_eq!(remote.spec().seconds_per_step, None);
    // A bad perturbation or an unknown parameter in the settings is refused by name.
    for (bad, key) in [("obs_noise=-1", "obs_noise"), ("gravity=9.8", "gravity")] {
        let err = RemoteEnv::connect(&srv.url(bad), 0.0)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains(key), "{bad}: {err}");
    }
}

#[test]
fn local_checks_word_errors_as_the_local_env_does() {
    let srv = server("pendulum-v1", EnvParams::new(), None);
    let mut remote = RemoteEnv::connect(&srv.url(""), 0.0).unwrap();
    assert_eq!(remote.step(&[0.0], &[]).unwrap_err(), EnvError::NotReset);
    remote.reset(Some(1)).unwrap();
    assert!(matches!(
        remote.step(&[f64::NAN], &[]).unwrap_err(),
        EnvError::NonFiniteAction { .. }
    ));
    assert!(matches!(
        remote.step(&[0.0, 1.0], &[]).unwrap_err(),
        EnvError::ActionLength { .. }
    ));
    remote.step(&[0.0], &[]).unwrap();
    // A world setting the server refuses is named.
    let e = RemoteEnv::connect(&srv.url("gravity=3"), 0.0)
        .err()
        .unwrap();
    assert!(e.to_string().contains("gravity"), "{e}");
    let e = RemoteEnv::connect(&srv.url("m=-1"), 0.0).err().unwrap();
    assert!(e.to_string().contains("`m`"), "{e}");
}

/// A raw dm_env_rpc stream, to send what a well-behaved client never would.
struct Raw {
    rt: tokio::runtime::Runtime,
    tx: tokio::sync::mpsc::Sender<EnvironmentRequest>,
    rx: tonic::Streaming<EnvironmentResponse>,
}

impl Raw {
    fn open(addr: std::net::SocketAddr) -> Raw {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let (tx, rx) = rt.block_on(async {
            let mut c = EnvironmentClient::connect(format!("http://{addr}"))
                .await
                .unwrap()
                .max_encoding_message_size(64 << 20);
            let (tx, rx) = tokio::sync::mpsc::channel(8);
            let s = c
                .process(tokio_stream::wrappers::ReceiverStream::new(rx))
                .await
                .unwrap()
                .into_inner();
            (tx, s)
        });
        Raw { rt, tx, rx }
    }

    /// Sends one request; the response, or `Err` when the stream itself failed.
    fn send(&mut self, p: Req) -> Result<Resp, tonic::Status> {
        let (tx, rx) = (&self.tx, &mut self.rx);
        self.rt.block_on(async {
            tx.send(EnvironmentRequest { payload: Some(p) })
                .await
                .map_err(|_| tonic::Status::unavailable("closed"))?;
            match rx.message().await? {
                Some(EnvironmentResponse { payload: Some(p) }) => Ok(p),
                _ => Err(tonic::Status::unavailable("ended")),
            }
        })
    }

    fn ok(&mut self, p: Req) -> Resp {
        match self.send(p) {
            Ok(Resp::Error(e)) => panic!("refused: {}", e.message),
            Ok(r) => r,
            Err(s) => panic!("stream failed: {s}"),
        }
    }

    fn refused(&mut self, p: Req) -> String {
        match self.send(p) {
            Ok(Resp::Error(e)) => e.message,
            other => panic!("should be refused: {other:?}"),
        }
    }
}

fn step_req(actions: Vec<(u64, Tensor)>) -> Req {
    Req::Step(StepRequest {
        actions: actions.into_iter().collect(),
        requested_observations: vec![uid::OBSERVATION, uid::REWARD],
    })
}

fn create(raw: &mut Raw) -> String {
    match raw.ok(Req::CreateWorld(CreateWorldRequest {
        settings: HashMap::new(),
    })) {
        Resp::CreateWorld(r) => r.world_name,
        other => panic!("{other:?}"),
    }
}

fn join(world: &str) -> Req {
    Req::JoinWorld(JoinWorldRequest {
        world_name: world.into(),
        settings: HashMap::new(),
    })
}

#[test]
fn bad_requests_get_errors_and_the_server_keeps_serving() {
    let srv = server("pendulum-v1", EnvParams::new(), None);
    // A well-behaved client runs beside the bad one throughout.
    let mut good = RemoteEnv::connect(&srv.url(""), 0.5).unwrap();
    good.reset(Some(0)).unwrap();

    let mut raw = Raw::open(srv.addr());
    assert!(raw.refused(step_req(vec![])).contains("not joined"));
    assert!(raw
        .refused(Req::Reset(ResetRequest::default()))
        .contains("not joined"));
    assert!(raw.refused(join("no-such-world")).contains("no-such-world"));
    assert!(raw
        .refused(Req::DestroyWorld(DestroyWorldRequest {
            world_name: "nope".into()
        }))
        .contains("nope"));
    let world = create(&mut raw);
    raw.ok(join(&world));
    assert!(raw.refused(join(&world)).contains("already joined"));
    assert!(raw
        .refused(Req::DestroyWorld(DestroyWorldRequest {
            world_name: world.clone()
        }))
        .contains("leave"));
    // The first step starts the sequence (its actions are ignored, even bad ones).
    raw.ok(step_req(vec![(99, tensors::scalar(f64::NAN))]));
    let nan = tensors::doubles(&[f64::NAN]);
    let cases: Vec<(Vec<(u64, Tensor)>, &str)> = vec![
        (vec![(uid::PROTAGONIST, nan)], "NaN"),
        (
            vec![(uid::PROTAGONIST, tensors::doubles(&[f64::INFINITY]))],
            "finite",
        ),
        (
            vec![(uid::PROTAGONIST, tensors::doubles(&[0.1, 0.2]))],
            "does not match",
        ),
        (
            vec![(
                uid::PROTAGONIST,
                Tensor {
                    shape: vec![1, 1],
                    ..tensors::doubles(&[0.1])
                },
            )],
            "shape",
        ),
        (vec![(uid::PROTAGONIST, tensors::string("x"))], "double"),
        (vec![(uid::PROTAGONIST, Tensor::default())], "payload"),
        (vec![(77, tensors::doubles(&[0.0]))], "uid 77"),
        (vec![(uid::ADVERSARY, tensors::doubles(&[0.0]))], "required"),
        (
            vec![
                (uid::PROTAGONIST, tensors::doubles(&[0.0])),
                (uid::ADVERSARY, tensors::doubles(&[5.0])),
            ],
            "bounds",
        ),
    ];
    for (actions, needle) in cases {
        let e = raw.refused(step_req(actions));
        assert!(e.contains(needle), "{needle}: {e}");
        // The world is still usable, and so is the other client's.
        good.step(&[0.1], &[0.2]).unwrap();
    }
    assert!(raw
        .refused(Req::Step(StepRequest {
            actions: HashMap::from([(uid::PROTAGONIST, tensors::doubles(&[0.0]))]),
            requested_observations: vec![42],
        }))
        .contains("42"));
    match raw.ok(step_req(vec![(uid::PROTAGONIST, tensors::doubles(&[0.5]))])) {
        Resp::Step(s) => assert_eq!(s.state, EnvironmentStateType::Running as i32),
        other => panic!("{other:?}"),
    }
    assert!(raw
        .refused(Req::Extension(prost_types::Any::default()))
        .contains("extension"));
    assert!(raw
        .refused(Req::Reset(ResetRequest {
            settings: HashMap::from([("difficulty".into(), tensors::scalar(-1.0))]),
        }))
        .contains("difficulty"));

    // An oversized message ends that stream with a status; nothing else is affected.
    let huge = tensors::doubles(&vec![0.0; 1 << 20]);
    assert!(raw.send(step_req(vec![(uid::PROTAGONIST, huge)])).is_err());
    good.step(&[0.1], &[0.2]).unwrap();

    // A client that vanishes frees its world: another client cannot find it any more.
    let mut a = Raw::open(srv.addr());
    let world = create(&mut a);
    drop(a);
    let mut b = Raw::open(srv.addr());
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match b.send(join(&world)) {
            Ok(Resp::Error(e)) if e.message.contains("no world") => break,
            Ok(Resp::JoinWorld(_)) => {
                b.ok(Req::LeaveWorld(LeaveWorldRequest {}));
            }
            other => panic!("{other:?}"),
        }
        assert!(Instant::now() < deadline, "the world outlived its client");
        std::thread::sleep(Duration::from_millis(20));
    }
    good.step(&[0.1], &[0.2]).unwrap();
}

#[test]
fn a_token_is_required_when_set() {
    let srv = server("pendulum-v1", EnvParams::new(), Some("s3cret"));
    let e = RemoteEnv::connect(&srv.url(""), 0.0).err().unwrap();
    assert!(matches!(e, EnvError::Connection(_)), "{e}");
    assert!(e.to_string().contains("token"), "{e}");
}

/// `ara3c serve` as a separate process on `port` (0 = any); returns it and its port.
fn spawn_server(port: u16) -> (Child, u16) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(["serve", "--env", "pendulum-v1", "--listen"])
        .arg(format!("127.0.0.1:{port}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line
        .split_whitespace()
        .nth(2)
        .and_then(|a| a.rsplit(':').next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {line:?}"));
    (child, port)
}

#[test]
fn a_killed_server_is_a_connection_error_and_reset_reconnects() {
    let (mut child, port) = spawn_server(0);
    let url = format!("dm-env-rpc://127.0.0.1:{port}");
    let mut env = registry::make(&url, &EnvParams::new(), &Perturbations::default(), 0.2).unwrap();
    env.reset(Some(3)).unwrap();
    env.step(&[0.5], &[0.1]).unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    let e = env.step(&[0.5], &[0.1]).unwrap_err();
    assert!(matches!(e, EnvError::Connection(_)), "{e}");
    // Further steps fail the same way until a reset; a reset with no server fails cleanly.
    assert!(matches!(env.step(&[0.5], &[]), Err(EnvError::NotReset)));
    let e = env.reset(None).unwrap_err();
    assert!(matches!(e, EnvError::Connection(_)), "{e}");
    assert!(e.to_string().contains(&port.to_string()), "{e}");
    // The server comes back on the same port: the next reset reconnects, same episode.
    let (mut child, _) = spawn_server(port);
    let mut local = registry::make(
        "pendulum-v1",
        &EnvParams::new(),
        &Perturbations::default(),
        0.2,
    )
    .unwrap();
    assert_identical(env.as_mut(), local.as_mut(), 1, 30);
    child.kill().unwrap();
    child.wait().unwrap();
}
