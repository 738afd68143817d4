//! One agent of a deployment (one process each).
//!
//! - [`input`]: the policy input: local observation, what the network delivered, a mask.
//! - [`policy`]: the [`policy::Policy`] trait: scripted policies (random, and a heuristic
//!   per particle task: baselines and test oracles) and the learner, trained or evaluated.
//! - [`stale`]: frames sent in an instance's previous episode are dropped.
//! - [`process`]: the agent process: its work per step, and its step loop over the ports.
//!
//! The `agent` binary (src/main.rs) runs a [`process::Agent`].

pub mod input;
pub mod policy;
pub mod process;
pub mod stale;
