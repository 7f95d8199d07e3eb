//! [`RemoteEnv`]: an [`Env`] whose world lives in a dm_env_rpc server.
//!
//! Why a runtime per environment: the `Env` trait is synchronous and each worker owns its
//! environment, so each `RemoteEnv` owns one connection and a current-thread tokio runtime that
//! runs only inside its own calls (`block_on`), with no thread of its own and no lock shared
//! with other workers.
//!
//! Round trips: a step needs the previous observation, so steps are lock-step, one round trip
//! each. `reset` pipelines its two requests (Reset, then the Step that starts the sequence and
//! returns the first observation) in one round trip.
//!
//! Failures: a connection that drops (or a server that stops answering within
//! [`REQUEST_TIMEOUT`]) makes `step`/`reset` return [`EnvError::Connection`]; the next `reset`
//! reconnects with backoff, creating a fresh world with the same settings.

use super::proto::environment_client::EnvironmentClient;
use super::proto::environment_request::Payload as Req;
use super::proto::environment_response::Payload as Resp;
use super::proto::tensor::{FloatArray, Payload as TPayload};
use super::proto::*;
use super::{names, tensors, RemoteUrl, TOKEN_VAR};
use crate::env::{
    check_difficulty, check_outcome, check_step, ActionBox, Env, EnvError, EnvSpec, Step,
};
use std::collections::HashMap;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

/// A server that does not answer a request within this is treated as gone.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(30);
/// Connection attempts per (re)connect; the waits between them double from 100 ms (≈3 s in all).
pub const CONNECT_ATTEMPTS: u32 = 6;

/// How a request failed: the transport (connection gone), or the server refused it.
enum Failure {
    Transport(String),
    Refused(String),
}

/// An open `Process` stream.
struct Conn {
    tx: mpsc::Sender<EnvironmentRequest>,
    rx: tonic::Streaming<EnvironmentResponse>,
    /// Kept so the HTTP/2 connection lives as long as the stream.
    _client: EnvironmentClient<tonic::transport::Channel>,
}

fn one_line(s: impl std::fmt::Display) -> String {
    s.to_string()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

impl Conn {
    /// Opens a stream; an error says whether retrying could help (not for a refused token).
    ///
    /// `first` is queued before the call starts: some servers (grpcio's) send the response
    /// headers only with the first response, so a client that waits for them before sending
    /// anything would wait forever.
    async fn open(
        authority: &str,
        token: Option<&str>,
        first: Req,
    ) -> Result<Conn, (bool, String)> {
        Self::open_inner(authority, token, first)
            .await
            .map_err(|e| match e.strip_prefix("!") {
                Some(e) => (false, e.to_string()),
                None => (true, e),
            })
    }

    async fn open_inner(authority: &str, token: Option<&str>, first: Req) -> Result<Conn, String> {
        let endpoint = tonic::transport::Endpoint::from_shared(format!("http://{authority}"))
            .map_err(one_line)?
            .connect_timeout(Duration::from_secs(5))
            .tcp_nodelay(true);
        let channel = endpoint.connect().await.map_err(|e| {
            // tonic's Display is "transport error"; the cause says what happened.
            let cause = std::error::Error::source(&e).map(one_line);
            cause.unwrap_or_else(|| one_line(&e))
        })?;
        let mut client = EnvironmentClient::new(channel);
        let (tx, rx) = mpsc::channel(64);
        tx.send(EnvironmentRequest {
            payload: Some(first),
        })
        .await
        .map_err(|_| "the request queue closed".to_string())?;
        let mut req = tonic::Request::new(ReceiverStream::new(rx));
        if let Some(t) = token {
            let v = format!("Bearer {t}")
                .parse()
                .map_err(|_| format!("!{TOKEN_VAR} holds characters not allowed in a header"))?;
            req.metadata_mut().insert("authorization", v);
        }
        let rx = client
            .process(req)
            .await
            .map_err(|s| {
                if s.code() == tonic::Code::Unauthenticated {
                    format!("!{}", one_line(s.message()))
                } else {
                    one_line(s.message())
                }
            })?
            .into_inner();
        Ok(Conn {
            tx,
            rx,
            _client: client,
        })
    }

    async fn send(&self, p: Req) -> Result<(), Failure> {
        self.tx
            .send(EnvironmentRequest { payload: Some(p) })
            .await
            .map_err(|_| Failure::Transport("the connection is closed".into()))
    }

    async fn recv(&mut self) -> Result<Resp, Failure> {
        match tokio::time::timeout(REQUEST_TIMEOUT, self.rx.message()).await {
            Err(_) => Err(Failure::Transport(format!(
                "no answer within {} s",
                REQUEST_TIMEOUT.as_secs()
            ))),
            Ok(Err(status)) => Err(Failure::Transport(one_line(status.message()))),
            Ok(Ok(None)) => Err(Failure::Transport("the server closed the stream".into())),
            Ok(Ok(Some(EnvironmentResponse { payload: None }))) => {
                Err(Failure::Refused("empty response".into()))
            }
            Ok(Ok(Some(EnvironmentResponse {
                payload: Some(Resp::Error(e)),
            }))) => Err(Failure::Refused(one_line(e.message))),
            Ok(Ok(Some(EnvironmentResponse { payload: Some(p) }))) => Ok(p),
        }
    }

    /// Sends all requests, then reads one response per request (pipelined: one round trip).
    /// A refusal does not stop the others being read, so the stream stays in step.
    async fn call_all(&mut self, reqs: Vec<Req>) -> Result<Vec<Result<Resp, String>>, String> {
        let n = reqs.len();
        for r in reqs {
            if let Err(Failure::Transport(e) | Failure::Refused(e)) = self.send(r).await {
                return Err(e);
            }
        }
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            out.push(self.answer().await?);
        }
        Ok(out)
    }

    /// The next response: a refusal is a value, a transport failure an error.
    async fn answer(&mut self) -> Result<Result<Resp, String>, String> {
        match self.recv().await {
            Ok(p) => Ok(Ok(p)),
            Err(Failure::Refused(e)) => Ok(Err(e)),
            Err(Failure::Transport(e)) => Err(e),
        }
    }
}

/// How to send one action: its UID, dtype and per-element bounds (clipped to before sending).
#[derive(Clone, Debug, PartialEq)]
struct ActionSlot {
    uid: u64,
    float32: bool,
    bounds: Option<(Vec<f64>, Vec<f64>)>,
}

/// Where the contract's tensors are in a server's specs.
#[derive(Clone, Debug, PartialEq)]
struct Layout {
    protagonist: ActionSlot,
    adversary: Option<ActionSlot>,
    observation: u64,
    reward: u64,
    discount: Option<u64>,
    applied_p: Option<u64>,
    applied_a: Option<u64>,
    requested: Vec<u64>,
}

fn find<'a>(m: &'a HashMap<u64, TensorSpec>, name: &str) -> Option<(u64, &'a TensorSpec)> {
    m.iter()
        .filter(|(_, s)| s.name == name)
        .min_by_key(|(u, _)| **u)
        .map(|(u, s)| (*u, s))
}

/// The element count of a spec that must be 1-D (`[n]`) or, when `scalar`, `[]`.
fn dim(spec: &TensorSpec, scalar: bool) -> Result<usize, String> {
    match (spec.shape.as_slice(), scalar) {
        ([], true) => Ok(1),
        ([n], false) if *n >= 0 => Ok(*n as usize),
        (s, _) => Err(format!(
            "`{}` has shape {s:?}, expected {}",
            spec.name,
            if scalar { "[] (a scalar)" } else { "[n]" }
        )),
    }
}

fn slot(uid: u64, spec: &TensorSpec, n: usize) -> Result<ActionSlot, String> {
    let float32 = match DataType::try_from(spec.dtype) {
        Ok(DataType::Double) => false,
        Ok(DataType::Float) => true,
        _ => return Err(format!("action `{}` must be float or double", spec.name)),
    };
    Ok(ActionSlot {
        uid,
        float32,
        bounds: tensors::spec_bounds(spec, n),
    })
}

fn max_bound(b: &Option<(Vec<f64>, Vec<f64>)>) -> Option<f64> {
    b.as_ref()
        .map(|(lo, hi)| lo.iter().chain(hi).fold(0.0f64, |m, v| m.max(v.abs())))
}

/// The names of a tensor's `n` values: its own name when it holds one, else `name[i]`.
fn value_names(name: &str, n: usize) -> Vec<String> {
    match n {
        1 => vec![name.to_string()],
        _ => (0..n).map(|i| format!("{name}[{i}]")).collect(),
    }
}

/// Reads a server's specs into an `EnvSpec` and the layout of its tensors.
fn layout(specs: &ActionObservationSpecs, name: &str) -> Result<(EnvSpec, Layout), String> {
    fn need<'a>(
        m: &'a HashMap<u64, TensorSpec>,
        n: &str,
        what: &str,
    ) -> Result<(u64, &'a TensorSpec), String> {
        find(m, n).ok_or_else(|| format!("the server's specs have no {what} named `{n}`"))
    }
    let (pu, ps) = need(&specs.actions, names::PROTAGONIST, "action")?;
    let action_dim = dim(ps, false)?;
    let protagonist = slot(pu, ps, action_dim)?;
    let adversary = find(&specs.actions, names::ADVERSARY)
        .map(|(u, s)| Ok::<_, String>((dim(s, false)?, slot(u, s, dim(s, false)?)?)))
        .transpose()?;
    let (ou, os) = need(&specs.observations, names::OBSERVATION, "observation")?;
    let obs_dim = dim(os, false)?;
    let (ru, rs) = need(&specs.observations, names::REWARD, "observation")?;
    dim(rs, true)?;
    let optional = |n: &str, scalar: bool, len: usize| -> Result<Option<u64>, String> {
        match find(&specs.observations, n) {
            None => Ok(None),
            Some((u, s)) if dim(s, scalar)? == len => Ok(Some(u)),
            Some((_, s)) => Err(format!("`{}` has shape {:?}, expected [{len}]", n, s.shape)),
        }
    };
    let discount = optional(names::DISCOUNT, true, 1)?;
    let applied_p = optional(names::APPLIED_PROTAGONIST, false, action_dim)?;
    let adversary_dim = adversary.as_ref().map_or(0, |(n, _)| *n);
    let applied_a = optional(names::APPLIED_ADVERSARY, false, adversary_dim)?;
    // The protagonist's box: its own bounds, else what the actuator applies at most.
    let applied_bounds = find(&specs.observations, names::APPLIED_PROTAGONIST)
        .and_then(|(_, s)| tensors::spec_bounds(s, action_dim));
    let action = protagonist
        .bounds
        .clone()
        .or(applied_bounds)
        .ok_or_else(|| {
            "the server's specs bound neither `protagonist` nor `applied_protagonist`".to_string()
        })
        .and_then(|(lo, hi)| {
            ActionBox::new(lo, hi).map_err(|e| format!("the server's protagonist bounds: {e}"))
        })?;
    let adversary_bound = match &adversary {
        None => 0.0,
        Some((_, s)) => max_bound(&s.bounds)
            .filter(|b| b.is_finite())
            .ok_or("the server's `adversary` action has no finite bounds")?,
    };
    let time_limit = find(&specs.observations, names::TIME_LIMIT)
        .and_then(|(_, s)| tensors::spec_bounds(s, 1))
        .map_or(0, |(_, hi)| hi[0].max(0.0) as usize);
    let mut requested = vec![ou, ru];
    requested.extend([discount, applied_p, applied_a].into_iter().flatten());
    // Value names from the server's tensor names (`protagonist`, `protagonist[1]`, ...). The
    // world's internal state is not part of the protocol (`state()` is empty), so it has no
    // names, and dm_env_rpc carries no clock.
    let adversary_name = find(&specs.actions, names::ADVERSARY).map_or("", |(_, s)| &s.name);
    let spec = EnvSpec {
        name: name.to_string(),
        obs_dim,
        action_dim,
        adversary_dim,
        action,
        adversary_bound,
        time_limit,
        seconds_per_step: None,
        state_names: vec![],
        action_names: value_names(&ps.name, action_dim),
        adversary_names: value_names(adversary_name, adversary_dim),
    };
    let layout = Layout {
        protagonist,
        adversary: adversary.map(|(_, s)| s),
        observation: ou,
        reward: ru,
        discount,
        applied_p,
        applied_a,
        requested,
    };
    Ok((spec, layout))
}

/// Packs an action as its spec wants, clipped to the spec's bounds (the environment would
/// clip it the same way, and a server must refuse values outside its spec).
fn pack(slot: &ActionSlot, values: &[f64]) -> Tensor {
    let clip = |i: usize, v: f64| match &slot.bounds {
        Some((lo, hi)) => v.clamp(lo[i], hi[i]),
        None => v,
    };
    if slot.float32 {
        let array = values
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let f = clip(i, v) as f32;
                match &slot.bounds {
                    Some((lo, hi)) => f.clamp(lo[i] as f32, hi[i] as f32),
                    None => f,
                }
            })
            .collect();
        Tensor {
            shape: vec![values.len() as i32],
            payload: Some(TPayload::Floats(FloatArray { array })),
        }
    } else {
        let v: Vec<f64> = values
            .iter()
            .enumerate()
            .map(|(i, &v)| clip(i, v))
            .collect();
        tensors::doubles(&v)
    }
}

/// A URL setting's text as a tensor: whole numbers as int64 (uint64 past i64), numbers as
/// doubles, `a,b,...` numbers as a 1-D double tensor, anything else as a string.
fn setting_tensor(text: &str) -> Tensor {
    if let Ok(i) = text.parse::<i64>() {
        return Tensor {
            shape: vec![],
            payload: Some(TPayload::Int64s(tensor::Int64Array { array: vec![i] })),
        };
    }
    if let Ok(u) = text.parse::<u64>() {
        return tensors::scalar_u64(u);
    }
    if let Ok(x) = text.parse::<f64>() {
        return tensors::scalar(x);
    }
    if text.contains(',') {
        if let Ok(v) = text
            .split(',')
            .map(|p| p.trim().parse::<f64>())
            .collect::<Result<Vec<f64>, _>>()
        {
            return tensors::doubles(&v);
        }
    }
    tensors::string(text)
}

/// An environment served over dm_env_rpc (see the module docs).
pub struct RemoteEnv {
    url: RemoteUrl,
    token: Option<String>,
    rt: tokio::runtime::Runtime,
    conn: Option<Conn>,
    spec: EnvSpec,
    layout: Layout,
    difficulty: f64,
    started: bool,
    done: bool,
    /// Steps of the episode in play (for the errors that name one).
    steps: usize,
    obs: Vec<f64>,
    applied_p: Vec<f64>,
    applied_a: Vec<f64>,
    scratch: Vec<f64>,
}

fn conn_err(url: &RemoteUrl, what: impl std::fmt::Display) -> EnvError {
    EnvError::Connection(format!("{}{}: {what}", super::SCHEME, url.authority))
}

/// The server answered with an error: it is there, so reconnecting would not help.
fn refused(url: &RemoteUrl, what: impl std::fmt::Display) -> EnvError {
    EnvError::Refused(format!("{}{}: {what}", super::SCHEME, url.authority))
}

impl RemoteEnv {
    /// Connects (retrying with backoff), creates a world with the URL's settings and
    /// `difficulty`, and joins it. The bearer token, if any, comes from `ARA3C_RPC_TOKEN`.
    pub fn connect(url: &str, difficulty: f64) -> Result<RemoteEnv, EnvError> {
        check_difficulty(difficulty)?;
        let parsed = RemoteUrl::parse(url)?;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| conn_err(&parsed, format!("cannot start the I/O runtime: {e}")))?;
        let token = std::env::var(TOKEN_VAR).ok().filter(|t| !t.is_empty());
        let mut env = RemoteEnv {
            url: parsed,
            token,
            rt,
            conn: None,
            spec: EnvSpec {
                name: url.to_string(),
                obs_dim: 0,
                action_dim: 0,
                adversary_dim: 0,
                action: ActionBox::symmetric(1.0, 0),
                adversary_bound: 0.0,
                time_limit: 0,
                seconds_per_step: None,
                state_names: vec![],
                action_names: vec![],
                adversary_names: vec![],
            },
            layout: Layout {
                protagonist: ActionSlot {
                    uid: 0,
                    float32: false,
                    bounds: None,
                },
                adversary: None,
                observation: 0,
                reward: 0,
                discount: None,
                applied_p: None,
                applied_a: None,
                requested: vec![],
            },
            difficulty,
            started: false,
            done: false,
            steps: 0,
            obs: vec![],
            applied_p: vec![],
            applied_a: vec![],
            scratch: vec![],
        };
        let (spec, layout) = env.open()?;
        env.adopt(spec, layout);
        Ok(env)
    }

    fn adopt(&mut self, spec: EnvSpec, layout: Layout) {
        self.obs = vec![0.0; spec.obs_dim];
        self.applied_p = vec![0.0; spec.action_dim];
        self.applied_a = vec![0.0; spec.adversary_dim];
        self.spec = spec;
        self.layout = layout;
    }

    /// Opens a connection, creates and joins a world; returns the world's spec and layout.
    fn open(&mut self) -> Result<(EnvSpec, Layout), EnvError> {
        let mut last = String::new();
        let mut wait = Duration::from_millis(100);
        for attempt in 0..CONNECT_ATTEMPTS {
            if attempt > 0 {
                std::thread::sleep(wait);
                wait *= 2;
            }
            let create = self.create_request();
            match self.rt.block_on(Conn::open(
                &self.url.authority,
                self.token.as_deref(),
                create,
            )) {
                Ok(conn) => {
                    self.conn = Some(conn);
                    return self.create_and_join();
                }
                Err((false, e)) => return Err(conn_err(&self.url, e)),
                Err((true, e)) => last = e,
            }
        }
        Err(conn_err(
            &self.url,
            format!("cannot connect after {CONNECT_ATTEMPTS} attempts: {last}"),
        ))
    }

    /// CreateWorld with the URL's settings and the difficulty.
    fn create_request(&self) -> Req {
        let mut settings: HashMap<String, Tensor> = self
            .url
            .settings
            .iter()
            .map(|(k, v)| (k.clone(), setting_tensor(v)))
            .collect();
        settings.insert("difficulty".into(), tensors::scalar(self.difficulty));
        Req::CreateWorld(CreateWorldRequest { settings })
    }

    /// Reads the answer to the CreateWorld queued by `Conn::open`, then joins the world.
    fn create_and_join(&mut self) -> Result<(EnvSpec, Layout), EnvError> {
        let created = match self.conn.as_mut() {
            Some(conn) => self.rt.block_on(conn.answer()),
            None => Err("not connected".to_string()),
        };
        let created = created.map_err(|e| {
            self.conn = None;
            conn_err(&self.url, e)
        })?;
        let world = match created {
            Ok(Resp::CreateWorld(r)) => r.world_name,
            Ok(_) => return Err(self.protocol("CreateWorld")),
            Err(e) => {
                self.conn = None;
                return Err(EnvError::InvalidParameter {
                    name: "env".into(),
                    reason: format!("the server refused the world settings: {e}"),
                });
            }
        };
        let join = Req::JoinWorld(JoinWorldRequest {
            world_name: world,
            settings: HashMap::new(),
        });
        match self.call(vec![join])?.remove(0) {
            Ok(Resp::JoinWorld(JoinWorldResponse { specs: Some(specs) })) => {
                layout(&specs, &self.spec_name()).map_err(|e| {
                    self.conn = None;
                    conn_err(&self.url, e)
                })
            }
            Ok(_) => Err(self.protocol("JoinWorld")),
            Err(e) => {
                self.conn = None;
                Err(conn_err(&self.url, format!("JoinWorld refused: {e}")))
            }
        }
    }

    fn spec_name(&self) -> String {
        if self.spec.name.is_empty() {
            format!("{}{}", super::SCHEME, self.url.authority)
        } else {
            self.spec.name.clone()
        }
    }

    /// A response of the wrong kind: the server does not follow the protocol; drop it.
    fn protocol(&mut self, what: &str) -> EnvError {
        self.conn = None;
        self.started = false;
        conn_err(&self.url, format!("unexpected response to {what}"))
    }

    /// Sends `reqs` pipelined and reads their responses; a transport failure drops the
    /// connection and is an `EnvError::Connection`.
    fn call(&mut self, reqs: Vec<Req>) -> Result<Vec<Result<Resp, String>>, EnvError> {
        let Some(conn) = self.conn.as_mut() else {
            return Err(conn_err(
                &self.url,
                "not connected (the connection dropped): call reset to reconnect",
            ));
        };
        match self.rt.block_on(conn.call_all(reqs)) {
            Ok(r) => Ok(r),
            Err(e) => {
                self.conn = None;
                self.started = false;
                Err(conn_err(&self.url, e))
            }
        }
    }

    /// Reads observation `uid` of a step response into `out` (`n` numbers).
    fn read(
        obs: &HashMap<u64, Tensor>,
        uid: u64,
        n: usize,
        out: &mut Vec<f64>,
    ) -> Result<(), String> {
        let t = obs
            .get(&uid)
            .ok_or_else(|| format!("the step response lacks observation {uid}"))?;
        tensors::read_numbers(t, &format!("observation {uid}"), n, out)
    }

    /// Fills the buffers from a step response; returns (state, reward, discount).
    fn absorb(&mut self, r: StepResponse) -> Result<(EnvironmentStateType, f64, f64), EnvError> {
        let state = EnvironmentStateType::try_from(r.state)
            .unwrap_or(EnvironmentStateType::InvalidEnvironmentState);
        let l = &self.layout;
        let o = &r.observations;
        let mut s = std::mem::take(&mut self.scratch);
        let res = (|| {
            Self::read(o, l.observation, self.spec.obs_dim, &mut self.obs)?;
            Self::read(o, l.reward, 1, &mut s)?;
            let reward = s[0];
            let discount = match l.discount {
                Some(u) => {
                    Self::read(o, u, 1, &mut s)?;
                    s[0]
                }
                None => 1.0,
            };
            if let Some(u) = l.applied_p {
                Self::read(o, u, self.spec.action_dim, &mut self.applied_p)?;
            }
            if let Some(u) = l.applied_a {
                Self::read(o, u, self.spec.adversary_dim, &mut self.applied_a)?;
            }
            Ok::<_, String>((reward, discount))
        })();
        self.scratch = s;
        match res {
            Ok((reward, discount)) => Ok((state, reward, discount)),
            Err(e) => {
                self.conn = None;
                self.started = false;
                Err(conn_err(&self.url, e))
            }
        }
    }

    fn step_request(&self) -> StepRequest {
        StepRequest {
            actions: HashMap::new(),
            requested_observations: self.layout.requested.clone(),
        }
    }

    /// Steps `n` times with a constant action, keeping up to `window` requests in flight
    /// (`window = 1` is lock-step). For throughput measurements: the server's own speed
    /// without the round trip. Returns the elapsed time.
    pub fn pipelined_steps(
        &mut self,
        n: usize,
        window: usize,
        protagonist: &[f64],
    ) -> Result<Duration, EnvError> {
        self.reset(None)?;
        let mut req = self.step_request();
        req.actions.insert(
            self.layout.protagonist.uid,
            pack(&self.layout.protagonist, protagonist),
        );
        let url = self.url.clone();
        let conn = self
            .conn
            .as_mut()
            .ok_or_else(|| conn_err(&url, "not connected"))?;
        let t0 = Instant::now();
        let res = self.rt.block_on(async {
            let (mut sent, mut got) = (0usize, 0usize);
            while got < n {
                while sent < n && sent - got < window.max(1) {
                    if conn.send(Req::Step(req.clone())).await.is_err() {
                        return Err("the connection is closed".to_string());
                    }
                    sent += 1;
                }
                match conn.recv().await {
                    Ok(Resp::Step(_)) => got += 1,
                    Ok(_) => return Err("unexpected response to Step".into()),
                    Err(Failure::Refused(e) | Failure::Transport(e)) => return Err(e),
                }
            }
            Ok(())
        });
        let elapsed = t0.elapsed();
        self.started = false;
        res.map_err(|e| conn_err(&url, e))?;
        Ok(elapsed)
    }
}

impl Env for RemoteEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        self.started = false;
        if self.conn.is_none() {
            let (spec, layout) = self.open()?;
            if (spec.obs_dim, spec.action_dim, spec.adversary_dim)
                != (
                    self.spec.obs_dim,
                    self.spec.action_dim,
                    self.spec.adversary_dim,
                )
            {
                self.conn = None;
                return Err(conn_err(
                    &self.url,
                    "after reconnecting, the server's specs have other shapes",
                ));
            }
            self.adopt(spec, layout);
        }
        let mut settings = HashMap::new();
        if let Some(s) = seed {
            settings.insert("seed".to_string(), tensors::scalar_u64(s));
        }
        let mut r = self.call(vec![
            Req::Reset(ResetRequest { settings }),
            Req::Step(self.step_request()),
        ])?;
        let step = r.pop();
        match r.pop() {
            Some(Ok(Resp::Reset(_))) => {}
            Some(Err(e)) => return Err(refused(&self.url, format!("Reset refused: {e}"))),
            _ => return Err(self.protocol("Reset")),
        }
        match step {
            Some(Ok(Resp::Step(s))) => {
                let (state, _, _) = self.absorb(s)?;
                if state != EnvironmentStateType::Running {
                    return Err(self.protocol("the first Step of a sequence"));
                }
            }
            Some(Err(e)) => return Err(refused(&self.url, format!("Step refused: {e}"))),
            _ => return Err(self.protocol("Step")),
        }
        check_outcome(&self.spec.name, &self.obs, 0.0, 0)?;
        self.started = true;
        self.done = false;
        self.steps = 0;
        Ok(&self.obs)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_step(&self.spec, protagonist, adversary, self.started, self.done)?;
        let mut req = self.step_request();
        let l = &self.layout;
        req.actions
            .insert(l.protagonist.uid, pack(&l.protagonist, protagonist));
        if let (Some(slot), false) = (&l.adversary, adversary.is_empty()) {
            req.actions.insert(slot.uid, pack(slot, adversary));
        }
        let resp = match self.call(vec![Req::Step(req)])?.pop() {
            Some(Ok(Resp::Step(s))) => s,
            Some(Err(e)) => {
                return Err(refused(
                    &self.url,
                    format!("the server refused the step: {e}"),
                ))
            }
            _ => return Err(self.protocol("Step")),
        };
        let (state, reward, discount) = self.absorb(resp)?;
        self.steps += 1;
        check_outcome(&self.spec.name, &self.obs, reward, self.steps)?;
        if self.layout.applied_p.is_none() {
            self.applied_p.copy_from_slice(protagonist);
        }
        if self.layout.applied_a.is_none() {
            self.applied_a.fill(0.0);
            let n = adversary.len().min(self.applied_a.len());
            self.applied_a[..n].copy_from_slice(&adversary[..n]);
        }
        let (terminated, truncated) = match state {
            EnvironmentStateType::Running => (false, false),
            // dm_env's convention: a sequence that ends with discount 0 is terminal, one that
            // ends with a non-zero discount was cut (truncated).
            EnvironmentStateType::Terminated => (discount == 0.0, discount != 0.0),
            EnvironmentStateType::Interrupted => {
                self.started = false;
                return Err(conn_err(
                    &self.url,
                    "the world was reset by another client (INTERRUPTED): call reset",
                ));
            }
            EnvironmentStateType::InvalidEnvironmentState => return Err(self.protocol("Step")),
        };
        self.done = terminated || truncated;
        Ok(Step {
            obs: &self.obs,
            reward,
            terminated,
            truncated,
            applied_protagonist: &self.applied_p,
            applied_adversary: &self.applied_a,
        })
    }

    /// A remote world's internal state is not part of the protocol.
    fn state(&self) -> Vec<f64> {
        vec![]
    }

    fn set_state(&mut self, _state: &[f64]) -> Result<&[f64], EnvError> {
        Err(EnvError::InvalidState(
            "a remote environment's state cannot be set (dm_env_rpc has no such request)".into(),
        ))
    }

    /// Takes effect at once on the server (a Reset carrying the difficulty, which ends the
    /// current episode: call `reset` next).
    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        check_difficulty(difficulty)?;
        if difficulty == self.difficulty {
            return Ok(());
        }
        if self.conn.is_none() {
            // The next reset's new world is created with it.
            self.difficulty = difficulty;
            return Ok(());
        }
        let settings = HashMap::from([("difficulty".to_string(), tensors::scalar(difficulty))]);
        self.started = false;
        match self
            .call(vec![Req::Reset(ResetRequest { settings })])?
            .pop()
        {
            Some(Ok(Resp::Reset(ResetResponse { specs: Some(specs) }))) => {
                let name = self.spec_name();
                let (spec, layout) = layout(&specs, &name).map_err(|e| conn_err(&self.url, e))?;
                self.difficulty = difficulty;
                self.adopt(spec, layout);
                Ok(())
            }
            Some(Err(e)) => Err(EnvError::InvalidParameter {
                name: "difficulty".into(),
                reason: e,
            }),
            _ => Err(self.protocol("Reset")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn url_settings_become_typed_tensors() {
        assert!(matches!(
            setting_tensor("3").payload,
            Some(TPayload::Int64s(_))
        ));
        assert!(matches!(
            setting_tensor("18446744073709551615").payload,
            Some(TPayload::Uint64s(_))
        ));
        assert!(matches!(
            setting_tensor("1.5").payload,
            Some(TPayload::Doubles(_))
        ));
        assert_eq!(setting_tensor("-0.1,0.1").shape, vec![2]);
        assert!(matches!(
            setting_tensor("6@100:5").payload,
            Some(TPayload::Strings(_))
        ));
    }

    #[test]
    fn a_server_that_is_not_there_is_a_connection_error() {
        // Port 9 (discard) on loopback: nothing listens there in a test environment.
        let t0 = Instant::now();
        let e = RemoteEnv::connect("dm-env-rpc://127.0.0.1:9", 0.0)
            .err()
            .unwrap();
        assert!(matches!(e, EnvError::Connection(_)), "{e}");
        assert!(e.to_string().contains("127.0.0.1:9"), "{e}");
        assert!(t0.elapsed() < Duration::from_secs(10));
    }
}
