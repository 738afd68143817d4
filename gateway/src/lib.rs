//! The gateway of one host of a deployment across machines: it mirrors the deployment's
//! iceoryx2 services between this host and the others over Zenoh, so that world,
//! arbiter and agents run unchanged wherever they are.
//!
//! - [`plan`]: what this host mirrors, decided from the config alone; the Zenoh keys.
//! - [`wire`]: a sample on the link (its `#[repr(C)]` bytes), checked on arrival.
//! - [`outbound`]: the main thread: local samples out, local liveness as tokens.
//! - [`inbound`]: remote samples published here by stand-in ports, remote liveness.
//! - [`stand_in`]: the node of a remote role on this host (a child process).
//!
//! Exit codes: 0 every local process finished; 2 bad arguments or config, or another
//! host runs another config; 3 another host was lost while its processes ran; 5 this
//! host's processes or another host's gateway did not appear in time; 6 iceoryx2 or
//! Zenoh failed; 8 a frame broke the protocol; 130 terminated.

pub mod inbound;
pub mod outbound;
pub mod plan;
pub mod stand_in;
pub mod wire;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use plan::Kind;
use protocol::error::ExitKind;

/// Why the gateway stops with a nonzero exit code: its kind (the code) and what
/// happened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Failure {
    pub kind: ExitKind,
    pub message: String,
}

impl Failure {
    pub fn new(kind: ExitKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }

    pub fn code(&self) -> u8 {
        self.kind.code()
    }

    pub fn iox(e: impl std::fmt::Display) -> Self {
        Self::new(ExitKind::Ipc, e.to_string())
    }

    pub fn zenoh(what: &str, e: impl std::fmt::Display) -> Self {
        Self::new(ExitKind::Ipc, format!("zenoh {what}: {e}"))
    }
}

/// What the two threads share.
#[derive(Debug, Default)]
pub struct Shared {
    stop: AtomicBool,
    remote_ready: AtomicBool,
    /// The other hosts whose gateway announced itself so far.
    hosts_ready: Mutex<Vec<String>>,
    failure: Mutex<Option<Failure>>,
}

impl Shared {
    pub fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
    pub fn set_remote_ready(&self) {
        self.remote_ready.store(true, Ordering::SeqCst);
    }
    pub fn remote_ready(&self) -> bool {
        self.remote_ready.load(Ordering::SeqCst)
    }
    pub fn host_ready(&self, host: &str) {
        let mut ready = self.hosts_ready.lock().unwrap_or_else(|p| p.into_inner());
        if !ready.iter().any(|h| h == host) {
            ready.push(host.to_string());
        }
    }
    /// Of `hosts`, those whose gateway has not announced itself yet.
    pub fn not_ready<'a>(&self, hosts: &'a [String]) -> Vec<&'a str> {
        let ready = self.hosts_ready.lock().unwrap_or_else(|p| p.into_inner());
        hosts
            .iter()
            .filter(|h| !ready.contains(h))
            .map(|h| h.as_str())
            .collect()
    }
    /// Records the first failure (later ones are consequences).
    pub fn fail(&self, f: Failure) {
        tracing::error!("{}", f.message);
        let mut slot = self.failure.lock().unwrap_or_else(|p| p.into_inner());
        slot.get_or_insert(f);
    }
    pub fn failed(&self) -> bool {
        self.failure().is_some()
    }
    pub fn failure(&self) -> Option<Failure> {
        self.failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}

/// Messages and payload bytes per service, one direction.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub messages: [u64; 3],
    pub bytes: [u64; 3],
}

impl LinkStats {
    pub fn count(&mut self, kind: Kind, bytes: usize) {
        let i = kind as usize;
        self.messages[i] += 1;
        self.bytes[i] += bytes as u64;
    }
    pub fn total_bytes(&self) -> u64 {
        self.bytes.iter().sum()
    }
    pub fn total_messages(&self) -> u64 {
        self.messages.iter().sum()
    }
}

/// `gateway.csv`'s columns: one row per service and direction.
pub const STATS_HEADER: [&str; 4] = ["direction", "service", "messages", "payload_bytes"];
