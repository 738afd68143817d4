//! What a learner carries from step to step besides its networks and optimisers: its
//! progress (counters, normalisers, random stream, episode sums) and, for a recurrent
//! learner, the GRU states.

use rand_chacha::ChaCha8Rng;

use crate::normalize::{RewardScaler, RunningMeanStd};

/// Everything of a learner that is not a tensor (checkpointed with postcard).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct Progress {
    pub updates: u64,
    pub steps: u64,
    pub planned_updates: u64,
    pub obs_rms: RunningMeanStd,
    pub reward_scaler: RewardScaler,
    pub rng: ChaCha8Rng,
    pub adam_steps: (i64, i64),
    pub episode_return: Vec<f64>,
    pub episode_return_control: Vec<f64>,
    pub finished: Vec<(f64, f64)>,
    pub last_priority: Vec<f32>,
    pub priority_sum: f64,
    pub levels: [u64; 8],
    /// Sums over the current rollout of the learned and the control reward (unscaled).
    pub step_reward_sum: f64,
    pub step_reward_control_sum: f64,
}

/// The GRU states of a recurrent learner (every vector empty for a feed-forward one).
/// Kept out of [`Progress`], so that a feed-forward learner's checkpoint layout is what
/// it was: the checkpoint holds these as tensors, and only when they exist.
#[derive(Debug, Clone, Default)]
pub(crate) struct Memory {
    /// Each instance's current state, `[E, H]`, of the actor and of the critic.
    pub actor: Vec<f32>,
    pub critic: Vec<f32>,
    /// The state each stored rollout step ran with, `[T·E, H]`: the update replays each
    /// sequence from its first step's.
    pub rollout_actor: Vec<f32>,
    pub rollout_critic: Vec<f32>,
    /// The actor's state in evaluation ([`Learner::act_mean`]); not checkpointed.
    pub eval_actor: Vec<f32>,
}

impl Memory {
    pub(crate) fn new(n_envs: usize, steps: usize, state_dim: usize) -> Self {
        Self {
            actor: vec![0.0; n_envs * state_dim],
            critic: vec![0.0; n_envs * state_dim],
            rollout_actor: vec![0.0; steps * n_envs * state_dim],
            rollout_critic: vec![0.0; steps * n_envs * state_dim],
            eval_actor: vec![0.0; n_envs * state_dim],
        }
    }

    /// What a checkpoint holds (the evaluation state aside), by name.
    pub(crate) fn parts_mut(&mut self) -> [(&'static str, &mut Vec<f32>); 4] {
        [
            ("actor", &mut self.actor),
            ("critic", &mut self.critic),
            ("rollout_actor", &mut self.rollout_actor),
            ("rollout_critic", &mut self.rollout_critic),
        ]
    }

    /// The same, to read.
    pub(crate) fn parts(&self) -> [(&'static str, &[f32]); 4] {
        [
            ("actor", &self.actor),
            ("critic", &self.critic),
            ("rollout_actor", &self.rollout_actor),
            ("rollout_critic", &self.rollout_critic),
        ]
    }
}

/// Zeroes the state rows of the instances whose episode ended.
pub(crate) fn reset_ended(states: &mut [f32], ended: &[bool]) {
    if states.is_empty() {
        return;
    }
    let h = states.len() / ended.len();
    for (row, _) in states.chunks_mut(h).zip(ended).filter(|(_, &end)| end) {
        row.fill(0.0);
    }
}
