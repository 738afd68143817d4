//! One agent's learning, with no IPC: Control-Priority IPPO and the round-robin IPPO
//! baseline share this code (the baseline has no priority dimension).
//!
//! - [`device`]: CPU or CUDA (loading libtorch's CUDA backend when asked for).
//! - [`nets`]: actor and critic (tch): MLP, optionally LayerNorms and a GRU layer,
//!   orthogonal init, a state-independent or a state-dependent (linear, clamped) log-std.
//! - [`distribution`]: Gaussian control, logistic-squashed Gaussian priority.
//! - [`normalize`]: running input normalisation, reward scaling, value normalisation.
//! - [`buffer`]: the E × T rollout buffer and GAE(γ, λ).
//! - [`alloc`]: keeps libtorch's freed blocks in the heap (no page faults per update).
//! - [`adam`]: Adam on plain tensors (its state is checkpointed).
//! - [`ppo`]: the [`Learner`]: acting, rollouts, the clipped PPO update (on single steps,
//!   or on sequences for a recurrent learner), metrics.
//! - [`checkpoint`]: atomic save and exact restore of a learner.

pub mod adam;
pub mod alloc;
pub mod buffer;
pub mod checkpoint;
pub mod device;
pub mod distribution;
pub mod nets;
pub mod normalize;
pub mod ppo;

/// `learning = "paper"` checked against the paper's own code (a fixture of its numbers).
#[cfg(test)]
mod paper_check;

pub use ppo::{LearnError, Learner, Shape, UpdateStats, METRICS_HEADER};
