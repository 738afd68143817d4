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
//! - [`ppo`]: the [`Learner`]: acting, rollouts, rewards and episode ends.
//! - [`update`]: the clipped PPO update of a full rollout, minibatch by minibatch.
//! - [`carried`]: what a learner carries between steps besides its networks (progress
//!   counters, normalisers, random stream, GRU states).
//! - [`batches`]: the rollout laid out for minibatches (steps, or replayed sequences).
//! - [`fused`]: the update's minibatch step without libtorch, for the feed-forward
//!   learner (`learn.update_engine = "fused"`).
//! - [`losses`]: the clipped surrogate, the value loss, advantage normalisation, the
//!   gradient-norm clip, as functions of tensors.
//! - [`metrics`]: an update's row of the metrics CSV, a minibatch's diagnostics, the
//!   health check.
//! - [`eval`]: acting with the mean action (evaluation), replayed ratios.
//! - [`checkpoint`]: atomic save and exact restore of a learner.

pub mod adam;
pub mod alloc;
mod batches;
pub mod buffer;
mod carried;
pub mod checkpoint;
pub mod device;
pub mod distribution;
mod eval;
mod fused;
pub mod losses;
pub mod metrics;
pub mod nets;
pub mod normalize;
pub mod ppo;
mod update;

/// `learning = "paper"` checked against the paper's own code (a fixture of its numbers).
#[cfg(test)]
mod paper_check;

pub use metrics::{metrics_header, UpdateStats};
pub use ppo::{LearnError, Learner, Shape};
