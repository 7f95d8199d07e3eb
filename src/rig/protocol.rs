//! The rosbridge v2 messages the contract uses (JSON with an `op` field) and the ROS message
//! shapes carried in them: `sensor_msgs/JointState`, `std_msgs/Float64`, `std_msgs/Bool`,
//! `diagnostic_msgs/DiagnosticStatus` and `std_srvs/Trigger`'s response.
//!
//! Incoming messages are read from `serde_json::Value` by hand rather than into derived structs,
//! so that every malformed message gets a one-line reason naming the field (a rosbridge
//! `status` error back to the sender) instead of serde's generic text.

use super::{Contract, StampStyle};
use serde_json::{json, Map, Value};

/// A rosbridge message from a client, checked for the fields its op needs.
#[derive(Clone, Debug, PartialEq)]
pub enum Incoming {
    Advertise {
        topic: String,
        kind: String,
    },
    Unadvertise,
    Publish {
        topic: String,
        msg: Value,
    },
    Subscribe {
        topic: String,
        kind: Option<String>,
    },
    Unsubscribe {
        topic: String,
    },
    CallService {
        service: String,
    },
    /// `set_level` and other ops the twin accepts and ignores.
    Ignored,
}

/// A parsed message with its (optional) `id`, which replies echo.
#[derive(Debug)]
pub struct Envelope {
    pub id: Option<Value>,
    pub op: String,
    pub body: Result<Incoming, String>,
}

fn text(m: &Map<String, Value>, key: &str, op: &str) -> Result<String, String> {
    match m.get(key) {
        Some(Value::String(s)) => Ok(s.clone()),
        Some(_) => Err(format!("`{op}`: `{key}` must be a string")),
        None => Err(format!("`{op}` needs `{key}`")),
    }
}

/// Parses one text frame. `Err` is a frame that is not a rosbridge message at all.
pub fn parse(frame: &str) -> Result<Envelope, String> {
    let v: Value = serde_json::from_str(frame).map_err(|e| {
        // Python's json (roslibpy) writes NaN and Infinity as bare words, which JSON lacks.
        if ["NaN", "Infinity"].iter().any(|w| frame.contains(w)) {
            "rejected: the message holds NaN or Infinity (values must be finite numbers)"
                .to_string()
        } else {
            format!("not JSON: {}", super::one_line(e))
        }
    })?;
    let Value::Object(m) = v else {
        return Err("a rosbridge message must be a JSON object".into());
    };
    let op = match m.get("op") {
        Some(Value::String(s)) => s.clone(),
        _ => return Err("a rosbridge message needs a string `op`".into()),
    };
    let id = m.get("id").cloned();
    let body = (|| {
        Ok(match op.as_str() {
            "advertise" => Incoming::Advertise {
                topic: text(&m, "topic", &op)?,
                kind: text(&m, "type", &op)?,
            },
            "unadvertise" => Incoming::Unadvertise,
            "publish" => Incoming::Publish {
                topic: text(&m, "topic", &op)?,
                msg: m.get("msg").cloned().ok_or("`publish` needs `msg`")?,
            },
            "subscribe" => Incoming::Subscribe {
                topic: text(&m, "topic", &op)?,
                kind: m.get("type").and_then(Value::as_str).map(String::from),
            },
            "unsubscribe" => Incoming::Unsubscribe {
                topic: text(&m, "topic", &op)?,
            },
            "call_service" => Incoming::CallService {
                service: text(&m, "service", &op)?,
            },
            "set_level" => Incoming::Ignored,
            other => return Err(format!("op `{other}` is not supported by this rig")),
        })
    })();
    Ok(Envelope { id, op, body })
}

/// The `data` of a `std_msgs/Float64`: a finite number, else why not.
pub fn float64_data(msg: &Value) -> Result<f64, String> {
    match msg.get("data") {
        Some(Value::Number(n)) => n
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("`data` {n} is not a finite number")),
        Some(other) => Err(format!("`data` must be a number, got {other}")),
        None => Err("a std_msgs/Float64 needs `data`".into()),
    }
}

/// The `data` of a `std_msgs/Bool`.
pub fn bool_data(msg: &Value) -> Result<bool, String> {
    msg.get("data")
        .and_then(Value::as_bool)
        .ok_or_else(|| "a std_msgs/Bool needs a boolean `data`".into())
}

fn with_id(mut v: Value, id: &Option<Value>) -> String {
    if let (Some(id), Value::Object(m)) = (id, &mut v) {
        m.insert("id".into(), id.clone());
    }
    v.to_string()
}

/// A rosbridge `status` message (level `error`, `warning` or `info`).
pub fn status(level: &str, msg: &str, id: &Option<Value>) -> String {
    with_id(json!({"op": "status", "level": level, "msg": msg}), id)
}

/// A `std_srvs/Trigger` response.
pub fn trigger_response(service: &str, success: bool, message: &str, id: &Option<Value>) -> String {
    with_id(
        json!({
            "op": "service_response",
            "service": service,
            "values": {"success": success, "message": message},
            "result": true,
        }),
        id,
    )
}

/// A service call the rig cannot serve (`result: false`).
pub fn service_failure(service: &str, message: &str, id: &Option<Value>) -> String {
    with_id(
        json!({"op": "service_response", "service": service, "values": message, "result": false}),
        id,
    )
}

/// A `publish` of `msg` on `topic`.
pub fn publish(topic: &str, msg: Value) -> String {
    json!({"op": "publish", "topic": topic, "msg": msg}).to_string()
}

/// One reading of the rig: what its joint state carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reading {
    pub seq: u64,
    /// Seconds of the stamp.
    pub time: f64,
    pub theta: f64,
    pub thetadot: f64,
    /// Currents the protagonist and adversary motors drew (mA).
    pub currents: [f64; 2],
}

fn stamp(style: StampStyle, time: f64) -> Value {
    let secs = time.floor().max(0.0);
    let nsecs = (((time - secs) * 1e9).round() as u64).min(999_999_999);
    match style {
        StampStyle::Ros1 => json!({"secs": secs as u64, "nsecs": nsecs}),
        StampStyle::Ros2 => json!({"sec": secs as u64, "nanosec": nsecs}),
    }
}

/// A `sensor_msgs/JointState`: both motors are joints on the rod's one axis.
pub fn joint_state(c: &Contract, r: &Reading) -> Value {
    let mut header = json!({"stamp": stamp(c.stamp, r.time), "frame_id": ""});
    if c.stamp == StampStyle::Ros1 {
        header["seq"] = json!(r.seq);
    }
    json!({
        "header": header,
        "name": c.joint_names,
        "position": [r.theta, r.theta],
        "velocity": [r.thetadot, r.thetadot],
        "effort": r.currents,
    })
}

/// Reads a `sensor_msgs/JointState` of the contract (by joint name, so order may differ).
pub fn read_joint_state(c: &Contract, msg: &Value) -> Result<Reading, String> {
    let arr = |k: &str| -> Result<Vec<f64>, String> {
        msg.get(k)
            .and_then(Value::as_array)
            .ok_or_else(|| format!("the joint state lacks `{k}`"))?
            .iter()
            .map(|v| {
                v.as_f64()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| format!("the joint state's `{k}` holds {v}"))
            })
            .collect()
    };
    let names: Vec<&str> = msg
        .get("name")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    let (pos, vel, eff) = (arr("position")?, arr("velocity")?, arr("effort")?);
    let index = |n: &str| -> Result<usize, String> {
        let i = names
            .iter()
            .position(|x| *x == n)
            .ok_or_else(|| format!("the joint state has no joint `{n}` (names: {names:?})"))?;
        if i < pos.len() && i < vel.len() && i < eff.len() {
            Ok(i)
        } else {
            Err(format!(
                "the joint state's arrays are shorter than its names ({n})"
            ))
        }
    };
    let (p, a) = (index(&c.joint_names[0])?, index(&c.joint_names[1])?);
    let header = msg.get("header");
    let st = header.and_then(|h| h.get("stamp"));
    let field = |a: &str, b: &str| {
        st.and_then(|s| s.get(a).or_else(|| s.get(b)))
            .and_then(Value::as_f64)
            .unwrap_or(0.0)
    };
    Ok(Reading {
        seq: header
            .and_then(|h| h.get("seq"))
            .and_then(Value::as_u64)
            .unwrap_or(0),
        time: field("secs", "sec") + field("nsecs", "nanosec") * 1e-9,
        theta: pos[p],
        thetadot: vel[p],
        currents: [eff[p], eff[a]],
    })
}

/// The rig's safety state as its status topic says it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RigState {
    /// Motors follow the commands (within the limits).
    Running,
    /// The speed limit was passed: motors off, the episode is over until a reset.
    Overspeed,
    /// The model ended the episode (a terminal state): motors off until a reset.
    Terminated,
    /// Emergency stop: motors off until `clear_estop`, and reset is refused.
    EStop,
    /// A motor's thermal budget is spent: motors off and reset refused until the cool-down is
    /// over (the status's `cooldown_remaining_s` says how long); then `terminated`.
    Cooling,
}

impl RigState {
    pub fn as_str(self) -> &'static str {
        match self {
            RigState::Running => "running",
            RigState::Overspeed => "overspeed",
            RigState::Terminated => "terminated",
            RigState::EStop => "estop",
            RigState::Cooling => "cooling",
        }
    }

    pub fn parse(s: &str) -> Option<RigState> {
        [
            RigState::Running,
            RigState::Overspeed,
            RigState::Terminated,
            RigState::EStop,
            RigState::Cooling,
        ]
        .into_iter()
        .find(|r| r.as_str() == s)
    }
}

/// A `diagnostic_msgs/DiagnosticStatus` (level 0 OK, 1 WARN, 2 ERROR); `hardware_id` names
/// the model so a client can check it drives the environment it thinks it does. `values` come
/// after `state` (a `KeyValue`'s value is a string in ROS).
pub fn diagnostic(
    state: RigState,
    message: &str,
    hardware_id: &str,
    values: &[(&str, String)],
) -> Value {
    let level = match state {
        RigState::Running => 0,
        RigState::Overspeed | RigState::Terminated | RigState::Cooling => 1,
        RigState::EStop => 2,
    };
    let mut kv = vec![json!({"key": "state", "value": state.as_str()})];
    kv.extend(values.iter().map(|(k, v)| json!({"key": k, "value": v})));
    json!({
        "level": level,
        "name": "rig",
        "message": message,
        "hardware_id": hardware_id,
        "values": kv,
    })
}

/// The value of `key` in a status's `values`, if there.
pub fn diagnostic_value<'a>(msg: &'a Value, key: &str) -> Option<&'a str> {
    msg.get("values")?
        .as_array()?
        .iter()
        .find(|kv| kv.get("key").and_then(Value::as_str) == Some(key))?
        .get("value")?
        .as_str()
}

/// Reads a status: (state, message, hardware_id).
pub fn read_diagnostic(msg: &Value) -> Result<(RigState, String, String), String> {
    let state = msg
        .get("values")
        .and_then(Value::as_array)
        .and_then(|vs| {
            vs.iter()
                .find(|kv| kv.get("key").and_then(Value::as_str) == Some("state"))
        })
        .and_then(|kv| kv.get("value").and_then(Value::as_str))
        .and_then(RigState::parse)
        .ok_or("the rig's status has no known `state` value")?;
    let s = |k: &str| msg.get(k).and_then(Value::as_str).unwrap_or("").to_string();
    Ok((state, s("message"), s("hardware_id")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_states_round_trip_in_both_stamp_styles() {
        for style in [StampStyle::Ros1, StampStyle::Ros2] {
            let c = Contract {
                stamp: style,
                ..Contract::default()
            };
            let r = Reading {
                seq: 7,
                time: 12.25,
                theta: 3.0,
                thetadot: -0.5,
                currents: [1200.0, -30.0],
            };
            let back = read_joint_state(&c, &joint_state(&c, &r)).unwrap();
            assert_eq!(back.theta, r.theta);
            assert_eq!(back.thetadot, r.thetadot);
            assert_eq!(back.currents, r.currents);
            assert!((back.time - r.time).abs() < 1e-9);
        }
    }

    #[test]
    fn malformed_messages_are_named() {
        assert!(parse("{").unwrap_err().contains("not JSON"));
        assert!(parse(r#"{"op":"publish","topic":"/a","msg":{"data":NaN}}"#)
            .unwrap_err()
            .contains("NaN"));
        assert!(parse("[1]").unwrap_err().contains("object"));
        let e = parse(r#"{"op":"publish","msg":{}}"#).unwrap();
        assert!(e.body.unwrap_err().contains("topic"));
        let e = parse(r#"{"op":"fly"}"#).unwrap();
        assert!(e.body.unwrap_err().contains("fly"));
        assert!(float64_data(&json!({"data": "1"})).is_err());
        assert!(float64_data(&json!({})).is_err());
        assert_eq!(float64_data(&json!({"data": -2.5})), Ok(-2.5));
    }
}
