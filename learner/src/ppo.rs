//! One agent's learner: acts on a batch of E inputs, collects a rollout of T steps, and
//! runs the clipped PPO update on it (Schulman et al. 2017; details as in CleanRL's
//! `ppo_continuous_action.py`).
//!
//! The reward an agent learns from is the shared control reward minus ξ·a_p of its own
//! continuous priority (priority method), or the shared reward alone (round-robin
//! baseline, no priority dimension).

use std::time::Instant;

use protocol::config::{
    AdvantageNorm, GradClip, LearnConfig, PriorityRatio, PrioritySquash, SequenceLayout,
};
use protocol::limits::MAX_CONTROL_DIM;
use protocol::seeds::{self, Stream};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::buffer::{gae, Rollout};
use crate::distribution::{gaussian_log_prob, to_priority, LOG_SQRT_2PI};
use crate::nets::{ActorCritic, Gaussian};
use crate::normalize::{RewardScaler, RunningMeanStd, ValueNorm};

/// Errors of building or restoring a learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error("checkpoint {path}: {message}")]
    Checkpoint { path: String, message: String },
    /// Writing a checkpoint failed (the file, and whether it was the write or the rename).
    #[error(transparent)]
    Write(#[from] protocol::runtime::ProcessError),
}

/// What one update did: one row of an agent's metrics CSV.
/// One update's figures: a row of the agent's `metrics-agent-I.csv`, its fields in the
/// order of [`METRICS_HEADER`] (arrays give one column per element).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct UpdateStats {
    pub update: u64,
    /// Steps of each instance so far (the deployment's step).
    pub steps: u64,
    /// Environment steps so far, over all instances.
    pub env_steps: u64,
    /// Episodes finished since the previous update.
    pub episodes: u64,
    /// Mean episode return of those, penalty included (NaN when none finished).
    pub mean_return: f64,
    /// The same without the priority penalty (the shared control reward alone).
    pub mean_return_control: f64,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_frac: f64,
    /// Mean continuous priority a_p over the rollout (NaN for the baseline).
    pub mean_priority: f64,
    /// How often each 3-bit level was chosen in the rollout.
    pub levels: [u64; 8],
    /// Mean reward per step over the whole rollout (all instances and steps, resets
    /// included), penalty included: the paper's plotted quantity divided by its rollout
    /// length (it plots 375 × this).
    pub step_reward: f64,
    /// The same for the shared control reward alone.
    pub step_reward_control: f64,
    /// Log-std of each control dimension after the update (NaN past the action's).
    pub log_std_control: [f64; MAX_CONTROL_DIM],
    /// Log-std of the priority dimension (z-space; NaN for the baseline).
    pub log_std_priority: f64,
    /// Mean and max of the probability ratio over the reported minibatches.
    pub ratio_mean: f64,
    pub ratio_max: f64,
    /// Epochs run: minibatch steps taken / minibatches (below `epochs` when the KL
    /// limit stopped the update).
    pub epochs_run: f64,
    /// 1 − Var(returns − values) / Var(returns) over the rollout (values as collected).
    pub explained_variance: f64,
    /// The actor's learning rate this update (annealed or not).
    pub lr_actor: f64,
    /// Seconds of the rollout and of the update: last, as they alone differ between a
    /// run and its exact replay.
    pub rollout_s: f64,
    pub update_s: f64,
}

/// Column names of a metrics row ([`UpdateStats`], serialised): `levelK` per 3-bit
/// level, `log_std_cK` per control dimension up to `MAX_CONTROL_DIM`.
pub const METRICS_HEADER: [&str; 34] = [
    "update",
    "steps",
    "env_steps",
    "episodes",
    "mean_return",
    "mean_return_control",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_frac",
    "mean_priority",
    "level0",
    "level1",
    "level2",
    "level3",
    "level4",
    "level5",
    "level6",
    "level7",
    "step_reward",
    "step_reward_control",
    "log_std_c0",
    "log_std_c1",
    "log_std_c2",
    "log_std_c3",
    "log_std_priority",
    "ratio_mean",
    "ratio_max",
    "epochs_run",
    "explained_variance",
    "lr_actor",
    "rollout_s",
    "update_s",
];

impl UpdateStats {
    /// Why this update looks unhealthy, if it does: an approximate KL or clip fraction
    /// outside the range of a small PPO step, or a critic worse than a constant.
    pub fn health_warning(&self, cfg: &LearnConfig) -> Option<String> {
        let kl_limit = if cfg.target_kl > 0.0 {
            1.5 * cfg.target_kl
        } else {
            0.05
        };
        let mut why = Vec::new();
        if self.approx_kl > kl_limit {
            why.push(format!("approx KL {:.3} > {kl_limit:.3}", self.approx_kl));
        }
        if self.clip_frac > 0.3 {
            why.push(format!("clip fraction {:.2} > 0.30", self.clip_frac));
        }
        if self.explained_variance < -1.0 {
            why.push(format!(
                "explained variance {:.2}: the critic predicts worse than a constant",
                self.explained_variance
            ));
        }
        (!why.is_empty()).then(|| why.join(", "))
    }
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
    fn new(n_envs: usize, steps: usize, state_dim: usize) -> Self {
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
fn reset_ended(states: &mut [f32], ended: &[bool]) {
    if states.is_empty() {
        return;
    }
    let h = states.len() / ended.len();
    for (row, _) in states.chunks_mut(h).zip(ended).filter(|(_, &end)| end) {
        row.fill(0.0);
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
    last_log_std: Vec<f32>,
    /// Each epoch's unit order, in place of the drawn one (the paper check replays the
    /// paper code's).
    #[cfg(test)]
    pub(crate) replay_orders: Vec<Vec<i64>>,
    /// The `[E, 0]` state a feed-forward network is handed (made once: acting is hot).
    no_state: Tensor,
    rollout_started: Instant,
    normalized: Vec<f32>,
    /// Why `device = "cuda"` runs on the CPU, where it does.
    cpu_fallback: Option<String>,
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
        let (device, cpu_fallback) = crate::device::select(&cfg.device);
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
        Ok(Self {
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
        let x = Tensor::from_slice(&self.normalized)
            .view([e as i64, d as i64])
            .to_device(self.device);
        let stats = if self.rollout.is_full() {
            Some(self.update(&x))
        } else {
            None
        };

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
        let log_std = to_vec(&log_std);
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

    /// The clipped PPO update on the full rollout; `next_x` is the input after it.
    pub(crate) fn update(&mut self, next_x: &Tensor) -> UpdateStats {
        let rollout_s = self.rollout_started.elapsed().as_secs_f64();
        let started = Instant::now();
        let cfg = self.cfg.clone();
        let Shape {
            n_envs: e,
            input_dim: d,
            ..
        } = self.shape;
        let a = self.shape.action_dim();
        let r = &self.rollout;
        let h_critic = self.state(&self.memory.critic);
        let mut last_values = to_vec(&tch::no_grad(|| self.net.value_step(next_x, &h_critic).0));
        // With value normalisation the critic's outputs are normalised returns: GAE
        // works on their denormalised values (the normaliser as it stands now).
        let mut values = r.values[..r.len * e].to_vec();
        if let Some(vn) = &self.value_norm {
            vn.denormalize(&mut values);
            vn.denormalize(&mut last_values);
        }
        let (mut advantages, returns) = gae(
            &r.rewards,
            &values,
            &r.dones,
            &last_values,
            cfg.gamma as f32,
            cfg.gae_lambda as f32,
        );
        if cfg.advantage_norm == AdvantageNorm::Rollout {
            normalize_rollout_advantages(&mut advantages);
        }

        let explained_variance = explained_variance(&values, &returns);
        if cfg.anneal_lr {
            let frac = 1.0 - self.progress.updates as f64 / self.progress.planned_updates as f64;
            self.adam_actor.lr = cfg.lr_actor * frac.max(0.0);
            self.adam_critic.lr = cfg.lr_critic * frac.max(0.0);
        }
        let n = r.len * e;
        let batches = Batches::new(
            r,
            &self.memory,
            &advantages,
            &returns,
            self.net.state_dim,
            if self.net.recurrent() { cfg.seq_len } else { 1 },
            self.device,
        )
        .laid_out(cfg.sequence_layout);
        let (d, a) = (d as i64, a as i64);

        // A minibatch is whole sequences (single steps for a feed-forward learner).
        let units = batches.units();
        let minibatch = units / cfg.minibatches;
        // With separate ratios, each part's log-probability under the policy that
        // collected the rollout: one pass of the networks before any step (they are
        // still that policy), `[L, U]` like the units, controls and priority.
        // (Per-dimension ratios use the log-probabilities stored at collection, which
        // travel with the rows.)
        let separate = cfg.priority_ratio == PriorityRatio::Separate && self.shape.with_priority;
        let old_parts = separate.then(|| {
            let all = Tensor::arange(units as i64, (Kind::Int64, self.device));
            tch::no_grad(|| {
                let (batch, policy, _) = batches.forward(&self.net, &all);
                let lp = gaussian_log_prob(&batch.narrow(1, d, a), &policy.mean, &policy.log_std);
                let (control, priority) = split_log_probs(&lp);
                (
                    control.view([-1, units as i64]),
                    priority.view([-1, units as i64]),
                )
            })
        });
        let mut last_policy_log_std: Option<Tensor> = None;
        let mut order: Vec<i64> = (0..units as i64).collect();
        // Diagnostics of each minibatch of the epoch in progress, measured before its
        // step (CleanRL's): what is reported is the last epoch that ran.
        let mut epoch_diag: Vec<Diagnostics> = Vec::with_capacity(cfg.minibatches);
        let mut steps_taken = 0usize;
        'epochs: for _epoch in 0..cfg.epochs {
            order.shuffle(&mut self.progress.rng);
            #[cfg(test)]
            if let Some(forced) = self.replay_orders.get(_epoch) {
                order.clone_from(forced);
            }
            epoch_diag.clear();
            for mb in 0..cfg.minibatches {
                let idx = Tensor::from_slice(&order[mb * minibatch..(mb + 1) * minibatch])
                    .to_device(self.device);
                let (batch, policy, values) = batches.forward(&self.net, &idx);
                let mb_actions = batch.narrow(1, d, a);
                let mb_old_log_probs = batch.select(1, d + a);
                let mb_old_values = batch.select(1, d + a + 1);
                let mb_adv = batch.select(1, d + a + 2);
                let mb_returns = batch.select(1, d + a + 3);
                let mb_adv = match cfg.advantage_norm {
                    AdvantageNorm::Minibatch => normalize_advantages(&mb_adv),
                    AdvantageNorm::Rollout => mb_adv,
                };

                let new_log_probs = gaussian_log_prob(&mb_actions, &policy.mean, &policy.log_std);
                let old = match (&old_parts, cfg.priority_ratio) {
                    (Some((control, priority)), _) => OldLogProbs::Separate {
                        control: control.index_select(1, &idx).reshape([-1]),
                        priority: priority.index_select(1, &idx).reshape([-1]),
                    },
                    (None, PriorityRatio::PerDimension) => {
                        OldLogProbs::PerDimension(batch.narrow(1, d + a + 4, a))
                    }
                    (None, _) => OldLogProbs::Joint(mb_old_log_probs),
                };
                let (log_ratio, pg_loss) = surrogate(&new_log_probs, &old, &mb_adv, cfg.clip);
                // The value normaliser takes in every minibatch's returns before the
                // critic is fitted to them, normalised (the paper code's order).
                let mb_targets = match &mut self.value_norm {
                    Some(vn) => {
                        vn.update(&mb_returns);
                        vn.normalize(&mb_returns)
                    }
                    None => mb_returns,
                };
                let v_loss = value_loss(
                    &values,
                    &mb_old_values,
                    &mb_targets,
                    cfg.value_clip,
                    cfg.huber_value_loss.then_some(cfg.huber_delta),
                );
                let entropy = policy.entropy();
                let loss = &pg_loss - &entropy * cfg.entropy_coef + &v_loss * cfg.value_coef;

                let diag = Diagnostics::measure(&pg_loss, &v_loss, &entropy, &log_ratio, cfg.clip);
                epoch_diag.push(diag);
                // The trust region: once this minibatch shows the policy has moved
                // further than target_kl from the one that collected the rollout, no
                // more steps (Stable-Baselines3's early stop, without its 1.5 factor).
                if cfg.target_kl > 0.0 && diag.approx_kl > cfg.target_kl {
                    break 'epochs;
                }

                self.adam_actor.zero_grad();
                self.adam_critic.zero_grad();
                loss.backward();
                let (actor_scale, critic_scale) = match cfg.grad_clip {
                    GradClip::Global => {
                        let scale = clip_scale(
                            &[self.adam_actor.gradient(), self.adam_critic.gradient()],
                            cfg.max_grad_norm,
                        );
                        (scale, scale)
                    }
                    GradClip::PerNetwork => (
                        clip_scale(&[self.adam_actor.gradient()], cfg.max_grad_norm),
                        clip_scale(&[self.adam_critic.gradient()], cfg.max_grad_norm),
                    ),
                };
                self.adam_actor.step(actor_scale);
                self.adam_critic.step(critic_scale);
                self.project_log_std();
                last_policy_log_std = Some(policy.log_std.detach());
                steps_taken += 1;
            }
        }
        let reported = Diagnostics::mean(&epoch_diag);
        // The parameter after the update; the linear head's mean over the samples of
        // the last minibatch that took a step (measured before it).
        let log_std: Vec<f32> = match (self.net.log_std_parameter(), last_policy_log_std) {
            (Some(p), _) => to_vec(&p.detach()),
            (None, Some(rows)) => to_vec(&rows.mean_dim(0, false, Kind::Float)),
            (None, None) => vec![f32::NAN; a as usize],
        };
        let c = self.shape.control_dim;
        let mut log_std_control = [f64::NAN; MAX_CONTROL_DIM];
        for (k, v) in log_std[..c].iter().enumerate() {
            log_std_control[k] = *v as f64;
        }
        self.progress.updates += 1;
        self.progress.adam_steps = (self.adam_actor.step, self.adam_critic.step);
        let finished = std::mem::take(&mut self.progress.finished);
        let mean_of = |f: fn(&(f64, f64)) -> f64| {
            if finished.is_empty() {
                f64::NAN
            } else {
                finished.iter().map(f).sum::<f64>() / finished.len() as f64
            }
        };
        let stats = UpdateStats {
            update: self.progress.updates,
            steps: self.progress.steps,
            env_steps: self.progress.steps * e as u64,
            episodes: finished.len() as u64,
            mean_return: mean_of(|f| f.0),
            mean_return_control: mean_of(|f| f.1),
            policy_loss: reported.policy_loss,
            value_loss: reported.value_loss,
            entropy: reported.entropy,
            approx_kl: reported.approx_kl,
            clip_frac: reported.clip_frac,
            mean_priority: if self.shape.with_priority {
                self.progress.priority_sum / n as f64
            } else {
                f64::NAN
            },
            levels: std::mem::take(&mut self.progress.levels),
            rollout_s,
            update_s: started.elapsed().as_secs_f64(),
            step_reward: self.progress.step_reward_sum / n as f64,
            step_reward_control: self.progress.step_reward_control_sum / n as f64,
            log_std_control,
            log_std_priority: if self.shape.with_priority {
                log_std[c] as f64
            } else {
                f64::NAN
            },
            ratio_mean: reported.ratio_mean,
            ratio_max: reported.ratio_max,
            epochs_run: steps_taken as f64 / cfg.minibatches as f64,
            explained_variance,
            lr_actor: self.adam_actor.lr,
        };
        self.progress.priority_sum = 0.0;
        self.progress.step_reward_sum = 0.0;
        self.progress.step_reward_control_sum = 0.0;
        self.rollout.clear();
        self.rollout_started = Instant::now();
        stats
    }

    /// Keeps every log-std within its configured bounds (projected gradient descent:
    /// the parameter stays live, unlike a clamp in the forward pass, whose gradient is
    /// zero beyond the bound so that the log-std could never come back).
    fn project_log_std(&mut self) {
        let c = self.shape.control_dim as i64;
        let cfg = &self.cfg;
        let Some(log_std) = self.net.log_std_parameter() else {
            return; // the linear head is clamped in its forward pass
        };
        tch::no_grad(|| {
            let _ = log_std
                .narrow(0, 0, c)
                .clamp_(cfg.log_std_min, cfg.log_std_max);
            if self.shape.with_priority {
                let _ = log_std
                    .narrow(0, c, 1)
                    .clamp_(cfg.priority_log_std_min, cfg.priority_log_std_max);
            }
        });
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

    /// Acts deterministically for evaluation: the mean action, controls clipped to
    /// [-1, 1], priority `σ(mean)` (0.5 for the baseline). Nothing is learned, sampled
    /// or recorded; the input normalisation uses the statistics as trained. A recurrent
    /// actor carries its own evaluation state, reset by [`Learner::end_eval_episodes`].
    pub fn act_mean(&mut self, inputs: &[f32], controls: &mut [f32], priorities: &mut [f32]) {
        let Shape {
            n_envs: e,
            control_dim: c,
            with_priority,
            ..
        } = self.shape;
        let a = self.shape.action_dim();
        let (mean, next) = self.mean_from(inputs, &self.memory.eval_actor);
        if self.net.recurrent() {
            self.memory.eval_actor = next;
        }
        for env in 0..e {
            priorities[env] = to_env_action(
                &mean[env * a..(env + 1) * a],
                with_priority,
                self.cfg.priority_squash,
                &mut controls[env * c..(env + 1) * c],
            );
        }
    }

    /// Ends the evaluation episodes of the instances marked: a recurrent actor starts
    /// the next one from an empty state (nothing to do for a feed-forward one).
    pub fn end_eval_episodes(&mut self, terminated: &[bool], truncated: &[bool]) {
        let ended: Vec<bool> = terminated
            .iter()
            .zip(truncated)
            .map(|(a, b)| a | b)
            .collect();
        reset_ended(&mut self.memory.eval_actor, &ended);
    }

    /// The deterministic action means for E inputs (no sampling, statistics unchanged):
    /// `[E, action_dim]`, raw (before clipping and squashing). A recurrent actor answers
    /// from an empty state, as at the first step of an episode.
    pub fn mean_action(&self, inputs: &[f32]) -> Vec<f32> {
        let empty = vec![0.0; self.memory.eval_actor.len()];
        self.mean_from(inputs, &empty).0
    }

    /// Means for E raw inputs from actor state `h`, and the next state.
    fn mean_from(&self, inputs: &[f32], h: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let Shape {
            n_envs: e,
            input_dim: d,
            ..
        } = self.shape;
        let mut x = inputs.to_vec();
        if self.cfg.normalize_obs {
            self.progress.obs_rms.normalize(&mut x);
        }
        let x = Tensor::from_slice(&x)
            .view([e as i64, d as i64])
            .to_device(self.device);
        let h = self.state(h);
        let (policy, next) = tch::no_grad(|| self.net.policy_step(&x, &h));
        (to_vec(&policy.mean), to_vec(&next))
    }

    /// exp(log π_now(a) − log π_at_collection(a)) for every stored sample, computed as
    /// the update computes it (a recurrent actor replays its sequences): all ones before
    /// any update (the first epoch's ratio), by construction. Step-major over sequences.
    pub fn rollout_ratios(&self) -> Vec<f32> {
        let r = &self.rollout;
        let n = r.len * self.shape.n_envs;
        let zeros = vec![0.0; n];
        // Whole sequences of seq_len when the rollout holds them, else one per instance.
        let seq_len = match self.net.recurrent() {
            true if r.len.is_multiple_of(self.cfg.seq_len) => self.cfg.seq_len,
            true => r.len,
            false => 1,
        };
        let batches = Batches::new(
            r,
            &self.memory,
            &zeros,
            &zeros,
            self.net.state_dim,
            seq_len,
            self.device,
        )
        .laid_out(self.cfg.sequence_layout);
        let all = Tensor::arange(batches.units() as i64, (Kind::Int64, self.device));
        let ratio = tch::no_grad(|| {
            let (batch, policy, _) = batches.forward(&self.net, &all);
            let (d, a) = (self.shape.input_dim as i64, self.shape.action_dim() as i64);
            let lp = gaussian_log_prob(&batch.narrow(1, d, a), &policy.mean, &policy.log_std)
                .sum_dim_intlist(-1, false, Kind::Float);
            (lp - batch.select(1, d + a)).exp()
        });
        to_vec(&ratio)
    }

    /// A `[E, H]` state tensor on the learner's device (`[E, 0]` for a feed-forward one).
    fn state(&self, h: &[f32]) -> Tensor {
        if !self.net.recurrent() {
            return self.no_state.shallow_clone();
        }
        Tensor::from_slice(h)
            .view([self.shape.n_envs as i64, self.net.state_dim as i64])
            .to_device(self.device)
    }
}

/// A tensor's values, flat, on the host.
fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::try_from(t.to_device(Device::Cpu).reshape([-1])).expect("f32 tensor")
}

/// A rollout laid out for minibatches. Every per-sample quantity is in one tensor of
/// rows `[inputs | actions | log-prob | value | advantage | return | per-dimension
/// log-probs (where the rollout keeps them)]`, so that a
/// minibatch is one gather (the update is bound by per-call overhead, not arithmetic).
/// A feed-forward learner draws single steps; a recurrent one draws whole sequences of
/// `seq_len` steps of one instance, which it replays from their stored start states.
struct Batches {
    /// `[L, U, k]`: step l of unit u (L = 1 and U = T·E for single steps; else U = T/L·E
    /// sequences, sequence s·E + e holding steps s·L.. of instance e).
    rows: Tensor,
    /// `[L, U]`: 0 where an episode starts at that step (the state is reset there).
    keep: Tensor,
    /// `[U, H]`: each sequence's first step's states, actor and critic.
    h_actor: Tensor,
    h_critic: Tensor,
    /// `learn.sequence_layout = "interleaved"`: a minibatch's sequences are read as the
    /// paper's code reads them ([`SequenceLayout::Interleaved`]).
    interleaved: bool,
    input_dim: i64,
}

impl Batches {
    fn new(
        r: &Rollout,
        memory: &Memory,
        advantages: &[f32],
        returns: &[f32],
        state_dim: usize,
        seq_len: usize,
        dev: Device,
    ) -> Self {
        let (e, t) = (r.n_envs as i64, r.len as i64);
        let (n, d, a) = (t * e, r.input_dim as i64, r.action_dim as i64);
        let column = |v: &[f32]| Tensor::from_slice(&v[..n as usize]).view([n, 1]);
        let mut columns = vec![
            Tensor::from_slice(&r.inputs[..(n * d) as usize]).view([n, d]),
            Tensor::from_slice(&r.actions[..(n * a) as usize]).view([n, a]),
            column(&r.log_probs),
            column(&r.values),
            column(advantages),
            column(returns),
        ];
        if !r.log_probs_dims.is_empty() {
            columns.push(Tensor::from_slice(&r.log_probs_dims[..(n * a) as usize]).view([n, a]));
        }
        let rows = Tensor::cat(&columns, 1);
        let l = seq_len as i64;
        let s = t / l;
        // Row t·E + e → [S, L, E, k] → [L, S, E, k] → [L, S·E, k].
        let to_units = |x: Tensor, k: i64| -> Tensor {
            x.view([s, l, e, k])
                .permute([1, 0, 2, 3])
                .reshape([l, s * e, k])
        };
        let width = rows.size()[1];
        let rows = to_units(rows, width).to_device(dev);
        // An episode starts at step t of instance e when step t − 1 ended one.
        let keep: Vec<f32> = (0..n as usize)
            .map(|i| match i.checked_sub(e as usize) {
                Some(prev) if r.dones[prev] => 0.0,
                _ => 1.0,
            })
            .collect();
        let keep = to_units(Tensor::from_slice(&keep).view([n, 1]), 1)
            .squeeze_dim(-1)
            .to_device(dev);
        let h = state_dim as i64;
        let starts = |states: &[f32]| -> Tensor {
            if h == 0 {
                return Tensor::zeros([s * e, 0], (Kind::Float, dev));
            }
            to_units(
                Tensor::from_slice(&states[..(n * h) as usize]).view([n, h]),
                h,
            )
            .get(0)
            .to_device(dev)
        };
        Self {
            h_actor: starts(&memory.rollout_actor),
            h_critic: starts(&memory.rollout_critic),
            rows,
            keep,
            interleaved: false,
            input_dim: d,
        }
    }

    fn laid_out(self, layout: SequenceLayout) -> Self {
        Self {
            interleaved: layout == SequenceLayout::Interleaved && self.rows.size()[0] > 1,
            ..self
        }
    }

    /// How many units (steps or sequences) there are to draw.
    fn units(&self) -> usize {
        self.rows.size()[1] as usize
    }

    /// The rows, policy and values of the units `idx`, each step-major
    /// (`[L·|idx|, ..]`), from the networks as they are now.
    fn forward(&self, net: &ActorCritic, idx: &Tensor) -> (Tensor, Gaussian, Tensor) {
        let mut rows = self.rows.index_select(1, idx);
        let (l, u, k) = (rows.size()[0], rows.size()[1], rows.size()[2]);
        let d = self.input_dim;
        let mut keep = self.keep.index_select(1, idx);
        let mut h_actor = self.h_actor.index_select(0, idx);
        let mut h_critic = self.h_critic.index_select(0, idx);
        if self.interleaved {
            // The chunks end to end, read step-major; the state each replay starts
            // from is reset where its first sample starts an episode (the code's
            // `hxs * masks[0]`).
            rows = rows.permute([1, 0, 2]).reshape([l, u, k]);
            keep = keep.permute([1, 0]).reshape([l, u]);
            let first = keep.get(0).unsqueeze(-1);
            h_actor *= &first;
            h_critic *= first;
        }
        let inputs = rows.narrow(2, 0, d);
        let policy = net.policy_sequences(&inputs, &h_actor, &keep);
        let values = net.value_sequences(&inputs, &h_critic, &keep);
        (rows.view([l * u, k]), policy, values)
    }
}

/// One instance's raw action (Gaussian sample or mean) as the world and radio take it:
/// controls clipped to [-1, 1] into `controls`; returns the priority (`σ(z)`, or
/// `z` clamped to [0, 1], as `squash` says; 0.5 for the baseline, which has no priority
/// dimension).
fn to_env_action(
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

/// What one minibatch's update looked like, measured before its step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Diagnostics {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    /// CleanRL's estimator: mean of (r − 1) − log r, ≥ 0 and unbiased for KL(old‖new).
    pub approx_kl: f64,
    /// Fraction of samples whose ratio left [1 − ε, 1 + ε].
    pub clip_frac: f64,
    pub ratio_mean: f64,
    pub ratio_max: f64,
}

impl Diagnostics {
    /// One conversion to the host for all seven (the update is bound by per-call cost).
    pub fn measure(
        pg_loss: &Tensor,
        v_loss: &Tensor,
        entropy: &Tensor,
        log_ratio: &Tensor,
        clip: f64,
    ) -> Self {
        let v: Vec<f64> = tch::no_grad(|| {
            let ratio = &log_ratio.exp();
            let kl = ((ratio - 1.0) - log_ratio).mean(Kind::Float);
            let clipped = (ratio - 1.0)
                .abs()
                .gt(clip)
                .to_kind(Kind::Float)
                .mean(Kind::Float);
            let all = Tensor::stack(
                &[
                    pg_loss.detach(),
                    v_loss.detach(),
                    entropy.detach(),
                    kl,
                    clipped,
                    ratio.mean(Kind::Float),
                    ratio.max(),
                ],
                0,
            );
            Vec::try_from(all.to_kind(Kind::Double).to_device(Device::Cpu)).expect("f64")
        });
        Self {
            policy_loss: v[0],
            value_loss: v[1],
            entropy: v[2],
            approx_kl: v[3],
            clip_frac: v[4],
            ratio_mean: v[5],
            ratio_max: v[6],
        }
    }

    /// Means over minibatches (the max of the maxima); NaN for none.
    pub fn mean(all: &[Diagnostics]) -> Self {
        if all.is_empty() {
            return Self {
                policy_loss: f64::NAN,
                value_loss: f64::NAN,
                entropy: f64::NAN,
                approx_kl: f64::NAN,
                clip_frac: f64::NAN,
                ratio_mean: f64::NAN,
                ratio_max: f64::NAN,
            };
        }
        let n = all.len() as f64;
        let mean = |f: fn(&Diagnostics) -> f64| all.iter().map(f).sum::<f64>() / n;
        Self {
            policy_loss: mean(|d| d.policy_loss),
            value_loss: mean(|d| d.value_loss),
            entropy: mean(|d| d.entropy),
            approx_kl: mean(|d| d.approx_kl),
            clip_frac: mean(|d| d.clip_frac),
            ratio_mean: mean(|d| d.ratio_mean),
            ratio_max: all.iter().map(|d| d.ratio_max).fold(f64::MIN, f64::max),
        }
    }
}

/// Advantages normalised in place over the whole rollout: mean 0 and population std 1
/// (+1e-5), as the paper's code does before its epochs.
pub fn normalize_rollout_advantages(adv: &mut [f32]) {
    let n = adv.len() as f64;
    let mean = adv.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = adv.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
    let std = var.sqrt() + 1e-5;
    for x in adv {
        *x = ((*x as f64 - mean) / std) as f32;
    }
}

/// Advantages normalised to mean 0 and (sample) std 1 within the minibatch.
pub fn normalize_advantages(adv: &Tensor) -> Tensor {
    (adv - adv.mean(Kind::Float)) / (adv.std(true) + 1e-8)
}

/// 1 − Var(returns − values) / Var(returns): 1 for a perfect critic, 0 for one that
/// predicts the mean, negative for worse; NaN when the returns do not vary.
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let var = |x: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = x.collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
    };
    let var_returns = var(&mut returns.iter().map(|&r| r as f64));
    if var_returns == 0.0 || returns.is_empty() {
        return f64::NAN;
    }
    let var_residual = var(&mut returns.iter().zip(values).map(|(&r, &v)| (r - v) as f64));
    1.0 - var_residual / var_returns
}

/// The log-probabilities under the policy that collected a minibatch's samples.
pub enum OldLogProbs {
    /// Summed over every action dimension, `[B]` (`learn.priority_ratio = "joint"`).
    Joint(Tensor),
    /// The controls' sum and the priority's (the last dimension), `[B]` each
    /// (`"separate"`).
    Separate { control: Tensor, priority: Tensor },
    /// Every dimension's, `[B, a]` (`"per_dimension"`).
    PerDimension(Tensor),
}

/// Per-dimension log-probabilities `[B, a]` → the controls' sum and the priority's
/// (the last dimension), `[B]` each.
pub fn split_log_probs(log_probs: &Tensor) -> (Tensor, Tensor) {
    let a = log_probs.size()[1];
    (
        log_probs
            .narrow(1, 0, a - 1)
            .sum_dim_intlist(-1, false, Kind::Float),
        log_probs.select(1, a - 1),
    )
}

/// PPO's policy loss from the per-dimension log-probabilities `[B, a]` of the current
/// policy: the clipped surrogate of the joint ratio, or the sum of one clipped
/// surrogate per part (controls, priority) with the same advantages. Returns the joint
/// log-ratio (what the approximate KL and the clip fraction are measured on, in
/// either case) and the loss.
pub fn surrogate(
    log_probs: &Tensor,
    old: &OldLogProbs,
    advantages: &Tensor,
    clip: f64,
) -> (Tensor, Tensor) {
    match old {
        OldLogProbs::Joint(old) => {
            let log_ratio = log_probs.sum_dim_intlist(-1, false, Kind::Float) - old;
            let loss = policy_loss(&log_ratio.exp(), advantages, clip);
            (log_ratio, loss)
        }
        OldLogProbs::Separate { control, priority } => {
            let (new_control, new_priority) = split_log_probs(log_probs);
            let (rc, rp) = (new_control - control, new_priority - priority);
            let loss =
                policy_loss(&rc.exp(), advantages, clip) + policy_loss(&rp.exp(), advantages, clip);
            (rc + rp, loss)
        }
        OldLogProbs::PerDimension(old) => {
            // Σ over dimensions of each one's clipped surrogate, averaged over samples.
            let log_ratio = log_probs - old;
            let ratio = log_ratio.exp();
            let adv = advantages.unsqueeze(-1);
            let unclipped = -&adv * &ratio;
            let clipped = -adv * ratio.clamp(1.0 - clip, 1.0 + clip);
            let loss = unclipped
                .max_other(&clipped)
                .sum_dim_intlist(-1, false, Kind::Float)
                .mean(Kind::Float);
            (log_ratio.sum_dim_intlist(-1, false, Kind::Float), loss)
        }
    }
}

/// Clipped surrogate: mean of max(−A·r, −A·clip(r, 1−ε, 1+ε)).
pub fn policy_loss(ratio: &Tensor, advantages: &Tensor, clip: f64) -> Tensor {
    let unclipped = -advantages * ratio;
    let clipped = -advantages * ratio.clamp(1.0 - clip, 1.0 + clip);
    unclipped.max_other(&clipped).mean(Kind::Float)
}

/// Value loss, clipped around the rollout's values when `clip > 0`: ½·mean of
/// max(ℓ(v − R), ℓ(v_clipped − R)) with ℓ the squared error, or twice the Huber loss
/// of δ = `huber` where it is given (so that both are ½ e² near 0).
pub fn value_loss(
    values: &Tensor,
    old_values: &Tensor,
    returns: &Tensor,
    clip: f64,
    huber: Option<f64>,
) -> Tensor {
    let loss = |v: &Tensor| {
        let err = v - returns;
        match huber {
            Some(delta) => {
                let abs = err.abs();
                // tch: a.where_self(cond, b) = where(cond, a, b).
                let linear = (&abs - delta / 2.0) * delta;
                (err.square() * 0.5).where_self(&abs.le(delta), &linear) * 2.0
            }
            None => err.square(),
        }
    };
    let unclipped = loss(values);
    if clip > 0.0 {
        let clipped = old_values + (values - old_values).clamp(-clip, clip);
        unclipped.max_other(&loss(&clipped)).mean(Kind::Float) * 0.5
    } else {
        unclipped.mean(Kind::Float) * 0.5
    }
}

/// The factor that brings the global L2 norm of the flat gradients `grads` down to
/// `max_norm` (1 where it is already within it).
pub fn clip_scale(grads: &[&Tensor], max_norm: f64) -> f64 {
    let total = tch::no_grad(|| {
        grads
            .iter()
            .map(|g| g.square().sum(Kind::Float))
            .reduce(|a, b| a + b)
            .map_or(0.0, |sq| sq.double_value(&[]).sqrt())
    });
    if total > max_norm {
        max_norm / (total + 1e-6)
    } else {
        1.0
    }
}
