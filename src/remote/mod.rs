//! Environments over the network with DeepMind's dm_env_rpc v1 protocol (gRPC).
//!
//! Why dm_env_rpc and not a protocol of our own: it is the established one for exactly this
//! (a simulator, a robot or a trainer in another language), it has a reference Python package
//! with a compliance suite, and its typed tensor specs carry the shapes and bounds an `Env`
//! needs. The contract (names, shapes, bounds, settings) is in `docs/remote-envs.md`.
//!
//! - [`server`]: `ara3c serve` — any registered environment, one world per client.
//! - [`client`]: [`RemoteEnv`], an [`Env`] for `dm-env-rpc://HOST:PORT[?setting=value&...]`.
//!
//! Integration seam: [`make_remote`] and [`remote_spec`] are all the registry needs; it routes
//! names for which [`is_remote`] holds to them.

pub mod client;
pub mod proto;
pub mod server;
pub mod tensors;

pub use client::RemoteEnv;
pub use server::{ServeConfig, ServerHandle};

use crate::env::{Env, EnvError, EnvSpec};

/// The URL scheme of a remote environment.
pub const SCHEME: &str = "dm-env-rpc://";

/// The client reads the bearer token from this variable (a token in the URL would end up in
/// config files, logs and `summary.json`).
pub const TOKEN_VAR: &str = "ARA3C_RPC_TOKEN";

/// Tensor names of the contract.
pub mod names {
    pub const PROTAGONIST: &str = "protagonist";
    pub const ADVERSARY: &str = "adversary";
    pub const OBSERVATION: &str = "observation";
    pub const REWARD: &str = "reward";
    pub const DISCOUNT: &str = "discount";
    pub const APPLIED_PROTAGONIST: &str = "applied_protagonist";
    pub const APPLIED_ADVERSARY: &str = "applied_adversary";
    pub const TIME_LIMIT: &str = "time_limit";
}

/// The UIDs `ara3c serve` gives them (clients should look them up by name in the specs).
pub mod uid {
    pub const PROTAGONIST: u64 = 1;
    pub const ADVERSARY: u64 = 2;
    pub const OBSERVATION: u64 = 1;
    pub const REWARD: u64 = 2;
    pub const DISCOUNT: u64 = 3;
    pub const APPLIED_PROTAGONIST: u64 = 4;
    pub const APPLIED_ADVERSARY: u64 = 5;
    pub const TIME_LIMIT: u64 = 6;
}

/// Whether `name` names a remote environment.
pub fn is_remote(name: &str) -> bool {
    name.starts_with(SCHEME)
}

/// Connects to the remote environment `url`, creates and joins a world (settings from the
/// URL's query, the adversary bounded by `difficulty`). One connection per call: give each
/// worker its own.
pub fn make_remote(url: &str, difficulty: f64) -> Result<Box<dyn Env>, EnvError> {
    Ok(Box::new(RemoteEnv::connect(url, difficulty)?))
}

/// The spec of the remote environment `url` (connects, joins, leaves).
pub fn remote_spec(url: &str) -> Result<EnvSpec, EnvError> {
    Ok(RemoteEnv::connect(url, 0.0)?.spec().clone())
}

/// A parsed `dm-env-rpc://HOST:PORT[?key=value&...]`.
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteUrl {
    /// `HOST:PORT`.
    pub authority: String,
    /// World settings, in the order given.
    pub settings: Vec<(String, String)>,
}

fn bad_url(url: &str, why: impl std::fmt::Display) -> EnvError {
    EnvError::InvalidParameter {
        name: "env".into(),
        reason: format!("`{url}` is not a dm-env-rpc://HOST:PORT[?setting=value&...] URL: {why}"),
    }
}

/// Percent-decoding of a query part (`%2C` → `,`; `+` stays `+`, since `+` is a sign here).
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

impl RemoteUrl {
    pub fn parse(url: &str) -> Result<RemoteUrl, EnvError> {
        let rest = url
            .strip_prefix(SCHEME)
            .ok_or_else(|| bad_url(url, format!("it must start with {SCHEME}")))?;
        let (authority, query) = rest.split_once('?').unwrap_or((rest, ""));
        let authority = authority.trim_end_matches('/');
        let (host, port) = authority
            .rsplit_once(':')
            .ok_or_else(|| bad_url(url, "no :PORT"))?;
        if host.is_empty() {
            return Err(bad_url(url, "no HOST"));
        }
        port.parse::<u16>()
            .map_err(|_| bad_url(url, format!("port `{port}` is not a number 0-65535")))?;
        let mut settings: Vec<(String, String)> = vec![];
        for part in query.split('&').filter(|p| !p.is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| bad_url(url, format!("`{part}` is not key=value")))?;
            let (k, v) = match (percent_decode(k), percent_decode(v)) {
                (Some(k), Some(v)) => (k, v),
                _ => return Err(bad_url(url, format!("`{part}` has a bad %-escape"))),
            };
            if k == "difficulty" {
                return Err(bad_url(
                    url,
                    "the difficulty is the trainer's (--difficulty / the schedule), not a URL setting",
                ));
            }
            if settings.iter().any(|(s, _)| *s == k) {
                return Err(bad_url(url, format!("setting `{k}` is given twice")));
            }
            settings.push((k, v));
        }
        Ok(RemoteUrl {
            authority: authority.to_string(),
            settings,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_parse_and_bad_ones_are_named() {
        let u =
            RemoteUrl::parse("dm-env-rpc://127.0.0.1:5000?seed=3&init_theta=-0.1%2C0.1").unwrap();
        assert_eq!(u.authority, "127.0.0.1:5000");
        assert_eq!(
            u.settings,
            vec![
                ("seed".to_string(), "3".to_string()),
                ("init_theta".to_string(), "-0.1,0.1".to_string())
            ]
        );
        for bad in [
            "grpc://h:1",
            "dm-env-rpc://h",
            "dm-env-rpc://:1",
            "dm-env-rpc://h:99999",
            "dm-env-rpc://h:1?seed",
            "dm-env-rpc://h:1?difficulty=1",
            "dm-env-rpc://h:1?m=1&m=2",
        ] {
            let e = RemoteUrl::parse(bad).unwrap_err().to_string();
            assert!(e.contains("env") && e.contains(bad), "{e}");
        }
    }
}
