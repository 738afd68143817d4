//! The clipped PPO update of a full rollout: targets (GAE), the minibatch steps of every
//! epoch (losses, KL limit, gradient clip, Adam, log-std bounds), and the metrics row.

use std::time::Instant;

use protocol::config::{AdvantageNorm, GradClip, LearnConfig, PriorityRatio};
use protocol::limits::MAX_CONTROL_DIM;
use rand::seq::SliceRandom;
use tch::{Kind, Tensor};

use crate::batches::Batches;
use crate::buffer::gae;
use crate::distribution::gaussian_log_prob;
use crate::losses::{
    clip_factor, clip_scale, explained_variance, normalize_advantages,
    normalize_rollout_advantages, split_log_probs, surrogate, value_loss, OldLogProbs,
};
use crate::metrics::{Diagnostics, UpdateStats};
use crate::ppo::{to_vec, Learner};

impl Learner {
    /// The clipped PPO update on the full rollout; `next_x` is the input after it.
    pub(crate) fn update(&mut self, next_x: &Tensor) -> UpdateStats {
        let rollout_s = self.rollout_started.elapsed().as_secs_f64();
        let started = Instant::now();
        let cfg = self.cfg.clone();
        let (advantages, returns, explained_variance) = self.targets(next_x, &cfg);
        if cfg.anneal_lr {
            let frac = 1.0 - self.progress.updates as f64 / self.progress.planned_updates as f64;
            self.adam_actor.lr = cfg.lr_actor * frac.max(0.0);
            self.adam_critic.lr = cfg.lr_critic * frac.max(0.0);
        }
        // The libtorch engine's rollout as tensors; the fused engines read the rollout.
        let fused = self.fused.is_some() || self.fused_recurrent.is_some();
        let batches = (!fused).then(|| {
            Batches::new(
                &self.rollout,
                &self.memory,
                &advantages,
                &returns,
                self.net.state_dim,
                if self.net.recurrent() { cfg.seq_len } else { 1 },
                self.device,
            )
            .laid_out(cfg.sequence_layout)
        });

        // A minibatch is whole sequences (single steps for a feed-forward learner).
        let units = match (&batches, &self.fused_recurrent) {
            (Some(b), _) => b.units(),
            (None, Some(engine)) => engine.units(&self.rollout),
            (None, None) => self.rollout.len * self.shape.n_envs,
        };
        let minibatch = units / cfg.minibatches;
        let old_parts = batches
            .as_ref()
            .and_then(|b| self.old_part_log_probs(b, &cfg));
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
                let units = &order[mb * minibatch..(mb + 1) * minibatch];
                let (diag, stepped) = match &batches {
                    Some(batches) => {
                        let idx = Tensor::from_slice(units).to_device(self.device);
                        let (diag, log_std) =
                            self.minibatch_step(batches, &idx, old_parts.as_ref(), &cfg);
                        let stepped = log_std.is_some();
                        if log_std.is_some() {
                            last_policy_log_std = log_std;
                        }
                        (diag, stepped)
                    }
                    None if self.fused_recurrent.is_some() => {
                        let (diag, log_std) =
                            self.fused_recurrent_step(units, (&advantages, &returns), &cfg);
                        let stepped = log_std.is_some();
                        if log_std.is_some() {
                            last_policy_log_std = log_std;
                        }
                        (diag, stepped)
                    }
                    None => self.fused_step(units, (&advantages, &returns), &cfg),
                };
                epoch_diag.push(diag);
                if !stepped {
                    break 'epochs;
                }
                steps_taken += 1;
            }
        }
        let reported = Diagnostics::mean(&epoch_diag);
        let epochs_run = steps_taken as f64 / cfg.minibatches as f64;
        let stats = self.update_stats(
            reported,
            last_policy_log_std,
            epochs_run,
            explained_variance,
        );
        UpdateStats {
            rollout_s,
            update_s: started.elapsed().as_secs_f64(),
            ..stats
        }
    }

    /// The update's targets from the rollout and the input after it (`next_x`, whose
    /// value bootstraps the last step): GAE advantages (normalised over the rollout where
    /// `advantage_norm` says so), returns, and the critic's explained variance.
    pub(crate) fn targets(&self, next_x: &Tensor, cfg: &LearnConfig) -> (Vec<f32>, Vec<f32>, f64) {
        let e = self.shape.n_envs;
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
        (advantages, returns, explained_variance)
    }

    /// With separate ratios, each part's log-probability under the policy that
    /// collected the rollout: one pass of the networks before any step (they are still
    /// that policy), `[L, U]` like the units, controls and priority. (Per-dimension
    /// ratios use the log-probabilities stored at collection, which travel with the
    /// rows.)
    fn old_part_log_probs(&self, batches: &Batches, cfg: &LearnConfig) -> Option<(Tensor, Tensor)> {
        if cfg.priority_ratio != PriorityRatio::Separate || !self.shape.with_priority {
            return None;
        }
        let (d, a) = (self.shape.input_dim as i64, self.shape.action_dim() as i64);
        let units = batches.units() as i64;
        let all = Tensor::arange(units, (Kind::Int64, self.device));
        Some(tch::no_grad(|| {
            let (batch, policy, _) = batches.forward(&self.net, &all);
            let lp = gaussian_log_prob(&batch.narrow(1, d, a), &policy.mean, &policy.log_std);
            let (control, priority) = split_log_probs(&lp);
            (control.view([-1, units]), priority.view([-1, units]))
        }))
    }

    /// One minibatch of the units `idx`: its losses and diagnostics (measured before the
    /// step), then one Adam step of actor and critic with their gradients clipped.
    /// Returns the diagnostics and the policy's log-std rows, or no rows where the KL
    /// limit stopped the update before this step.
    fn minibatch_step(
        &mut self,
        batches: &Batches,
        idx: &Tensor,
        old_parts: Option<&(Tensor, Tensor)>,
        cfg: &LearnConfig,
    ) -> (Diagnostics, Option<Tensor>) {
        let (loss, diag, log_std) = self.minibatch_loss(batches, idx, old_parts, cfg);
        // The trust region: once this minibatch shows the policy has moved further than
        // target_kl from the one that collected the rollout, no more steps
        // (Stable-Baselines3's early stop, without its 1.5 factor).
        if cfg.target_kl > 0.0 && diag.approx_kl > cfg.target_kl {
            return (diag, None);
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
        (diag, Some(log_std))
    }

    /// The loss of the minibatch of units `idx` under the networks as they are, its
    /// diagnostics, and the policy's log-std rows (detached).
    pub(crate) fn minibatch_loss(
        &mut self,
        batches: &Batches,
        idx: &Tensor,
        old_parts: Option<&(Tensor, Tensor)>,
        cfg: &LearnConfig,
    ) -> (Tensor, Diagnostics, Tensor) {
        let (d, a) = (self.shape.input_dim as i64, self.shape.action_dim() as i64);
        let (batch, policy, values) = batches.forward(&self.net, idx);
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
        let old = match (old_parts, cfg.priority_ratio) {
            (Some((control, priority)), _) => OldLogProbs::Separate {
                control: control.index_select(1, idx).reshape([-1]),
                priority: priority.index_select(1, idx).reshape([-1]),
            },
            (None, PriorityRatio::PerDimension) => {
                OldLogProbs::PerDimension(batch.narrow(1, d + a + 4, a))
            }
            (None, _) => OldLogProbs::Joint(mb_old_log_probs),
        };
        let (log_ratio, pg_loss) = surrogate(&new_log_probs, &old, &mb_adv, cfg.clip);
        // The value normaliser takes in every minibatch's returns before the critic is
        // fitted to them, normalised (the paper code's order).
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
        (loss, diag, policy.log_std.detach())
    }

    /// [`Learner::minibatch_step`] by the fused engine: the same losses, KL limit,
    /// clip, Adam steps and log-std bounds, on the rollout's rows `units`. Returns the
    /// diagnostics and whether a step was taken.
    fn fused_step(
        &mut self,
        units: &[i64],
        targets: (&[f32], &[f32]),
        cfg: &LearnConfig,
    ) -> (Diagnostics, bool) {
        let fused = self.fused.as_mut().expect("the fused engine");
        let (adam_actor, adam_critic) = (&mut self.adam_actor, &mut self.adam_critic);
        let (diag, d_log_std) =
            fused.forward(adam_actor, adam_critic, &self.rollout, units, targets, cfg);
        if cfg.target_kl > 0.0 && diag.approx_kl > cfg.target_kl {
            return (diag, false);
        }
        let (actor_sq, critic_sq) = fused.backward(adam_actor, adam_critic, &d_log_std);
        self.fused_adam_steps((actor_sq, critic_sq), cfg);
        (diag, true)
    }

    /// [`Learner::minibatch_step`] by the recurrent fused engine, on the rollout's
    /// sequences `units`. Returns the diagnostics and the policy's mean log-std over the
    /// minibatch's rows `[1, a]`, or none where the KL limit stopped the update.
    fn fused_recurrent_step(
        &mut self,
        units: &[i64],
        targets: (&[f32], &[f32]),
        cfg: &LearnConfig,
    ) -> (Diagnostics, Option<Tensor>) {
        let engine = self
            .fused_recurrent
            .as_mut()
            .expect("the recurrent fused engine");
        let diag = engine.forward(
            &self.adam_actor,
            &self.adam_critic,
            &self.rollout,
            &self.memory,
            units,
            targets,
            self.value_norm.as_mut(),
            cfg,
        );
        if cfg.target_kl > 0.0 && diag.approx_kl > cfg.target_kl {
            return (diag, None);
        }
        let log_std = engine.mean_log_std();
        let norms = engine.backward(&mut self.adam_actor, &mut self.adam_critic);
        self.fused_adam_steps(norms, cfg);
        let a = log_std.len() as i64;
        (diag, Some(Tensor::from_slice(&log_std).view([1, a])))
    }

    /// One Adam step of actor and critic from gradients of squared norms `actor_sq` and
    /// `critic_sq` in their flat buffers, clipped as `grad_clip` says; then the
    /// log-std bounds.
    fn fused_adam_steps(&mut self, (actor_sq, critic_sq): (f64, f64), cfg: &LearnConfig) {
        let (actor_scale, critic_scale) = match cfg.grad_clip {
            GradClip::Global => {
                let scale = clip_factor((actor_sq + critic_sq).sqrt(), cfg.max_grad_norm);
                (scale, scale)
            }
            GradClip::PerNetwork => (
                clip_factor(actor_sq.sqrt(), cfg.max_grad_norm),
                clip_factor(critic_sq.sqrt(), cfg.max_grad_norm),
            ),
        };
        self.adam_actor.step(actor_scale);
        self.adam_critic.step(critic_scale);
        self.project_log_std();
    }

    /// Closes an update: its metrics row (timings left at 0 for the caller), and the
    /// rollout's sums and buffer emptied for the next one.
    fn update_stats(
        &mut self,
        reported: Diagnostics,
        last_policy_log_std: Option<Tensor>,
        epochs_run: f64,
        explained_variance: f64,
    ) -> UpdateStats {
        let a = self.shape.action_dim();
        let n = self.rollout.len * self.shape.n_envs;
        // The parameter after the update; the linear head's mean over the samples of
        // the last minibatch that took a step (measured before it).
        let log_std: Vec<f32> = match (self.net.log_std_parameter(), last_policy_log_std) {
            (Some(p), _) => to_vec(&p.detach()),
            (None, Some(rows)) => to_vec(&rows.mean_dim(0, false, Kind::Float)),
            (None, None) => vec![f32::NAN; a],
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
        let with_priority = self.shape.with_priority;
        let stats = UpdateStats {
            update: self.progress.updates,
            steps: self.progress.steps,
            env_steps: self.progress.steps * self.shape.n_envs as u64,
            episodes: finished.len() as u64,
            mean_return: mean_of(|f| f.0),
            mean_return_control: mean_of(|f| f.1),
            policy_loss: reported.policy_loss,
            value_loss: reported.value_loss,
            entropy: reported.entropy,
            approx_kl: reported.approx_kl,
            clip_frac: reported.clip_frac,
            mean_priority: if with_priority {
                self.progress.priority_sum / n as f64
            } else {
                f64::NAN
            },
            levels: std::mem::take(&mut self.progress.levels),
            rollout_s: 0.0,
            update_s: 0.0,
            step_reward: self.progress.step_reward_sum / n as f64,
            step_reward_control: self.progress.step_reward_control_sum / n as f64,
            log_std_control,
            log_std_priority: if with_priority {
                log_std[c] as f64
            } else {
                f64::NAN
            },
            ratio_mean: reported.ratio_mean,
            ratio_max: reported.ratio_max,
            epochs_run,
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
}
