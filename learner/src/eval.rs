//! Acting without learning: the mean action for evaluation (with its own GRU state),
//! and the probability ratios the update would see (what the tests of a replay check).

use tch::{Kind, Tensor};

use crate::batches::Batches;
use crate::carried::reset_ended;
use crate::distribution::gaussian_log_prob;
use crate::ppo::{to_env_action, to_vec, Learner, Shape};

impl Learner {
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
    pub(crate) fn mean_from(&self, inputs: &[f32], h: &[f32]) -> (Vec<f32>, Vec<f32>) {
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
}
