//! Every error of a deployment process, in one place: why a service could not be made
//! ([`ServiceError`]), why a received sample breaks the protocol ([`WireError`]), why a
//! wait ended without its condition ([`PeerError`]), and any failure of a process with
//! its exit code ([`ProcessError`]). A leaf of the crate's modules: every other module
//! returns these.

use std::path::Path;

/// What ended a process, as its exit code says it (README, "Exit codes"): every error
/// type of every binary maps onto one of these, and only here is a kind a number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitKind {
    /// A process of the deployment failed (the supervisor and the gateway name it).
    Failed = 1,
    /// An invalid config or argument.
    Config = 2,
    /// A peer died or exited.
    PeerGone = 3,
    /// A peer alive but silent for `timeouts.peer_silence_s`.
    PeerSilent = 4,
    /// Not every process appeared within `timeouts.startup_s`.
    Startup = 5,
    /// iceoryx2 (or the gateway's link) failed.
    Ipc = 6,
    /// Reading or writing a file failed.
    File = 7,
    /// A sample that breaks the step protocol.
    Protocol = 8,
    /// SIGINT or SIGTERM.
    Terminated = 130,
}

impl ExitKind {
    pub fn code(self) -> u8 {
        self as u8
    }
}

use crate::config::ConfigError;
use crate::messages::Dims;
use crate::role::Role;

/// Errors of building a deployment's services.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("iceoryx2 {what}: {message}")]
    Iox { what: String, message: String },
}

impl ServiceError {
    pub fn iox(what: impl Into<String>, e: impl std::fmt::Debug) -> Self {
        ServiceError::Iox {
            what: what.into(),
            message: format!("{e:?}"),
        }
    }
}

/// A received sample that does not fit the step protocol, or a failed receive.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("receive {kind}: {message}")]
    Receive { kind: &'static str, message: String },
    #[error("{kind} sample for step {got}, expected step {expected}")]
    Step {
        kind: &'static str,
        got: u64,
        expected: u64,
    },
    #[error(
        "{kind} sample of {envs} instance(s) x {agents} agent(s) in {records} record(s), expected {expected_envs} x {expected_agents} in {expected_records}"
    )]
    Shape {
        kind: &'static str,
        envs: u32,
        agents: u32,
        records: usize,
        expected_envs: usize,
        expected_agents: usize,
        expected_records: usize,
    },
    #[error(
        "observation sample of an environment with {}-value observations and {}-value controls; this agent was built for {} and {}",
        got.obs, got.control, expected.obs, expected.control
    )]
    Dims { got: Dims, expected: Dims },
    #[error("action sample from agent {agent}: the deployment has agents 0..{n_agents}")]
    Agent { agent: u32, n_agents: usize },
    #[error("action sample of agent {agent} for step {step} has last = {last}, expected {expected} (the run ends at step {steps})")]
    Last {
        agent: u32,
        step: u64,
        last: u32,
        expected: u32,
        steps: u64,
    },
    #[error("agent {agent} sent priority {level} for instance {env} (3 bits: 0..=7)")]
    Priority { agent: u32, env: usize, level: u8 },
    #[error("agent {agent} sent a non-finite control {value} for instance {env}")]
    NonFinite { agent: u32, env: usize, value: f32 },
}

impl WireError {
    /// A failure of iceoryx2 to receive, or a sample that breaks the protocol.
    pub fn kind(&self) -> ExitKind {
        match self {
            WireError::Receive { .. } => ExitKind::Ipc,
            _ => ExitKind::Protocol,
        }
    }

    pub fn exit_code(&self) -> u8 {
        self.kind().code()
    }
}

/// How a peer was found when surveyed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerState {
    Alive,
    /// Its process died without cleaning up (crash, SIGKILL).
    Dead,
    /// No node of that name: it exited, or never started.
    Absent,
}

/// Why a wait ended without its condition.
#[derive(Debug, thiserror::Error)]
pub enum PeerError {
    #[error("{waiting} at step {step}: peer(s) gone: {}", list(peers))]
    Gone {
        waiting: String,
        step: u64,
        peers: Vec<(Role, PeerState)>,
    },
    #[error(
        "{waiting} at step {step}: no message for {silence_s:.1} s from {} (alive but silent){}",
        names(peers),
        through(via)
    )]
    Silent {
        waiting: String,
        step: u64,
        silence_s: f64,
        /// The silent processes at the root: awaited, and not themselves waiting.
        peers: Vec<Role>,
        /// The peers this process waited on that were themselves waiting on the root.
        via: Vec<Role>,
    },
    #[error("{waiting}: not every process of the deployment appeared within {timeout_s:.1} s; missing: {}", list(missing))]
    Startup {
        waiting: String,
        timeout_s: f64,
        missing: Vec<(Role, PeerState)>,
    },
    #[error("termination requested (SIGINT/SIGTERM) while {waiting} at step {step}")]
    Terminated { waiting: String, step: u64 },
    #[error("{waiting}: {message}")]
    Ipc { waiting: String, message: String },
    #[error("{waiting} at step {step}: protocol violation: {error}")]
    Malformed {
        waiting: String,
        step: u64,
        error: WireError,
    },
}

impl PeerError {
    /// The process exit code the launcher reads (documented in the README).
    pub fn kind(&self) -> ExitKind {
        match self {
            PeerError::Gone { .. } => ExitKind::PeerGone,
            PeerError::Silent { .. } => ExitKind::PeerSilent,
            PeerError::Startup { .. } => ExitKind::Startup,
            PeerError::Terminated { .. } => ExitKind::Terminated,
            PeerError::Ipc { .. } => ExitKind::Ipc,
            PeerError::Malformed { error, .. } => error.kind(),
        }
    }

    pub fn exit_code(&self) -> i32 {
        self.kind().code() as i32
    }
}

fn list(peers: &[(Role, PeerState)]) -> String {
    let parts: Vec<String> = peers
        .iter()
        .map(|(r, s)| match s {
            PeerState::Dead => format!("{r} (died)"),
            PeerState::Absent => format!("{r} (exited or never started)"),
            PeerState::Alive => format!("{r} (alive)"),
        })
        .collect();
    parts.join(", ")
}

fn through(via: &[Role]) -> String {
    if via.is_empty() {
        String::new()
    } else {
        format!("; waited on through {}, which wait(s) on it", names(via))
    }
}

pub(crate) fn names(peers: &[Role]) -> String {
    let parts: Vec<String> = peers.iter().map(|r| r.to_string()).collect();
    parts.join(", ")
}

/// Any failure of a deployment process.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Peer(#[from] PeerError),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: String,
        source: std::io::Error,
    },
    #[error("protocol violation: {0}")]
    Protocol(String),
}

impl ProcessError {
    pub fn kind(&self) -> ExitKind {
        match self {
            ProcessError::Config(_) => ExitKind::Config,
            ProcessError::Peer(p) => p.kind(),
            ProcessError::Service(_) => ExitKind::Ipc,
            ProcessError::Read { .. } | ProcessError::Write { .. } => ExitKind::File,
            ProcessError::Protocol(_) => ExitKind::Protocol,
        }
    }

    pub fn exit_code(&self) -> u8 {
        self.kind().code()
    }

    /// Reading `path` failed.
    pub fn read(path: &Path, source: std::io::Error) -> Self {
        ProcessError::Read {
            path: path.display().to_string(),
            source,
        }
    }

    /// `path` was read but does not decode (a checkpoint of another version, truncated).
    pub fn undecodable(path: &Path, what: impl std::fmt::Display) -> Self {
        Self::read(
            path,
            std::io::Error::new(std::io::ErrorKind::InvalidData, what.to_string()),
        )
    }

    /// Writing `path` failed.
    pub fn write(path: &Path, source: std::io::Error) -> Self {
        ProcessError::Write {
            path: path.display().to_string(),
            source,
        }
    }
}
