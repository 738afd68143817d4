//! One agent of a deployment (one process each).
//!
//! - [`input`]: the policy input: local observation, what the network delivered, a mask.
//! - [`policy`]: the [`policy::Policy`] trait and the scripted policies (random, and a
//!   heuristic per particle task) that serve as baselines and test oracles.
//! - [`stale`]: frames sent in an instance's previous episode are dropped.
//!
//! The `agent` binary (src/main.rs) runs the IPC loop around a policy.

pub mod input;
pub mod policy;
pub mod stale;
