//! One agent's learner: acts on a batch of E inputs, collects a rollout of T steps, and
//! runs the clipped PPO update on it (Schulman et al. 2017; details as in CleanRL's
//! `ppo_continuous_action.py`).
//!
//! The reward an agent learns from is the shared control reward minus ξ·a_p of its own
//! continuous priority (priority method), or the shared reward alone (round-robin
//! baseline, no priority dimension).

use std::time::Instant;

use protocol::config::{LearnConfig, PriorityRatio, PrioritySquash, UpdateEngine};
use protocol::seeds::{self, Stream};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::buffer::Rollout;
use crate::carried::{reset_ended, Memory, Progress};
use crate::distribution::{to_priority, LOG_SQRT_2PI};
use crate::fused::{Fused, Recurrent};
use crate::metrics::UpdateStats;
use crate::nets::ActorCritic;
use crate::normalize::{RewardScaler, RunningMeanStd, ValueNorm};

/// Errors of building, restoring or saving a learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error("checkpoint {path}: {message}")]
    Checkpoint { path: String, message: String },
    /// Writing a checkpoint failed (the file, and whether it was the write or the rename).
    #[error(transparent)]
    Write(#[from] protocol::runtime::ProcessError),
    /// `learn.update_engine = "fused"` asked of networks it does not compute.
    #[error("learn.update_engine = \"fused\": {0}")]
    Fused(String),
}

/// Sizes fixed for a learner's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    pub n_envs: usize,
    pub input_dim: usize,
    pub control_dim: usize,
    /// Whether the actor has the priority dimension (priority method).
    pub with_priority: bool,
}

impl Shape {
    pub fn action_dim(&self) -> usize {
        self.control_dim + self.with_priority as usize
    }
}

/// One agent's actor-critic and its PPO.
pub struct Learner {
    pub(crate) cfg: LearnConfig,
    pub(crate) shape: Shape,
    pub(crate) device: Device,
    pub(crate) net: ActorCritic,
    pub(crate) adam_actor: Adam,
    pub(crate) adam_critic: Adam,
    pub(crate) rollout: Rollout,
    pub(crate) progress: Progress,
    pub(crate) memory: Memory,
    /// The critic's target normaliser (`learn.value_norm`).
    pub(crate) value_norm: Option<ValueNorm>,
    /// Mean over the instances of each dimension's log-std at the last action (the
    /// linear head's; reported by [`Learner::log_std`]).
    pub(crate) last_log_std: Vec<f32>,
    /// Each epoch's unit order, in place of the drawn one (the paper check replays the
    /// paper code's).
    #[cfg(test)]
    pub(crate) replay_orders: Vec<Vec<i64>>,
    /// The `[E, 0]` state a feed-forward network is handed (made once: acting is hot).
    pub(crate) no_state: Tensor,
    pub(crate) rollout_started: Instant,
    normalized: Vec<f32>,
    /// Why `device = "cuda"` runs on the CPU, where it does.
    cpu_fallback: Option<String>,
    /// The update's engine where it is not libtorch (`learn.update_engine = "fused"`):
    /// the feed-forward one (which also acts), or the recurrent one (update only).
    pub(crate) fused: Option<Fused>,
    pub(crate) fused_recurrent: Option<Recurrent>,
}

impl Learner {
    /// A fresh learner for agent `agent` of a deployment with master seed `seed`.
    /// `total_steps` (steps of each instance) plans the learning-rate annealing; the
    /// seed fixes initialisation, sampling and minibatch order (two streams of
    /// [`protocol::seeds`]).
    pub fn new(
        cfg: &LearnConfig,
        shape: Shape,
        total_steps: u64,
        seed: u64,
        agent: usize,
    ) -> Result<Self, LearnError> {
        let (device, cpu_fallback) = crate::device::select(cfg.device);
        let a = shape.action_dim();
        let init_seed = seeds::derive(seed, Stream::LearnerInit, agent as u64);
        let net = ActorCritic::new(
            shape.input_dim,
            a,
            shape.control_dim,
            cfg,
            device,
            init_seed,
        );
        let adam_actor = Adam::new(&net.actor_vs, cfg.lr_actor, cfg.adam_eps);
        let adam_critic = Adam::new(&net.critic_vs, cfg.lr_critic, cfg.adam_eps);
        let memory = Memory::new(shape.n_envs, cfg.rollout_steps, net.state_dim);
        let fused_engine = cfg.update_engine == UpdateEngine::Fused;
        let fused = match fused_engine && !cfg.recurrent {
            true => Some(
                Fused::new(&adam_actor, &adam_critic, cfg, shape.input_dim, a)
                    .map_err(LearnError::Fused)?,
            ),
            false => None,
        };
        let fused_recurrent = match fused_engine && cfg.recurrent {
            true => Some(
                Recurrent::new(
                    &adam_actor,
                    &adam_critic,
                    cfg,
                    shape.input_dim,
                    a,
                    shape.control_dim,
                )
                .map_err(LearnError::Fused)?,
            ),
            false => None,
        };
        Ok(Self {
            fused,
            fused_recurrent,
            memory,
            value_norm: cfg.value_norm.then(|| ValueNorm::new(device)),
            last_log_std: Vec::new(),
            #[cfg(test)]
            replay_orders: Vec::new(),
            no_state: Tensor::zeros([shape.n_envs as i64, 0], (Kind::Float, device)),
            cfg: cfg.clone(),
            shape,
            device,
            rollout: {
                let mut r = Rollout::new(shape.n_envs, cfg.rollout_steps, shape.input_dim, a);
                if cfg.priority_ratio == PriorityRatio::PerDimension {
                    r.log_probs_dims = vec![0.0; shape.n_envs * cfg.rollout_steps * a];
                }
                r
            },
            progress: Progress {
                updates: 0,
                steps: 0,
                planned_updates: (total_steps / cfg.rollout_steps as u64).max(1),
                obs_rms: RunningMeanStd::new(shape.input_dim),
                reward_scaler: RewardScaler::new(shape.n_envs, cfg.gamma),
                rng: ChaCha8Rng::seed_from_u64(seeds::derive(
                    seed,
                    Stream::LearnerSampling,
                    agent as u64,
                )),
                adam_steps: (0, 0),
                episode_return: vec![0.0; shape.n_envs],
                episode_return_control: vec![0.0; shape.n_envs],
                finished: Vec::new(),
                last_priority: vec![0.5; shape.n_envs],
                priority_sum: 0.0,
                levels: [0; 8],
                step_reward_sum: 0.0,
                step_reward_control_sum: 0.0,
            },
            net,
            adam_actor,
            adam_critic,
            rollout_started: Instant::now(),
            normalized: vec![0.0; shape.n_envs * shape.input_dim],
            cpu_fallback,
        })
    }

    /// The device the networks run on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Why a `device = "cuda"` learner runs on the CPU (None where it runs as asked).
    pub fn cpu_fallback(&self) -> Option<&str> {
        self.cpu_fallback.as_deref()
    }

    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// Updates so far.
    pub fn updates(&self) -> u64 {
        self.progress.updates
    }

    /// Whether the next [`Learner::act`] starts with an update.
    pub fn update_due(&self) -> bool {
        self.rollout.is_full()
    }

    /// Samples actions for E inputs (`[E, input_dim]`, row-major). Writes controls
    /// (`[E, control_dim]`, clipped to [-1, 1]) and priorities (`[E]`, in (0, 1); 0.5
    /// for the baseline). When the rollout is full it first runs the update, whose
    /// statistics it returns.
    pub fn act(
        &mut self,
        inputs: &[f32],
        controls: &mut [f32],
        priorities: &mut [f32],
    ) -> Option<UpdateStats> {
        let Shape {
            n_envs: e,
            input_dim: d,
            control_dim: c,
            with_priority,
        } = self.shape;
        let a = self.shape.action_dim();
        assert_eq!(inputs.len(), e * d);
        self.normalized.copy_from_slice(inputs);
        if self.cfg.normalize_obs {
            self.progress.obs_rms.update(&self.normalized);
            self.progress.obs_rms.normalize(&mut self.normalized);
        }
        let stats = if self.rollout.is_full() {
            let x = Tensor::from_slice(&self.normalized)
                .view([e as i64, d as i64])
                .to_device(self.device);
            Some(self.update(&x))
        } else {
            None
        };
        let (mean, log_std, value) = match self.fused.as_mut() {
            Some(fused) => {
                let (mean, log_std, value) =
                    fused.act(&self.adam_actor, &self.adam_critic, &self.normalized, e);
                // One log-std for every row, as the parameter head's `log_std_rows`.
                let rows: Vec<f32> = (0..e).flat_map(|_| log_std.iter().copied()).collect();
                (mean.to_vec(), rows, value.to_vec())
            }
            None if self.fused_recurrent.is_some() => self.fused_recurrent_act(),
            None => self.forward_for_acting(),
        };
        if self.net.log_std_parameter().is_none() {
            self.last_log_std = (0..a)
                .map(|k| (0..e).map(|env| log_std[env * a + k]).sum::<f32>() / e as f32)
                .collect();
        }
        let mut raw = vec![0.0f32; e * a];
        let mut log_probs = vec![0.0f32; e];
        let per_dim_at = self.rollout.len * e * a;
        let keep_dims = !self.rollout.log_probs_dims.is_empty();
        for env in 0..e {
            for k in 0..a {
                let noise: f32 = StandardNormal.sample(&mut self.progress.rng);
                let log_std = log_std[env * a + k];
                raw[env * a + k] = mean[env * a + k] + log_std.exp() * noise;
                let log_prob = -0.5 * noise * noise - log_std - LOG_SQRT_2PI as f32;
                log_probs[env] += log_prob;
                if keep_dims {
                    self.rollout.log_probs_dims[per_dim_at + env * a + k] = log_prob;
                }
            }
            priorities[env] = to_env_action(
                &raw[env * a..(env + 1) * a],
                with_priority,
                self.cfg.priority_squash,
                &mut controls[env * c..(env + 1) * c],
            );
            self.progress.last_priority[env] = priorities[env];
            self.progress.priority_sum += priorities[env] as f64;
            self.progress.levels[protocol::priority::quantise3(priorities[env]) as usize] += 1;
        }
        self.rollout
            .push(&self.normalized, &raw, &log_probs, &value);
        stats
    }

    /// The recurrent fused engine's forward pass for acting, as
    /// [`Learner::forward_for_acting`]: means, log-stds, values; the states move on.
    fn fused_recurrent_act(&mut self) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let e = self.shape.n_envs;
        // The states this step runs with go into the rollout; the next ones carry on.
        let span = self.rollout.len * e * self.net.state_dim
            ..(self.rollout.len + 1) * e * self.net.state_dim;
        self.memory.rollout_actor[span.clone()].copy_from_slice(&self.memory.actor);
        self.memory.rollout_critic[span].copy_from_slice(&self.memory.critic);
        let engine = self
            .fused_recurrent
            .as_mut()
            .expect("the recurrent fused engine");
        let (mean, log_std, value) = engine.act(
            &self.adam_actor,
            &self.adam_critic,
            &self.normalized,
            e,
            (&mut self.memory.actor, &mut self.memory.critic),
        );
        (mean.to_vec(), log_std.to_vec(), value.to_vec())
    }

    /// libtorch's forward pass of the normalised inputs for acting: means, log-stds
    /// (`[E, a]` each) and values; a recurrent network's states move on.
    fn forward_for_acting(&mut self) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let (e, d) = (self.shape.n_envs, self.shape.input_dim);
        let x = Tensor::from_slice(&self.normalized)
            .view([e as i64, d as i64])
            .to_device(self.device);
        let (h_actor, h_critic) = (
            self.state(&self.memory.actor),
            self.state(&self.memory.critic),
        );
        let (mean, log_std, value, h_actor, h_critic) = tch::no_grad(|| {
            let (policy, h_actor) = self.net.policy_step(&x, &h_actor);
            let (value, h_critic) = self.net.value_step(&x, &h_critic);
            let log_std = policy.log_std_rows();
            (policy.mean, log_std, value, h_actor, h_critic)
        });
        if self.net.recurrent() {
            // The states this step ran with go into the rollout; the next ones carry on.
            let span = self.rollout.len * e * self.net.state_dim
                ..(self.rollout.len + 1) * e * self.net.state_dim;
            self.memory.rollout_actor[span.clone()].copy_from_slice(&self.memory.actor);
            self.memory.rollout_critic[span].copy_from_slice(&self.memory.critic);
            self.memory.actor = to_vec(&h_actor);
            self.memory.critic = to_vec(&h_critic);
        }
        let mean: Vec<f32> =
            Vec::try_from(mean.to_device(Device::Cpu).reshape([-1])).expect("f32 means");
        let value: Vec<f32> = Vec::try_from(value.to_device(Device::Cpu)).expect("f32 values");
        (mean, to_vec(&log_std), value)
    }

    /// Takes the shared rewards and episode ends that followed the last action.
    pub fn observe(&mut self, rewards: &[f32], terminated: &[bool], truncated: &[bool]) {
        if self.rollout.len == 0 {
            return;
        }
        self.progress.steps += 1;
        let xi = if self.shape.with_priority {
            self.cfg.xi as f32
        } else {
            0.0
        };
        let mut learned = vec![0.0f32; rewards.len()];
        let mut done = vec![false; rewards.len()];
        for env in 0..rewards.len() {
            learned[env] = rewards[env] - xi * self.progress.last_priority[env];
            done[env] = terminated[env] || truncated[env];
            self.progress.episode_return[env] += learned[env] as f64;
            self.progress.episode_return_control[env] += rewards[env] as f64;
            self.progress.step_reward_sum += learned[env] as f64;
            self.progress.step_reward_control_sum += rewards[env] as f64;
            if done[env] {
                let finished = (
                    self.progress.episode_return[env],
                    self.progress.episode_return_control[env],
                );
                self.progress.finished.push(finished);
                self.progress.episode_return[env] = 0.0;
                self.progress.episode_return_control[env] = 0.0;
            }
        }
        if self.cfg.scale_rewards {
            self.progress.reward_scaler.scale(&mut learned, &done);
        }
        // A new episode starts from an empty memory.
        reset_ended(&mut self.memory.actor, &done);
        reset_ended(&mut self.memory.critic, &done);
        self.rollout.reward_last(&learned, &done);
    }

    /// The current log-std of every action dimension (control first, then priority):
    /// the parameter's, or the linear head's mean over the instances at the last action
    /// (empty before any).
    pub fn log_std(&self) -> Vec<f32> {
        match self.net.log_std_parameter() {
            Some(p) => to_vec(&p.detach()),
            None => self.last_log_std.clone(),
        }
    }

    /// A `[E, H]` state tensor on the learner's device (`[E, 0]` for a feed-forward one).
    pub(crate) fn state(&self, h: &[f32]) -> Tensor {
        if !self.net.recurrent() {
            return self.no_state.shallow_clone();
        }
        Tensor::from_slice(h)
            .view([self.shape.n_envs as i64, self.net.state_dim as i64])
            .to_device(self.device)
    }
}

/// A tensor's values, flat, on the host.
pub(crate) fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::try_from(t.to_device(Device::Cpu).reshape([-1])).expect("f32 tensor")
}

/// One instance's raw action (Gaussian sample or mean) as the world and radio take it:
/// controls clipped to [-1, 1] into `controls`; returns the priority (`σ(z)`, or
/// `z` clamped to [0, 1], as `squash` says; 0.5 for the baseline, which has no priority
/// dimension).
pub(crate) fn to_env_action(
    raw: &[f32],
    with_priority: bool,
    squash: PrioritySquash,
    controls: &mut [f32],
) -> f32 {
    for (u, &r) in controls.iter_mut().zip(raw) {
        *u = r.clamp(-1.0, 1.0);
    }
    if with_priority {
        to_priority(raw[controls.len()], squash)
    } else {
        0.5
    }
}
