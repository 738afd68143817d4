//! The rollout buffer over E instances × T steps, and generalised advantage estimation.
//!
//! Index `t·E + e` holds step t of instance e. `dones[t·E + e]` is true when the
//! episode of e ended with step t (terminal or time limit: both stop the bootstrap,
//! as in CleanRL; the particle tasks end only by time limit).

/// One rollout's data, flat and preallocated.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Rollout {
    pub n_envs: usize,
    pub capacity: usize,
    pub input_dim: usize,
    pub action_dim: usize,
    /// Normalised policy inputs, `[T·E, input_dim]`.
    pub inputs: Vec<f32>,
    /// Raw (pre-clip, pre-squash) actions, `[T·E, action_dim]`.
    pub actions: Vec<f32>,
    pub log_probs: Vec<f32>,
    /// Per dimension, `[T·E, action_dim]`, where the PPO ratio is taken per dimension
    /// (`learn.priority_ratio = "per_dimension"`; empty otherwise). Checkpointed as a
    /// tensor beside the metadata, so other learners' checkpoints keep their layout.
    #[serde(skip)]
    pub log_probs_dims: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub dones: Vec<bool>,
    /// Steps stored so far.
    pub len: usize,
}

impl Rollout {
    pub fn new(n_envs: usize, capacity: usize, input_dim: usize, action_dim: usize) -> Self {
        let n = n_envs * capacity;
        Self {
            n_envs,
            capacity,
            input_dim,
            action_dim,
            inputs: vec![0.0; n * input_dim],
            actions: vec![0.0; n * action_dim],
            log_probs: vec![0.0; n],
            log_probs_dims: Vec::new(),
            values: vec![0.0; n],
            rewards: vec![0.0; n],
            dones: vec![false; n],
            len: 0,
        }
    }

    pub fn is_full(&self) -> bool {
        self.len == self.capacity
    }

    /// Stores step `len`'s inputs, actions, log-probabilities and values.
    pub fn push(&mut self, inputs: &[f32], actions: &[f32], log_probs: &[f32], values: &[f32]) {
        assert!(!self.is_full(), "rollout full");
        let (e, t) = (self.n_envs, self.len);
        self.inputs[t * e * self.input_dim..(t + 1) * e * self.input_dim].copy_from_slice(inputs);
        self.actions[t * e * self.action_dim..(t + 1) * e * self.action_dim]
            .copy_from_slice(actions);
        self.log_probs[t * e..(t + 1) * e].copy_from_slice(log_probs);
        self.values[t * e..(t + 1) * e].copy_from_slice(values);
        self.len += 1;
    }

    /// Sets the reward and episode ends that followed the last stored step.
    pub fn reward_last(&mut self, rewards: &[f32], dones: &[bool]) {
        assert!(self.len > 0, "no step to reward");
        let (e, t) = (self.n_envs, self.len - 1);
        self.rewards[t * e..(t + 1) * e].copy_from_slice(rewards);
        self.dones[t * e..(t + 1) * e].copy_from_slice(dones);
    }

    pub fn clear(&mut self) {
        self.len = 0;
    }
}

/// GAE(γ, λ) over a full buffer. `last_values[e]` is V of the input after the last step.
/// Returns `(advantages, returns)`, each `[T·E]`, with `returns = advantages + values`.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_values: &[f32],
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let e = last_values.len();
    let t_max = rewards.len() / e;
    let mut advantages = vec![0.0f32; rewards.len()];
    let mut last_gae_lam = vec![0.0f32; e];
    for t in (0..t_max).rev() {
        for env in 0..e {
            let i = t * e + env;
            let next_non_terminal = if dones[i] { 0.0 } else { 1.0 };
            let next_value = if t + 1 == t_max {
                last_values[env]
            } else {
                values[i + e]
            };
            let delta = rewards[i] + gamma * next_value * next_non_terminal - values[i];
            last_gae_lam[env] = delta + gamma * lambda * next_non_terminal * last_gae_lam[env];
            advantages[i] = last_gae_lam[env];
        }
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    (advantages, returns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_hand_computation_with_an_episode_end_inside() {
        // One instance, T = 3, episode ends after step 1.
        let (g, l) = (0.9f32, 0.8f32);
        let rewards = [1.0, 2.0, 3.0];
        let values = [0.5, 1.0, 1.5];
        let dones = [false, true, false];
        let last = [2.0];
        let (adv, ret) = gae(&rewards, &values, &dones, &last, g, l);
        // Backwards by hand:
        let d2 = 3.0 + g * 2.0 - 1.5; // bootstraps from last value
        let a2 = d2;
        let d1 = 2.0 - 1.0; // episode ended: no bootstrap, no carry
        let a1 = d1;
        let d0 = 1.0 + g * 1.0 - 0.5;
        let a0 = d0 + g * l * a1;
        for (got, want) in adv.iter().zip([a0, a1, a2]) {
            assert!((got - want).abs() < 1e-6, "{adv:?}");
        }
        assert!((ret[0] - (a0 + 0.5)).abs() < 1e-6);
    }

    #[test]
    fn gae_keeps_instances_apart() {
        // Two instances interleaved: instance 1 is instance 0 shifted, results must be too.
        let rewards = [1.0, 2.0, 0.0, 0.0];
        let values = [0.0, 0.0, 0.0, 0.0];
        let dones = [false, false, false, true];
        let (adv, _) = gae(&rewards, &values, &dones, &[1.0, 1.0], 0.5, 1.0);
        assert_eq!(adv, vec![1.0 + 0.5 * 0.5, 2.0, 0.5, 0.0]);
    }

    #[test]
    fn rollout_push_and_reward() {
        let mut r = Rollout::new(2, 2, 3, 1);
        r.push(&[1.0; 6], &[0.5, 0.6], &[-1.0, -2.0], &[0.1, 0.2]);
        r.reward_last(&[1.0, 2.0], &[false, true]);
        assert_eq!(r.len, 1);
        assert_eq!(r.dones[..2], [false, true]);
        r.push(&[2.0; 6], &[0.5, 0.6], &[-1.0, -2.0], &[0.1, 0.2]);
        assert!(r.is_full());
    }
}
