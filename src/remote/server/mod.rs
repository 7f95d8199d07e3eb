//! `ara3c serve`: a registered environment served over dm_env_rpc v1.
//!
//! Each `Process` stream is a [`Session`](session::Session): it may create worlds (each its own
//! environment, built by `registry::make` from the served parameters with the world settings
//! merged over them, wrapped in the served perturbations), join
//! one of them, and step it. A session that ends (the client left, or vanished) leaves its
//! world and destroys the worlds it created, so nothing outlives a dropped client.
//!
//! Why the server trusts nothing: the client may be any program in any language. Every request
//! is checked (state, UIDs, dtypes, shapes, finiteness, bounds) before it reaches the
//! environment; a bad one gets a `google.rpc.Status` in its response, the world is left as it was
//! and the stream goes on. The environment itself never sees a value it would refuse.
//!
//! Handling a request is synchronous and takes microseconds (a pendulum step), so it runs on the
//! stream's task; a `std::sync::Mutex` per world is held only for that.

mod config;
mod fail;
mod handle;
mod service;
mod session;
mod settings;
mod world;

pub use config::{ServeConfig, MAX_MESSAGE_BYTES, MAX_WORLDS};
pub use handle::ServerHandle;
pub use service::{serve, Service};
