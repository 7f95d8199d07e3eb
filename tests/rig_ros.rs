//! The rig over rosbridge: the client env against the twin is the model stepped with the same
//! currents, the twin's safety layer holds against a misbehaving client (watchdog, clamp,
//! overspeed, NaN and malformed commands, emergency stop), a spent thermal budget pauses the
//! rig behind the contract (real time: resets refused and motors off until the cool-down is
//! over; lock-step: the pause passes in simulated time) while the client and the trainer wait
//! through it, and a killed or stalled rig is an `EnvError::Connection` that the next reset
//! recovers from.

mod common;

use ara3c::env::params::EnvParams;
use ara3c::env::perturb::Perturbations;
use ara3c::env::{Env, EnvError};
use ara3c::rig::protocol::RigState;
use ara3c::rig::twin::{Limits, Pacing};
use ara3c::rig::{RigEnv, TwinConfig, TwinHandle};
use ara3c::world;
use common::server::Server;
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::{self, Message};

fn twin(cfg: TwinConfig) -> TwinHandle {
    TwinHandle::start(cfg, "127.0.0.1:0".parse().unwrap()).unwrap()
}

fn lockstep() -> TwinConfig {
    TwinConfig::new("pendulum-v0")
}

/// A bare rosbridge client (tungstenite, blocking): what a hand-written or faulty client sends.
struct Raw {
    ws: tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>,
}

impl Raw {
    fn connect(t: &TwinHandle) -> Raw {
        let (ws, _) = tungstenite::connect(format!("ws://{}", t.addr())).unwrap();
        if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_ref() {
            s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        }
        Raw { ws }
    }

    fn send_text(&mut self, text: &str) {
        self.ws.send(Message::text(text.to_string())).unwrap();
    }

    fn send(&mut self, v: Value) {
        self.send_text(&v.to_string());
    }

    fn command(&mut self, topic: &str, ma: f64) {
        self.send(json!({"op": "publish", "topic": topic, "msg": {"data": ma}}));
    }

    /// Every message that arrives within `wait`.
    fn collect(&mut self, wait: Duration) -> Vec<Value> {
        let end = Instant::now() + wait;
        let mut out = vec![];
        while Instant::now() < end {
            match self.ws.read() {
                Ok(Message::Text(t)) => out.push(serde_json::from_str(&t).unwrap()),
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => panic!("{e}"),
            }
        }
        out
    }

    /// Reads until a message satisfies `pred` (within 2 s) and returns it.
    fn until(&mut self, pred: impl Fn(&Value) -> bool) -> Value {
        let end = Instant::now() + Duration::from_secs(2);
        while Instant::now() < end {
            for v in self.collect(Duration::from_millis(20)) {
                if pred(&v) {
                    return v;
                }
            }
        }
        panic!("no such message within 2 s");
    }

    /// Every message until one satisfies `pred` (within 3 s), that one last: nothing before it
    /// is lost.
    fn log_until(&mut self, pred: impl Fn(&Value) -> bool) -> Vec<Value> {
        let end = Instant::now() + Duration::from_secs(3);
        let mut log = vec![];
        while Instant::now() < end {
            let got = self.collect(Duration::from_millis(20));
            if let Some(i) = got.iter().position(&pred) {
                log.extend(got.into_iter().take(i + 1));
                return log;
            }
            log.extend(got);
        }
        panic!("no such message within 3 s");
    }

    fn call(&mut self, service: &str, id: &str) -> Value {
        self.send(json!({"op": "call_service", "id": id, "service": service, "args": {}}));
        self.until(|v| v["op"] == "service_response" && v["id"] == id)
    }
}

fn is_joint(v: &Value) -> bool {
    v["op"] == "publish" && v["topic"] == "/rig/joint_states"
}

fn efforts(msgs: &[Value]) -> Vec<[f64; 2]> {
    msgs.iter()
        .filter(|v| is_joint(v))
        .map(|v| {
            let e = &v["msg"]["effort"];
            [e[0].as_f64().unwrap(), e[1].as_f64().unwrap()]
        })
        .collect()
}

fn errors(msgs: &[Value]) -> Vec<String> {
    msgs.iter()
        .filter(|v| v["op"] == "status" && v["level"] == "error")
        .map(|v| v["msg"].as_str().unwrap().to_string())
        .collect()
}

const P: &str = "/rig/protagonist/current_cmd";
const A: &str = "/rig/adversary/current_cmd";

#[test]
fn the_rig_env_is_the_model_stepped_with_the_same_currents() {
    let t = twin(lockstep());
    let url = t.url("env=pendulum-v0");
    let mut rig = world::make(&url, &EnvParams::new(), &Perturbations::default(), 0.5).unwrap();
    let mut local = world::make(
        "pendulum-v0",
        &EnvParams::new(),
        &Perturbations::default(),
        0.5,
    )
    .unwrap();
    assert_eq!(rig.spec().obs_dim, local.spec().obs_dim);
    assert_eq!(rig.spec().adversary_bound, local.spec().adversary_bound);
    assert_eq!(rig.spec().time_limit, local.spec().time_limit);
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for ep in 0..2 {
        let r0 = rig.reset(Some(ep)).unwrap().to_vec();
        // The rig starts at rest at the bottom.
        let l0 = local
            .set_state(&[std::f64::consts::PI, 0.0])
            .unwrap()
            .to_vec();
        assert!(close(&r0, &l0), "{r0:?} vs {l0:?}");
        let mut steps = 0;
        loop {
            // Past the bounds on purpose. Each motor clamps its own current on a rig, while
            // the pendulum's single actuator clips the *sum* of the raw actions, so the model
            // is given the protagonist's action clamped to its bound.
            let p: f64 = rng.random_range(-3.0..3.0);
            let a = rng.random_range(-2.0..2.0);
            let r = rig.step(&[p], &[a]).unwrap();
            let (ro, rr, rt) = (r.obs.to_vec(), r.reward, r.truncated);
            let (rap, raa) = (r.applied_protagonist[0], r.applied_adversary[0]);
            let l = local.step(&[p.clamp(-2.0, 2.0)], &[a]).unwrap();
            assert!(
                close(&ro, l.obs),
                "ep {ep} step {steps}: {ro:?} vs {:?}",
                l.obs
            );
            assert!((rr - l.reward).abs() < 1e-9, "{rr} vs {}", l.reward);
            assert!((rap - l.applied_protagonist[0]).abs() < 1e-9);
            assert!((raa - l.applied_adversary[0]).abs() < 1e-9);
            assert_eq!(rt, l.truncated);
            steps += 1;
            if rt {
                break;
            }
        }
        assert_eq!(steps, local.spec().time_limit);
        assert!(close(&rig.state(), &local.state()));
    }
}

#[test]
fn the_watchdog_zeroes_a_motor_two_periods_after_its_last_command() {
    // Real time: pendulum-v0 runs at 20 Hz (50 ms periods).
    let t = twin(TwinConfig {
        pacing: Pacing::Realtime,
        ..lockstep()
    });
    let mut c = Raw::connect(&t);
    c.send(json!({"op": "subscribe", "topic": "/rig/joint_states"}));
    c.collect(Duration::from_millis(120));
    c.command(A, -700.0);
    c.command(P, 1500.0);
    let e = efforts(&c.collect(Duration::from_millis(400)));
    let on = e.iter().filter(|x| x[0] == 1500.0).count();
    assert!(
        (1..=2).contains(&on),
        "the command held for 1-2 periods: {e:?}"
    );
    assert!(e.iter().all(|x| x[0] == 0.0 || x[0] == 1500.0), "{e:?}");
    let last = e.iter().rposition(|x| x[0] == 1500.0).unwrap();
    assert!(
        e[last + 1..].len() >= 3 && e[last + 1..].iter().all(|x| *x == [0.0, 0.0]),
        "zero current after the watchdog: {e:?}"
    );
    // The adversary, commanded with the protagonist, expired with it.
    assert!(e.iter().any(|x| x[1] == -700.0));
}

#[test]
fn in_lockstep_an_adversary_command_lasts_two_steps() {
    let t = twin(lockstep());
    let mut c = Raw::connect(&t);
    c.send(json!({"op": "subscribe", "topic": "/rig/joint_states"}));
    c.command(A, 900.0);
    for _ in 0..3 {
        c.command(P, 100.0);
    }
    let e = efforts(&c.collect(Duration::from_millis(200)));
    assert_eq!(e, vec![[100.0, 900.0], [100.0, 900.0], [100.0, 0.0]]);
}

#[test]
fn currents_are_clamped_to_3000_ma_with_a_warning() {
    let t = twin(lockstep());
    let mut c = Raw::connect(&t);
    c.send(json!({"op": "subscribe", "topic": "/rig/joint_states"}));
    c.command(A, -1e9);
    c.command(P, 10_000.0);
    let msgs = c.collect(Duration::from_millis(200));
    assert_eq!(efforts(&msgs), vec![[3000.0, -3000.0]]);
    let warnings = msgs
        .iter()
        .filter(|v| v["op"] == "status" && v["level"] == "warning")
        .count();
    assert_eq!(warnings, 2, "{msgs:?}");
}

#[test]
fn nan_and_malformed_commands_are_refused_and_never_applied() {
    let t = twin(lockstep());
    let mut c = Raw::connect(&t);
    c.send(json!({"op": "subscribe", "topic": "/rig/joint_states"}));
    c.command(P, 800.0);
    assert_eq!(
        efforts(&c.collect(Duration::from_millis(100))),
        vec![[800.0, 0.0]]
    );
    let bad = [
        // What Python's json writes for float('nan') and float('inf').
        format!(r#"{{"op":"publish","topic":"{P}","msg":{{"data":NaN}}}}"#),
        format!(r#"{{"op":"publish","topic":"{P}","msg":{{"data":Infinity}}}}"#),
        format!(r#"{{"op":"publish","topic":"{P}","msg":{{"data":"1000"}}}}"#),
        format!(r#"{{"op":"publish","topic":"{P}","msg":{{"data":null}}}}"#),
        format!(r#"{{"op":"publish","topic":"{P}","msg":{{}}}}"#),
        format!(r#"{{"op":"publish","topic":"{P}"}}"#),
        format!(r#"{{"op":"publish","topic":"{P}","msg":{{"data":1e999}}}}"#),
        r#"{"op":"publish","topic":"/rig/elsewhere","msg":{"data":1}}"#.to_string(),
        r#"{"op":"publish","topic":"#.to_string(),
        r#"{"topic":"/x"}"#.to_string(),
        r#"{"op":"advertise","topic":"/rig/protagonist/current_cmd","type":"std_msgs/String"}"#
            .to_string(),
    ];
    for b in &bad {
        c.send_text(b);
        let msgs = c.collect(Duration::from_millis(60));
        assert_eq!(errors(&msgs).len(), 1, "{b}: {msgs:?}");
        assert!(
            efforts(&msgs).is_empty(),
            "{b} must not step the rig: {msgs:?}"
        );
    }
    c.send_text(&bad[0]);
    let e = errors(&c.collect(Duration::from_millis(60)));
    assert!(e[0].contains("NaN"), "{e:?}");
    // The refused commands were never applied: the next step runs on the next good command,
    // and the state moved by exactly two steps in all.
    c.command(P, 50.0);
    let msgs = c.collect(Duration::from_millis(100));
    assert_eq!(efforts(&msgs), vec![[50.0, 0.0]]);
    let js = msgs.iter().find(|v| is_joint(v)).unwrap();
    assert_eq!(js["msg"]["header"]["seq"], 2, "{js}");
}

#[test]
fn overspeed_ends_the_episode_and_the_motors_stay_off_until_reset() {
    let t = twin(TwinConfig {
        limits: Limits {
            max_speed: 1.0,
            ..Limits::default()
        },
        ..lockstep()
    });
    let mut env = RigEnv::connect(&t.url("env=pendulum-v0")).unwrap();
    env.reset(None).unwrap();
    let mut steps = 0;
    let (truncated, speed) = loop {
        let s = env.step(&[2.0], &[]).unwrap();
        steps += 1;
        if s.truncated || s.terminated {
            assert!(!s.terminated);
            break (s.truncated, env.state()[1]);
        }
    };
    assert!(truncated && speed.abs() > 1.0, "ended at {speed} rad/s");
    assert!(steps < env.spec().time_limit);
    assert_eq!(env.rig_state(), Some(RigState::Overspeed));
    // A raw client commanding full current gets nothing while the rig is latched.
    let mut c = Raw::connect(&t);
    c.send(json!({"op": "subscribe", "topic": "/rig/joint_states"}));
    c.command(P, 3000.0);
    assert_eq!(
        efforts(&c.collect(Duration::from_millis(100))),
        vec![[0.0, 0.0]]
    );
    // The reset brings the rod to rest and clears the latch.
    let obs = env.reset(None).unwrap().to_vec();
    assert_eq!(env.state(), vec![std::f64::consts::PI, 0.0]);
    assert!((obs[0] + 1.0).abs() < 1e-12 && obs[2] == 0.0, "{obs:?}");
    assert_eq!(env.rig_state(), Some(RigState::Running));
    let s = env.step(&[2.0], &[]).unwrap();
    assert!((s.applied_protagonist[0] - 2.0).abs() < 1e-12);
}

#[test]
fn an_emergency_stop_latches_until_it_is_cleared_explicitly() {
    let t = twin(lockstep());
    let mut env = RigEnv::connect(&t.url("env=pendulum-v0")).unwrap();
    env.reset(None).unwrap();
    env.step(&[1.0], &[]).unwrap();
    let mut panel = Raw::connect(&t);
    panel.send(json!({"op": "subscribe", "topic": "/rig/status"}));
    panel.send(json!({"op": "publish", "topic": "/rig/estop", "msg": {"data": true}}));
    panel.until(|v| v["msg"]["values"][0]["value"] == "estop");
    let e = env.step(&[1.0], &[]).unwrap_err();
    assert!(
        matches!(&e, EnvError::Connection(m) if m.contains("emergency stop")),
        "{e}"
    );
    // The trainer's reset cannot clear it, nor can anyone's reset service call.
    let e = env.reset(None).unwrap_err();
    assert!(e.to_string().contains("emergency stop"), "{e}");
    let r = panel.call("/rig/reset", "r1");
    assert_eq!(r["values"]["success"], false, "{r}");
    assert!(r["values"]["message"]
        .as_str()
        .unwrap()
        .contains("clear_estop"));
    // While stopped, commands reach no motor.
    let mut c = Raw::connect(&t);
    c.send(json!({"op": "subscribe", "topic": "/rig/joint_states"}));
    c.command(P, 3000.0);
    assert_eq!(
        efforts(&c.collect(Duration::from_millis(100))),
        vec![[0.0, 0.0]]
    );
    // The explicit clear, then a reset: the rig runs again.
    let r = panel.call("/rig/clear_estop", "c1");
    assert_eq!(r["values"]["success"], true, "{r}");
    assert!(
        r["values"]["message"].as_str().unwrap().contains("cleared"),
        "{r}"
    );
    // A second clear has nothing to clear, and says so.
    let r = panel.call("/rig/clear_estop", "c2");
    assert!(
        r["values"]["message"]
            .as_str()
            .unwrap()
            .contains("no emergency stop"),
        "{r}"
    );
    env.reset(None).unwrap();
    let s = env.step(&[1.0], &[]).unwrap();
    assert!((s.applied_protagonist[0] - 1.0).abs() < 1e-12);
}

#[test]
fn unknown_services_and_topics_are_refused() {
    let t = twin(lockstep());
    let mut c = Raw::connect(&t);
    c.send(json!({"op": "call_service", "id": "x", "service": "/rig/launch", "args": {}}));
    c.send(json!({"op": "subscribe", "topic": "/rig/secret"}));
    c.send(json!({"op": "subscribe", "topic": "/rig/joint_states", "type": "std_msgs/String"}));
    let msgs = c.collect(Duration::from_millis(150));
    let r = msgs.iter().find(|v| v["op"] == "service_response").unwrap();
    assert_eq!(r["result"], false, "{r}");
    assert_eq!(r["id"], "x", "{r}");
    let e = errors(&msgs);
    assert_eq!(e.len(), 3, "{e:?}");
    assert!(
        e[0].contains("/rig/launch") && e[1].contains("/rig/secret"),
        "{e:?}"
    );
}

#[test]
fn a_url_whose_model_is_not_the_rigs_is_refused_by_name() {
    let t = twin(lockstep());
    let e = RigEnv::connect(&t.url("env=pendulum-v1")).err().unwrap();
    let m = e.to_string();
    assert!(
        m.contains("pendulum-v0") && m.contains("pendulum-v1"),
        "{m}"
    );
}

/// `ara3c rig twin --lockstep --env pendulum-v0` as a process on `port` (0 = any).
fn spawn_twin(port: u16) -> Server {
    Server::lockstep_twin("pendulum-v0", port, &[])
}

#[test]
fn a_killed_twin_is_a_connection_error_and_reset_reconnects() {
    let mut child = spawn_twin(0);
    let port = child.port();
    let url = format!("rig://ws://127.0.0.1:{port}?env=pendulum-v0&timeout_ms=1000");
    let mut env = world::make(&url, &EnvParams::new(), &Perturbations::default(), 0.0).unwrap();
    env.reset(None).unwrap();
    env.step(&[0.5], &[]).unwrap();
    child.kill();
    let e = env.step(&[0.5], &[]).unwrap_err();
    assert!(matches!(e, EnvError::Connection(_)), "{e}");
    assert!(matches!(env.step(&[0.5], &[]), Err(EnvError::NotReset)));
    let e = env.reset(None).unwrap_err();
    assert!(matches!(e, EnvError::Connection(_)), "{e}");
    assert!(e.to_string().contains(&port.to_string()), "{e}");
    let mut child = spawn_twin(port);
    let obs = env.reset(None).unwrap().to_vec();
    assert!(
        (obs[0] + 1.0).abs() < 1e-12,
        "at rest at the bottom: {obs:?}"
    );
    env.step(&[0.5], &[]).unwrap();
    child.kill();
}

#[test]
fn a_stalled_rig_is_a_connection_error_within_the_timeout() {
    // A rig that says who it is and then never publishes a joint state again.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let server = std::thread::spawn(move || {
        let (s, _) = listener.accept().unwrap();
        let mut ws = tungstenite::accept(s).unwrap();
        let status = json!({"op": "publish", "topic": "/rig/status", "msg":
            {"level": 0, "name": "rig", "message": "", "hardware_id": "pendulum-v0",
             "values": [{"key": "state", "value": "running"}]}});
        ws.send(Message::text(status.to_string())).unwrap();
        while let Ok(m) = ws.read() {
            let v: Value = match m {
                Message::Text(t) => serde_json::from_str(&t).unwrap(),
                _ => continue,
            };
            if v["op"] == "call_service" {
                let js = json!({"op": "publish", "topic": "/rig/joint_states", "msg": {
                    "name": ["protagonist_motor", "adversary_motor"], "position": [3.0, 3.0],
                    "velocity": [0.0, 0.0], "effort": [0.0, 0.0]}});
                ws.send(Message::text(js.to_string())).unwrap();
                let r = json!({"op": "service_response", "id": v["id"], "service": v["service"],
                    "values": {"success": true, "message": ""}, "result": true});
                ws.send(Message::text(r.to_string())).unwrap();
            }
        }
    });
    let mut env =
        RigEnv::connect(&format!("rig://ws://{addr}?env=pendulum-v0&timeout_ms=150")).unwrap();
    env.reset(None).unwrap();
    assert_eq!(env.state(), vec![3.0, 0.0]);
    let t0 = Instant::now();
    let e = env.step(&[0.5], &[]).unwrap_err();
    assert!(
        matches!(&e, EnvError::Connection(m) if m.contains("150 ms")),
        "{e}"
    );
    assert!(t0.elapsed() < Duration::from_secs(2));
    drop(env);
    server.join().unwrap();
}

#[test]
fn train_drives_a_twin_end_to_end() {
    let mut child = spawn_twin(0);
    let port = child.port();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let url = format!("rig://ws://127.0.0.1:{port}?env=pendulum-v0");
    let out = common::ara3c(&[
        "train",
        "--env",
        &url,
        "--episodes",
        "2",
        "--workers",
        "1",
        "--out",
        run.to_str().unwrap(),
    ]);
    child.kill();
    assert!(out.status.success(), "{}", common::stderr(&out));
    let progress = std::fs::read_to_string(run.join("progress.csv")).unwrap();
    assert_eq!(progress.lines().count(), 3, "{progress}");
    assert!(run.join("policy.safetensors").exists());
}

#[test]
fn the_twin_refuses_a_model_that_is_not_a_rod_in_one_line() {
    let out = common::ara3c(&["rig", "twin", "--env", "bandit", "--listen", "127.0.0.1:0"]);
    assert!(!out.status.success());
    let err = common::stderr(&out);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("bandit") && err.contains("theta"), "{err}");
}

/// rig-v0 with a thermal budget of `limit` seconds at 1500 mA and a cool-down of `cooldown` s.
fn hot_rig(pacing: Pacing, limit: f64, cooldown: f64) -> TwinConfig {
    let mut physics = EnvParams::new();
    physics.set("thermal_limit_s", limit);
    physics.set("cooldown_s", cooldown);
    TwinConfig {
        physics,
        pacing,
        ..TwinConfig::new("rig-v0")
    }
}

fn status_value(v: &Value, key: &str) -> Option<String> {
    v["msg"]["values"]
        .as_array()?
        .iter()
        .find(|kv| kv["key"] == key)
        .and_then(|kv| kv["value"].as_str())
        .map(String::from)
}

fn is_status(v: &Value, state: &str) -> bool {
    v["op"] == "publish"
        && v["topic"] == "/rig/status"
        && status_value(v, "state").as_deref() == Some(state)
}

#[test]
fn a_spent_thermal_budget_pauses_the_real_time_rig_behind_the_contract() {
    // 0.2 s of budget at 1500 mA: a few periods at 3000 mA spend it; the rig then cools 0.8 s.
    let t = twin(hot_rig(Pacing::Realtime, 0.2, 0.8));
    let mut raw = Raw::connect(&t);
    raw.send(json!({"op": "subscribe", "topic": "/rig/status"}));
    raw.send(json!({"op": "subscribe", "topic": "/rig/joint_states"}));
    assert_eq!(raw.call("/rig/reset", "r1")["values"]["success"], true);
    // Full current for ~0.3 s (a command every period, or the watchdog cuts it).
    let end = Instant::now() + Duration::from_millis(300);
    while Instant::now() < end {
        raw.command(P, 3000.0);
        raw.collect(Duration::from_millis(15));
    }
    raw.send(json!({"op": "call_service", "id": "r2", "service": "/rig/reset", "args": {}}));
    let log = raw.log_until(|v| v["op"] == "service_response" && v["id"] == "r2");
    let cooling = log
        .iter()
        .find(|v| is_status(v, "cooling"))
        .expect("the status says `cooling` before the answer");
    let left: f64 = status_value(cooling, "cooldown_remaining_s")
        .unwrap()
        .parse()
        .unwrap();
    assert!((left - 0.8).abs() < 0.05, "{cooling}");
    assert_eq!(cooling["msg"]["level"], 1);
    let refused = log.last().unwrap();
    assert_eq!(refused["values"]["success"], false, "{refused}");
    let why = refused["values"]["message"].as_str().unwrap();
    assert!(why.contains("cooling"), "{why}");
    // While cooling: commands change nothing, a second reset is refused with the time left.
    raw.command(P, 3000.0);
    let during = raw.collect(Duration::from_millis(200));
    let e = efforts(&during);
    assert!(!e.is_empty() && e.iter().all(|c| *c == [0.0, 0.0]), "{e:?}");
    let again = raw.call("/rig/reset", "r3");
    assert_eq!(again["values"]["success"], false);
    assert!(again["values"]["message"]
        .as_str()
        .unwrap()
        .contains("s left"));
    // The cool-down ends on the rig's clock: budget refilled, motors off until a reset.
    let done = raw.until(|v| is_status(v, "terminated"));
    assert_eq!(status_value(&done, "motor_heat").as_deref(), Some("0.0000"));
    assert_eq!(raw.call("/rig/reset", "r4")["values"]["success"], true);
    raw.command(P, 3000.0);
    let after = raw.collect(Duration::from_millis(150));
    assert!(
        efforts(&after).iter().any(|c| c[0] == 3000.0),
        "the motors drive again: {:?}",
        efforts(&after)
    );
}

#[test]
fn the_client_waits_through_a_cool_down_instead_of_failing() {
    let t = twin(hot_rig(Pacing::Realtime, 0.2, 0.8));
    let mut env = RigEnv::connect(&t.url("time_limit=10&timeout_ms=500")).unwrap();
    for episode in 0..3 {
        let t0 = Instant::now();
        env.reset(None).unwrap();
        let waited = t0.elapsed();
        // The first episode spends the budget (full current, 10 periods), so every later
        // reset waits the cool-down out; the timeout (0.5 s) is shorter than the pause.
        if episode == 0 {
            assert!(waited < Duration::from_millis(500), "{waited:?}");
        } else {
            assert!(waited >= Duration::from_millis(700), "{waited:?}");
        }
        let mut steps = 0;
        loop {
            let s = env.step(&[2.0], &[]).unwrap();
            steps += 1;
            if s.terminated || s.truncated {
                break;
            }
        }
        assert_eq!(steps, 10, "a whole episode after the pause");
        assert_eq!(env.rig_state(), Some(RigState::Running));
    }
    let (pauses, seconds) = env.cooldowns();
    assert_eq!(pauses, 2);
    assert!((seconds - 1.6).abs() < 0.1, "{seconds}");
}

#[test]
fn in_lockstep_a_cool_down_passes_in_simulated_time() {
    // 600 s of cool-down: in lock-step it costs no wall time, and the stamps jump by it.
    let t = twin(hot_rig(Pacing::Lockstep, 0.2, 600.0));
    let mut raw = Raw::connect(&t);
    raw.send(json!({"op": "subscribe", "topic": "/rig/status"}));
    raw.send(json!({"op": "subscribe", "topic": "/rig/joint_states"}));
    assert_eq!(raw.call("/rig/reset", "r1")["values"]["success"], true);
    for _ in 0..10 {
        raw.command(P, 3000.0);
    }
    let log = raw.log_until(|v| is_joint(v) && v["msg"]["header"]["seq"] == 11);
    let before = log.last().unwrap().clone();
    let t0 = Instant::now();
    raw.send(json!({"op": "call_service", "id": "r2", "service": "/rig/reset", "args": {}}));
    let log = raw.log_until(|v| v["op"] == "service_response" && v["id"] == "r2");
    assert!(t0.elapsed() < Duration::from_secs(1));
    let cooling = log.iter().find(|v| is_status(v, "cooling")).unwrap();
    assert_eq!(
        status_value(cooling, "cooldown_remaining_s").as_deref(),
        Some("600.000")
    );
    let first = log.iter().find(|v| is_joint(v)).unwrap();
    let ok = log.last().unwrap();
    assert_eq!(ok["values"]["success"], true, "{ok}");
    assert!(ok["values"]["message"]
        .as_str()
        .unwrap()
        .contains("600.0 s (simulated)"));
    let stamp = |v: &Value| v["msg"]["header"]["stamp"]["secs"].as_f64().unwrap();
    assert!(stamp(first) - stamp(&before) >= 600.0, "{before} {first}");

    // The client notes the pause and goes on.
    let t = twin(hot_rig(Pacing::Lockstep, 0.2, 600.0));
    let mut env = RigEnv::connect(&t.url("time_limit=10")).unwrap();
    for _ in 0..3 {
        env.reset(None).unwrap();
        for _ in 0..10 {
            env.step(&[2.0], &[]).unwrap();
        }
    }
    assert_eq!(env.cooldowns(), (2, 1200.0));
}

#[test]
fn training_waits_through_the_rigs_cool_downs() {
    // A real-time twin whose motors overheat within an episode (1 mA counts as continuous use)
    // and cool down for half a second: training pauses at each reset and loses nothing.
    let twin = Server::start(
        Command::new(env!("CARGO_BIN_EXE_ara3c"))
            .args(["rig", "twin", "--listen", "127.0.0.1:0"])
            .args(["--thermal-limit-s", "0.2", "--thermal-current-ma", "1"])
            .args(["--cooldown-s", "0.5"])
            .stderr(Stdio::inherit()),
    );
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let url = format!("rig://ws://{}?time_limit=10", twin.addr);
    let t0 = Instant::now();
    let out = common::ara3c(&[
        "train",
        "--env",
        &url,
        "--episodes",
        "3",
        "--workers",
        "1",
        "--out",
        run.to_str().unwrap(),
    ]);
    let err = common::stderr(&out);
    assert!(out.status.success(), "{err}");
    let waits = err.lines().filter(|l| l.contains("waiting 0.5 s")).count();
    assert_eq!(waits, 2, "{err}");
    assert!(t0.elapsed() >= Duration::from_secs(1), "{:?}", t0.elapsed());
    assert!(
        !err.contains("reconnecting"),
        "a pause is not a failure: {err}"
    );
    let progress = std::fs::read_to_string(run.join("progress.csv")).unwrap();
    assert_eq!(progress.lines().count(), 4, "{progress}");
}
