//! The shared vocabulary of a deployment: every process links this crate and nothing
//! else of the others'.
//!
//! - [`limits`]: the compile-time bounds every message is sized for.
//! - [`messages`]: the `#[repr(C)]` zero-copy samples of the step protocol.
//! - [`services`]: the one function that opens every iceoryx2 service of a deployment.
//! - [`config`]: the deployment config (TOML), validated once, up front.
//! - [`error`]: every error of a process, with its exit code.
//! - [`priority`]: 3-bit quantisation of the continuous priority `a_p`.
//! - [`radio`]: the frames that would go on air, encoded with postcard, and their sizes.
//! - [`role`]: the processes of a deployment (world, arbiter, agent i).
//! - [`peers`]: bounded, event-driven waiting that names a dead or silent peer.
//! - [`ports`]: every port a role opens, and the checked receive of each sample kind.
//! - [`runtime`]: run folder, logging, atomic result files, exit codes.
//! - [`tables`]: CSV files read and written with the `csv` crate (serde rows).
//! - [`seeds`]: every random stream's seed, from (master seed, stream, index).

pub mod config;
pub mod error;
mod files;
pub mod limits;
pub mod messages;
pub mod peers;
pub mod ports;
pub mod priority;
pub mod radio;
pub mod role;
pub mod runtime;
pub mod seeds;
pub mod services;
pub mod tables;

pub use config::{Config, ConfigError, EnvKind, Method, PolicyKind};

/// The paper's plotted quantity is this × the mean reward per step (its code's rollout
/// of 25 steps × 15 trajectories), the shared reward with the priority penalty.
pub const PAPER_EPISODE_LENGTH: f64 = 375.0;
pub use peers::{PeerError, Role};
