//! The arbiter: an emulated bandwidth-limited wireless network.
//!
//! - [`model`]: the network as a pure, seeded state machine, per instance and round:
//!   top-L selection of 3-bit priorities, loss, delay, round-robin fallback and
//!   baseline, fault injection. Testable without IPC.
//! - [`stats`]: counters of frames and bits on air, and the arbiter's CSV rows.
//!
//! The `arbiter` binary (src/main.rs) wires the model to the deployment's services.

pub mod model;
pub mod stats;

pub use model::{NetworkModel, RoundInput, RoundReport};
pub use stats::RadioStats;
