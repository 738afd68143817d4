//! The arbiter: an emulated bandwidth-limited wireless network.
//!
//! - [`model`]: the network as a pure, seeded state machine, per instance and round:
//!   top-L selection of 3-bit priorities, loss, delay, round-robin fallback and
//!   baseline, fault injection. Testable without IPC.
//! - [`stats`]: counters of frames and bits on air, and the arbiter's CSV rows.
//! - [`process`]: the arbiter process: its work per round, and its step loop over the ports.
//!
//! The `arbiter` binary (src/main.rs) runs a [`process::Arbiter`].

pub mod model;
pub mod process;
pub mod stats;

pub use model::{NetworkModel, RoundInput, RoundReport};
pub use stats::RadioStats;
