//! Environments over dm_env_rpc, Rust client ↔ Rust server: a remote pendulum is the local one
//! bit for bit, bad requests get errors while the server goes on serving others, and a server
//! that dies is an `EnvError::Connection`, never a panic.

mod common;

use ara3c::algo::{self, TrainState};
use ara3c::config::TrainConfig;
use ara3c::env::params::EnvParams;
use ara3c::env::pendulum::PendulumConfig;
use ara3c::env::perturb::Perturbations;
use ara3c::env::{Env, EnvError};
use ara3c::remote::proto::environment_client::EnvironmentClient;
use ara3c::remote::proto::environment_request::Payload as Req;
use ara3c::remote::proto::environment_response::Payload as Resp;
use ara3c::remote::proto::*;
use ara3c::remote::{tensors, uid, RemoteEnv, ServeConfig, ServerHandle};
use ara3c::run::policy;
use ara3c::world;
use common::server::Server;
use common::train::{
    assert_every_episode_booked_once, kill_ten_times, progress_episodes, train_in_background,
    train_watched, wait_for_episodes, Lines,
};
use rand::{Rng, SeedableRng};
use std::collections::HashMap;
use std::process::{Command, Stdio};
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
    assert_eq!(remote.spec().action_bound(), local.spec().action_bound());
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
        let mut remote = world::make(&url, &EnvParams::new(), &none, 0.3).unwrap();
        let mut local = world::make(name, &physics, &none, 0.3).unwrap();
        assert_identical(remote.as_mut(), local.as_mut(), 4, 70);
        // The trainer's seeds cover all of u64 (beyond a TOML integer's range).
        let big = Some(u64::MAX - 5);
        assert!(same(remote.reset(big).unwrap(), local.reset(big).unwrap()));
        // A new difficulty between episodes reaches the server.
        remote.set_difficulty(0.8).unwrap();
        local.set_difficulty(0.8).unwrap();
        assert_identical(remote.as_mut(), local.as_mut(), 2, 70);
    }
    // The bandit terminates (discount 0) rather than truncates.
    let srv = server("bandit", EnvParams::new(), None);
    let none = Perturbations::default();
    let mut remote = world::make(&srv.url(""), &EnvParams::new(), &none, 0.5).unwrap();
    let mut local = world::make("bandit", &EnvParams::new(), &none, 0.5).unwrap();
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
    let mut remote = world::make(&url, &EnvParams::new(), &Perturbations::default(), 0.3).unwrap();
    let mut local = world::make("pendulum-v1", &physics, &perturb, 0.3).unwrap();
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

/// `ara3c serve` as a separate process on `port` (0 = any).
fn spawn_server(port: u16) -> Server {
    Server::start(
        Command::new(env!("CARGO_BIN_EXE_ara3c"))
            .args(["serve", "--env", "pendulum-v1", "--listen"])
            .arg(format!("127.0.0.1:{port}"))
            .stderr(Stdio::inherit()),
    )
}

#[test]
fn a_killed_server_is_a_connection_error_and_reset_reconnects() {
    let mut child = spawn_server(0);
    let port = child.port();
    let url = format!("dm-env-rpc://127.0.0.1:{port}");
    let mut env = world::make(&url, &EnvParams::new(), &Perturbations::default(), 0.2).unwrap();
    env.reset(Some(3)).unwrap();
    env.step(&[0.5], &[0.1]).unwrap();
    child.kill();
    let e = env.step(&[0.5], &[0.1]).unwrap_err();
    assert!(matches!(e, EnvError::Connection(_)), "{e}");
    // Further steps fail the same way until a reset; a reset with no server fails cleanly.
    assert!(matches!(env.step(&[0.5], &[]), Err(EnvError::NotReset)));
    let e = env.reset(None).unwrap_err();
    assert!(matches!(e, EnvError::Connection(_)), "{e}");
    assert!(e.to_string().contains(&port.to_string()), "{e}");
    // The server comes back on the same port: the next reset reconnects, same episode.
    let mut child = spawn_server(port);
    let mut local = world::make(
        "pendulum-v1",
        &EnvParams::new(),
        &Perturbations::default(),
        0.2,
    )
    .unwrap();
    assert_identical(env.as_mut(), local.as_mut(), 1, 30);
    child.kill();
}

/// The resolved config and checkpoint of a training run (its server must be up: the spec is
/// the server's).
fn checkpoint_of(dir: &std::path::Path) -> (TrainConfig, TrainState) {
    let cfg = TrainConfig::from_toml_file(&dir.join("config.toml")).unwrap();
    let spec = world::spec(&cfg.env, &cfg.physics).unwrap();
    let state = policy::load_checkpoint(
        &dir.join("checkpoint.safetensors"),
        &cfg,
        algo::initial_state(&cfg, &spec),
    )
    .unwrap();
    (cfg, state)
}

#[test]
fn training_survives_its_server_killed_and_restarted_ten_times() {
    let mut server = spawn_server(0);
    let port = server.port();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let url = format!("dm-env-rpc://127.0.0.1:{port}?time_limit=50");
    // Long enough that the run cannot finish inside the ten kills however fast it goes (each
    // kill waits for 5 more episodes; a loaded machine can book many more meanwhile).
    let episodes = 1000;
    let lines = Lines::default();
    let (mut train, stderr) = train_watched(
        &url,
        &run,
        &[
            "--episodes",
            &episodes.to_string(),
            "--workers",
            "2",
            "--checkpoint-every",
            "10",
        ],
        lines.clone(),
    );
    // Kill the server and start it again on the same port at once, ten times.
    kill_ten_times(&run, &mut train, &lines, episodes, 5, || {
        server.kill();
        server = spawn_server(port);
    });
    let status = train.wait().unwrap();
    let stderr = stderr.join().unwrap();
    assert!(status.success(), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let warnings = stderr
        .lines()
        .filter(|l| l.contains("reconnecting in"))
        .count();
    assert!(warnings >= 10, "{warnings} reconnects:\n{stderr}");
    assert!(stderr
        .lines()
        .filter(|l| l.contains("reconnecting in"))
        .all(|l| l.starts_with("warning: worker ") && l.contains(&format!("127.0.0.1:{port}"))));
    let summary = assert_every_episode_booked_once(&run, episodes, 50);
    assert_eq!(summary["discarded_episodes"], warnings);
    let (_, state) = checkpoint_of(&run);
    assert_eq!(
        (state.next_episode, state.global_steps),
        (episodes, episodes as u64 * 50)
    );
    server.kill();
}

#[test]
fn a_server_gone_for_good_stops_training_with_its_checkpoint_saved() {
    let mut server = spawn_server(0);
    let port = server.port();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let url = format!("dm-env-rpc://127.0.0.1:{port}?time_limit=50");
    let (mut train, stderr) = train_in_background(
        &url,
        &run,
        &[
            "--episodes",
            "100000",
            "--workers",
            "1",
            "--checkpoint-every",
            "5",
            "--max-env-failures",
            "2",
        ],
    );
    wait_for_episodes(&run, 7, &mut train);
    server.kill();
    let status = train.wait().unwrap();
    let stderr = stderr.join().unwrap();
    assert!(!status.success(), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 2, "{stderr}");
    assert!(lines[0].contains("failure 1 of 2 in a row"), "{stderr}");
    let error = lines[1];
    assert!(
        error.starts_with("error: environment dm-env-rpc://127.0.0.1:")
            && error.contains("failed 2 times in a row")
            && error.contains(&format!("127.0.0.1:{port}: cannot connect"))
            && error.contains("--resume"),
        "{error}"
    );
    // The run is saved where it stopped: the checkpoint holds every booked episode, and a
    // resume once the server is back continues from it.
    let booked = progress_episodes(&run).len();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["interrupted"], true);
    assert_eq!(summary["episodes_finished"], booked);
    let mut server = spawn_server(port);
    let (_, state) = checkpoint_of(&run);
    assert_eq!(state.next_episode, booked);
    assert_eq!(state.global_steps, booked as u64 * 50);
    let more = (booked + 3).to_string();
    let out = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(["train", "--quiet", "--resume"])
        .arg(&run)
        .args(["--episodes", &more])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(progress_episodes(&run).len(), booked + 3);
    server.kill();
}

/// A request whose `step` field has the wrong wire type: not a valid EnvironmentRequest.
#[derive(Clone, PartialEq, prost::Message)]
struct WrongWireType {
    #[prost(uint64, tag = "3")]
    step: u64,
}

/// A request whose `step` message is cut off in the middle of a varint.
#[derive(Clone, PartialEq, prost::Message)]
struct Truncated {
    #[prost(bytes = "vec", tag = "3")]
    step: Vec<u8>,
}

/// Sends one undecodable message on a `Process` stream; what came back.
fn send_undecodable<M: prost::Message + Default + Send + 'static>(
    addr: &str,
    m: M,
) -> Result<Option<EnvironmentResponse>, tonic::Status> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut grpc = tonic::client::Grpc::new(channel);
        grpc.ready().await.unwrap();
        let path = tonic::codegen::http::uri::PathAndQuery::from_static(
            "/dm_env_rpc.v1.Environment/Process",
        );
        let codec = tonic_prost::ProstCodec::<M, EnvironmentResponse>::default();
        let request = tonic::Request::new(tokio_stream::iter(vec![m]));
        let mut stream = grpc.streaming(request, path, codec).await?.into_inner();
        stream.message().await
    })
}

#[test]
fn undecodable_bytes_get_errors_and_the_server_keeps_serving() {
    // `ara3c serve` as its own process, so that a panic anywhere in it would show.
    let mut server = Server::start(
        Command::new(env!("CARGO_BIN_EXE_ara3c"))
            .args(["serve", "--env", "pendulum-v1", "--listen", "127.0.0.1:0"])
            .stderr(Stdio::piped()),
    );
    let addr = server.addr.clone();
    let mut good = RemoteEnv::connect(&format!("dm-env-rpc://{addr}"), 0.5).unwrap();
    good.reset(Some(1)).unwrap();

    for (what, result) in [
        (
            "wrong wire type",
            send_undecodable(&addr, WrongWireType { step: 7 }),
        ),
        (
            "truncated",
            send_undecodable(
                &addr,
                Truncated {
                    step: vec![0x0a, 0xff, 0xff],
                },
            ),
        ),
    ] {
        let status = result.expect_err(what);
        assert!(
            status.message().to_lowercase().contains("decode"),
            "{what}: {status:?}"
        );
        good.step(&[0.1], &[0.2]).unwrap();
    }
    // Not even HTTP/2: the connection is closed, nothing else happens.
    {
        use std::io::{Read, Write};
        let mut tcp = std::net::TcpStream::connect(&addr).unwrap();
        tcp.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        tcp.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n\x00\xff\x13garbage")
            .unwrap();
        let mut sink = vec![];
        let _ = tcp.read_to_end(&mut sink);
    }
    good.step(&[0.1], &[0.2]).unwrap();
    assert!(server.running(), "the server exited");
    let out = server.kill_with_output();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
}
