//! The rig over ROS: a rosbridge v2 endpoint (JSON over WebSocket) between ara3c and a
//! pendulum rig, and the twin that serves a model behind the same contract.
//!
//! A real rig is a ROS node; rosbridge (`ROSBRIDGE_PROTOCOL.md` of RobotWebTools/rosbridge_suite)
//! is how ROS users reach one from another language. The topic contract is `docs/rig.md (ROS connection)`:
//! the rig publishes its joint state (angle, velocity, both motors' currents in `effort`, a
//! stamp) and a status; ara3c publishes current commands (mA) for the protagonist and adversary
//! motors; services reset the rod to rest at the bottom and clear a latched emergency stop.
//!
//! - [`twin`]: `ara3c rig twin` — a registered environment behind the contract, in real time or
//!   lock-step, with the rig's safety layer (it never trusts the trainer).
//! - [`client`]: [`RigEnv`], an [`Env`](crate::env::Env) for `rig://ws://HOST:PORT[?...]`.
//! - [`protocol`]: the rosbridge messages and the ROS message shapes of the contract.
//!
//! Why tokio-tungstenite + serde_json and not `roslibrust`: roslibrust's rosbridge backend is a
//! client only (the twin needs a server), it brings its own older tokio-tungstenite (0.17), it
//! needs message types generated from `.msg` files, and it reconnects by itself in the
//! background, which hides exactly the connection loss the `Env` contract must report as
//! [`EnvError::Connection`](crate::env::EnvError::Connection). The protocol subset the contract
//! uses is six JSON ops, checked against the reference Python client `roslibpy` in
//! `tests/rig_python.rs`.

pub mod client;
pub mod protocol;
pub mod twin;

pub use client::RigEnv;
pub use twin::{TwinConfig, TwinHandle};

use crate::env::EnvError;
use serde::{Deserialize, Serialize};

/// The URL scheme of a rig reached through rosbridge.
pub const SCHEME: &str = "rig://";

/// The environment a rig URL and `ara3c rig twin` default to: the rig model.
pub const DEFAULT_ENV: &str = "rig-v0";

/// The motor drivers' current limit: commands are clamped to ±this (mA).
pub const MAX_CURRENT_MA: f64 = 3000.0;

/// Whether `name` names a rig over rosbridge.
pub fn is_rig(name: &str) -> bool {
    name.starts_with(SCHEME)
}

/// Names and ROS types of the contract's topics and services. The message *shapes* are fixed
/// (see `docs/rig.md (ROS connection)`); names and type strings are configurable, e.g. for a rig whose
/// driver uses other names, or ROS 2's `sensor_msgs/msg/JointState` spelling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Contract {
    /// The rig's joint state: one joint per motor (both on the rod's axis: same position and
    /// velocity), `effort` = the current the motor drew, in mA.
    pub joint_state_topic: String,
    pub joint_state_type: String,
    /// Names of the two motors' joints in the joint state (protagonist, adversary).
    pub joint_names: [String; 2],
    /// Current command of the protagonist motor (mA, `data`).
    pub protagonist_topic: String,
    /// Current command of the adversary motor (mA, `data`).
    pub adversary_topic: String,
    pub current_type: String,
    /// The rig's safety state: `running`, `overspeed`, `estop`; `hardware_id` names the model.
    pub status_topic: String,
    pub status_type: String,
    /// `data: true` latches the emergency stop (motors off) until `clear_estop_service`.
    pub estop_topic: String,
    pub estop_type: String,
    /// Brings the rod to rest at the bottom and starts a new episode (refused under e-stop).
    pub reset_service: String,
    /// The explicit reset of a latched emergency stop.
    pub clear_estop_service: String,
    pub trigger_type: String,
    /// Stamp field names: `ros1` (`secs`/`nsecs`, with `seq`) or `ros2` (`sec`/`nanosec`).
    pub stamp: StampStyle,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StampStyle {
    Ros1,
    Ros2,
}

impl Default for Contract {
    fn default() -> Self {
        Contract {
            joint_state_topic: "/rig/joint_states".into(),
            joint_state_type: "sensor_msgs/JointState".into(),
            joint_names: ["protagonist_motor".into(), "adversary_motor".into()],
            protagonist_topic: "/rig/protagonist/current_cmd".into(),
            adversary_topic: "/rig/adversary/current_cmd".into(),
            current_type: "std_msgs/Float64".into(),
            status_topic: "/rig/status".into(),
            status_type: "diagnostic_msgs/DiagnosticStatus".into(),
            estop_topic: "/rig/estop".into(),
            estop_type: "std_msgs/Bool".into(),
            reset_service: "/rig/reset".into(),
            clear_estop_service: "/rig/clear_estop".into(),
            trigger_type: "std_srvs/Trigger".into(),
            stamp: StampStyle::Ros1,
        }
    }
}

impl Contract {
    /// Reads a contract from a TOML file (every key optional; unknown keys are errors).
    pub fn load(path: &std::path::Path) -> anyhow::Result<Contract> {
        use anyhow::Context;
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the rig contract {}", path.display()))?;
        let c: Contract = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), one_line(e.message())))?;
        c.validate().map_err(anyhow::Error::msg)?;
        Ok(c)
    }

    /// Every name non-empty, topics and services distinct.
    pub fn validate(&self) -> Result<(), String> {
        let names = [
            ("joint_state_topic", &self.joint_state_topic),
            ("protagonist_topic", &self.protagonist_topic),
            ("adversary_topic", &self.adversary_topic),
            ("status_topic", &self.status_topic),
            ("estop_topic", &self.estop_topic),
            ("reset_service", &self.reset_service),
            ("clear_estop_service", &self.clear_estop_service),
        ];
        for (i, (k, v)) in names.iter().enumerate() {
            if v.trim().is_empty() {
                return Err(format!("rig contract: `{k}` is empty"));
            }
            if let Some((k2, _)) = names[..i].iter().find(|(_, w)| w == v) {
                return Err(format!("rig contract: `{k}` and `{k2}` are both `{v}`"));
            }
        }
        Ok(())
    }
}

pub(crate) fn one_line(s: impl std::fmt::Display) -> String {
    s.to_string()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

/// A parsed `rig://ws://HOST:PORT[/PATH][?key=value&...]`.
#[derive(Clone, Debug, PartialEq)]
pub struct RigUrl {
    /// The WebSocket URL (`ws://HOST:PORT/...`).
    pub ws: String,
    /// The model the trainer computes observations and rewards with (`env=`, default
    /// [`DEFAULT_ENV`]); it must be the environment the rig (or twin) is.
    pub env: String,
    /// A contract file (`contract=PATH`), else the default contract.
    pub contract: Option<String>,
    /// How long a step or reset waits for the rig before it is a connection failure
    /// (`timeout_ms=`, default 2000).
    pub timeout_ms: u64,
    /// The model's parameters (every other key), in the order given.
    pub params: Vec<(String, String)>,
}

fn bad_url(url: &str, why: impl std::fmt::Display) -> EnvError {
    EnvError::InvalidParameter {
        name: "env".into(),
        reason: format!("`{url}` is not a rig://ws://HOST:PORT[?env=NAME&...] URL: {why}"),
    }
}

impl RigUrl {
    pub fn parse(url: &str) -> Result<RigUrl, EnvError> {
        let rest = url
            .strip_prefix(SCHEME)
            .ok_or_else(|| bad_url(url, format!("it must start with {SCHEME}")))?;
        if !rest.starts_with("ws://") {
            return Err(bad_url(url, "the rosbridge address must be ws://HOST:PORT"));
        }
        let (ws, query) = rest.split_once('?').unwrap_or((rest, ""));
        let authority = ws["ws://".len()..].split('/').next().unwrap_or("");
        let (host, port) = authority
            .rsplit_once(':')
            .ok_or_else(|| bad_url(url, "no :PORT"))?;
        if host.is_empty() {
            return Err(bad_url(url, "no HOST"));
        }
        port.parse::<u16>()
            .map_err(|_| bad_url(url, format!("port `{port}` is not a number 0-65535")))?;
        let mut out = RigUrl {
            ws: ws.to_string(),
            env: DEFAULT_ENV.to_string(),
            contract: None,
            timeout_ms: 2000,
            params: vec![],
        };
        let mut seen: Vec<String> = vec![];
        for part in query.split('&').filter(|p| !p.is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| bad_url(url, format!("`{part}` is not key=value")))?;
            if seen.iter().any(|s| s == k) {
                return Err(bad_url(url, format!("`{k}` is given twice")));
            }
            seen.push(k.to_string());
            match k {
                "env" => {
                    if is_rig(v) || crate::remote::is_remote(v) {
                        return Err(bad_url(url, "env= must name a registered environment"));
                    }
                    crate::env::registry::entry(v).map_err(|e| bad_url(url, e))?;
                    out.env = v.to_string();
                }
                "contract" => out.contract = Some(v.to_string()),
                "timeout_ms" => {
                    out.timeout_ms = v
                        .parse()
                        .ok()
                        .filter(|t| *t > 0)
                        .ok_or_else(|| bad_url(url, "timeout_ms must be a positive integer"))?
                }
                "difficulty" => {
                    return Err(bad_url(
                        url,
                        "the difficulty is the trainer's (--difficulty / the schedule), not a URL setting",
                    ))
                }
                _ => out.params.push((k.to_string(), v.to_string())),
            }
        }
        Ok(out)
    }

    /// The model's parameters as an `EnvParams` table, each value read as its field's kind.
    pub fn env_params(&self) -> Result<crate::env::params::EnvParams, EnvError> {
        let fields = crate::env::registry::parameters(&self.env)?;
        let mut t = toml::Table::new();
        for (k, v) in &self.params {
            let f =
                fields
                    .iter()
                    .find(|f| f.name == k)
                    .ok_or_else(|| EnvError::InvalidParameter {
                        name: k.clone(),
                        reason: format!("{} has no such parameter (in the rig URL)", self.env),
                    })?;
            let value = crate::fields::to_value(f.kind, v).map_err(|reason| {
                EnvError::InvalidParameter {
                    name: k.clone(),
                    reason,
                }
            })?;
            t.insert(k.clone(), value);
        }
        Ok(crate::env::params::EnvParams(t))
    }
}

/// The spec a rig URL trains with: the model's (URL parameters, then `params` over them),
/// named by the URL. No connection is needed.
pub fn rig_spec(
    url: &str,
    params: &crate::env::params::EnvParams,
) -> Result<crate::env::EnvSpec, EnvError> {
    let u = RigUrl::parse(url)?;
    let mut p = u.env_params()?;
    p.merge(params.0.clone());
    let mut spec = crate::env::registry::spec(&u.env, &p)?;
    twin::check_model(&spec).map_err(|reason| EnvError::InvalidParameter {
        name: "env".into(),
        reason,
    })?;
    spec.name = url.to_string();
    // The adversary starts at difficulty 0, like every environment the registry builds.
    spec.adversary_bound = 0.0;
    Ok(spec)
}

/// What setting physics parameter `key` for the rig at `url` does: it changes only the client's
/// model of the rig (its spec, reward and observations, e.g. `actuator`), never the rig, whose
/// physics is its own.
pub fn physics_note(url: &str, key: &str) -> String {
    format!(
        "`{key}` on {url} changes only ara3c's model of the rig (its reward and observations), not the rig's physics (for a twin, start `ara3c rig twin` with --{} instead)",
        key.replace('_', "-")
    )
}

/// The parameter table of the model a rig URL names.
pub fn rig_parameters(url: &str) -> Result<Vec<crate::fields::Field>, EnvError> {
    crate::env::registry::parameters(&RigUrl::parse(url)?.env)
}

/// Connects to the rig at `url` (one connection per call: one worker per rig).
pub fn make_rig(
    url: &str,
    params: &crate::env::params::EnvParams,
) -> Result<Box<dyn crate::env::Env>, EnvError> {
    Ok(Box::new(RigEnv::connect_with(url, params)?))
}

/// Protagonist torque (the model's action units) per mA: full current is the model's bound.
pub fn units_per_ma(action_bound: f64) -> f64 {
    action_bound / MAX_CURRENT_MA
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_parse_and_bad_ones_are_named() {
        let u = RigUrl::parse("rig://ws://127.0.0.1:9090?env=pendulum-v0&mass=1.5&timeout_ms=50")
            .unwrap();
        assert_eq!(u.ws, "ws://127.0.0.1:9090");
        assert_eq!(u.env, "pendulum-v0");
        assert_eq!(u.timeout_ms, 50);
        assert_eq!(u.params, vec![("mass".to_string(), "1.5".to_string())]);
        assert_eq!(RigUrl::parse("rig://ws://h:1").unwrap().env, DEFAULT_ENV);
        for bad in [
            "ws://h:1",
            "rig://h:1",
            "rig://ws://h",
            "rig://ws://:1",
            "rig://ws://h:99999",
            "rig://ws://h:1?env",
            "rig://ws://h:1?env=nope",
            "rig://ws://h:1?difficulty=1",
            "rig://ws://h:1?timeout_ms=0",
            "rig://ws://h:1?m=1&m=2",
        ] {
            let e = RigUrl::parse(bad).unwrap_err().to_string();
            assert!(e.contains("env") && e.contains(bad), "{e}");
        }
    }

    #[test]
    fn contract_files_are_checked() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "joint_state_topic = \"/a\"\nstamp = \"ros2\"\n").unwrap();
        let c = Contract::load(&p).unwrap();
        assert_eq!(c.joint_state_topic, "/a");
        assert_eq!(c.stamp, StampStyle::Ros2);
        std::fs::write(&p, "joint_state_topc = \"/a\"\n").unwrap();
        let e = Contract::load(&p).unwrap_err().to_string();
        assert!(e.contains("joint_state_topc"), "{e}");
        std::fs::write(&p, "status_topic = \"/rig/estop\"\n").unwrap();
        let e = Contract::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("estop_topic") && e.contains("status_topic"),
            "{e}"
        );
    }
}
