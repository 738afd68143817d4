//! The recurrent learner's minibatch step without libtorch (`learn.update_engine =
//! "fused"` with `learn.recurrent = true`, the paper code's learner among others): the
//! replay of whole sequences through LayerNorms, the MLP body and the GRU, the heads
//! (the mean, and the log-std as a parameter or a clamped linear head), the PPO losses
//! (joint or per-dimension ratios; squared or Huber value loss, clipped, on normalised
//! targets) and the backward pass through time, over flat f32 buffers.
//!
//! Why: at the paper's configuration a libtorch update runs at 2.3–2.9× its arithmetic
//! floor (`results/benchmarks/REPORT.md`), its time in a few thousand small dispatched
//! operators per epoch (every GRU step is a dozen). The formulas are those of `nets`
//! (`Gru::sequences`, LayerNorm with ε = 1e-5), `batches` (the step-major layouts, the
//! paper's interleaved one included), `losses` and `distribution`, with PyTorch's rules
//! at the edges (`maximum` splits its gradient at a tie, `clamp` passes it at its bounds
//! inclusive, `where(|e| ≤ δ)` takes the square at δ); the rounding is not libtorch's.

use protocol::config::{
    Activation, AdvantageNorm, LearnConfig, LogStdHead, PriorityRatio, SequenceLayout,
};

use super::{clipped_surrogate, clipped_value_loss, normalize_sample, sum_squares, Dense};
use crate::adam::Adam;
use crate::buffer::Rollout;
use crate::carried::Memory;
use crate::distribution::LOG_SQRT_2PI;
use crate::metrics::Diagnostics;
use crate::normalize::ValueNorm;

mod trunk;
use trunk::{Trunk, TrunkScratch};

/// The actor's heads on its features `[rows, H]`: the means, the log-stds before their
/// clamp (`raw`) and after it, `[rows, a]` each.
fn heads(
    (mean_out, head): (&Dense, &LogStdPlace),
    pa: &[f32],
    features: &[f32],
    rows: usize,
    mean: &mut Vec<f32>,
    raw: &mut Vec<f32>,
    log_std: &mut Vec<f32>,
) {
    let a = mean_out.out;
    mean.resize(rows * a, 0.0);
    mean_out.forward(pa, features, rows, mean);
    raw.resize(rows * a, 0.0);
    log_std.resize(rows * a, 0.0);
    match head {
        LogStdPlace::Parameter(at) => {
            for row in raw.chunks_exact_mut(a) {
                row.copy_from_slice(&pa[*at..*at + a]);
            }
            log_std.copy_from_slice(raw);
        }
        LogStdPlace::Linear { dense, min, max } => {
            dense.forward(pa, features, rows, raw);
            for (i, (y, &x)) in log_std.iter_mut().zip(raw.iter()).enumerate() {
                let k = i % a;
                // clamp(x, min, max) as PyTorch's clamp_tensor: max(min(x, hi), lo).
                *y = x.min(max[k]).max(min[k]);
            }
        }
    }
}

/// Acting's buffers (kept apart from the update's).
#[derive(Default)]
struct Acting {
    actor: TrunkScratch,
    critic: TrunkScratch,
    keep: Vec<f32>,
    mean: Vec<f32>,
    raw: Vec<f32>,
    log_std: Vec<f32>,
    value: Vec<f32>,
}

/// Where the actor's log-std comes from (`learn.log_std_head`), as in `nets`.
enum LogStdPlace {
    /// The parameter `[a]` at this offset of the actor's buffer.
    Parameter(usize),
    /// A linear layer of the actor's features, clamped per dimension.
    Linear {
        dense: Dense,
        min: Vec<f32>,
        max: Vec<f32>,
    },
}

/// The recurrent fused engine of one learner: where its parameters lie, and its buffers.
pub(crate) struct Recurrent {
    actor: Trunk,
    critic: Trunk,
    mean_out: Dense,
    head: LogStdPlace,
    value_out: Dense,
    relu: bool,
    per_dimension: bool,
    interleaved: bool,
    seq_len: usize,
    input_dim: usize,
    action_dim: usize,
    /// The minibatch gathered from the rollout, step-major (`[R, ..]`, R = L·u).
    x: Vec<f32>,
    actions: Vec<f32>,
    /// `[R]` (joint) or `[R, a]` (per dimension).
    old_log_probs: Vec<f32>,
    old_values: Vec<f32>,
    advantages: Vec<f32>,
    targets: Vec<f32>,
    keep: Vec<f32>,
    h0_actor: Vec<f32>,
    h0_critic: Vec<f32>,
    /// The heads' outputs: means and log-stds `[R, a]` (the clamp's input too), values.
    mean: Vec<f32>,
    log_std_raw: Vec<f32>,
    log_std: Vec<f32>,
    d_mean: Vec<f32>,
    d_log_std: Vec<f32>,
    d_value: Vec<f32>,
    d_features: Vec<f32>,
    units: usize,
    actor_s: TrunkScratch,
    critic_s: TrunkScratch,
    acting: Acting,
}

impl Recurrent {
    /// The engine for the recurrent networks whose parameters the two Adams hold.
    pub(crate) fn new(
        adam_actor: &Adam,
        adam_critic: &Adam,
        cfg: &LearnConfig,
        input_dim: usize,
        action_dim: usize,
        control_dim: usize,
    ) -> Result<Self, String> {
        if cfg.priority_ratio == PriorityRatio::Separate {
            return Err("learn.priority_ratio = \"separate\" is not fused".into());
        }
        let bounds = |control: f64, priority: f64| -> Vec<f32> {
            (0..action_dim)
                .map(|k| if k < control_dim { control } else { priority } as f32)
                .collect()
        };
        let head = match cfg.log_std_head {
            LogStdHead::Parameter => {
                let (at, len) = adam_actor
                    .span("actor_log_std")
                    .ok_or("the actor has no log-std parameter")?;
                if len != action_dim {
                    return Err(format!("the log-std has {len} values, not {action_dim}"));
                }
                LogStdPlace::Parameter(at)
            }
            LogStdHead::Linear => LogStdPlace::Linear {
                dense: Dense::find(adam_actor, "actor.log_std_out")?,
                min: bounds(cfg.log_std_min, cfg.priority_log_std_min),
                max: bounds(cfg.log_std_max, cfg.priority_log_std_max),
            },
        };
        Ok(Self {
            actor: Trunk::find(adam_actor, "actor", cfg)?,
            critic: Trunk::find(adam_critic, "critic", cfg)?,
            mean_out: Dense::find(adam_actor, "actor.out")?,
            head,
            value_out: Dense::find(adam_critic, "critic.out")?,
            relu: cfg.activation == Activation::Relu,
            per_dimension: cfg.priority_ratio == PriorityRatio::PerDimension,
            interleaved: cfg.sequence_layout == SequenceLayout::Interleaved && cfg.seq_len > 1,
            seq_len: cfg.seq_len,
            input_dim,
            action_dim,
            x: Vec::new(),
            actions: Vec::new(),
            old_log_probs: Vec::new(),
            old_values: Vec::new(),
            advantages: Vec::new(),
            targets: Vec::new(),
            keep: Vec::new(),
            h0_actor: Vec::new(),
            h0_critic: Vec::new(),
            mean: Vec::new(),
            log_std_raw: Vec::new(),
            log_std: Vec::new(),
            d_mean: Vec::new(),
            d_log_std: Vec::new(),
            d_value: Vec::new(),
            d_features: Vec::new(),
            units: 0,
            actor_s: TrunkScratch::default(),
            critic_s: TrunkScratch::default(),
            acting: Acting::default(),
        })
    }

    /// Acting's forward pass of one step for `rows` instances `x` `[rows, d]` from their
    /// states `h_actor`, `h_critic` `[rows, H]`, which move on to the next ones: the
    /// policy's means and log-stds `[rows, a]` and the values `[rows]`.
    pub(crate) fn act<'s>(
        &'s mut self,
        adam_actor: &Adam,
        adam_critic: &Adam,
        x: &[f32],
        rows: usize,
        (h_actor, h_critic): (&mut [f32], &mut [f32]),
    ) -> (&'s [f32], &'s [f32], &'s [f32]) {
        let (pa, pc) = (adam_actor.host_params(), adam_critic.host_params());
        let s = &mut self.acting;
        s.keep.resize(rows, 1.0);
        self.actor
            .forward(pa, x, rows, h_actor, &s.keep, self.relu, &mut s.actor);
        self.critic
            .forward(pc, x, rows, h_critic, &s.keep, self.relu, &mut s.critic);
        h_actor.copy_from_slice(&s.actor.h[..h_actor.len()]);
        h_critic.copy_from_slice(&s.critic.h[..h_critic.len()]);
        let actor_heads = (&self.mean_out, &self.head);
        let features = &s.actor.features;
        heads(
            actor_heads,
            pa,
            features,
            rows,
            &mut s.mean,
            &mut s.raw,
            &mut s.log_std,
        );
        s.value.resize(rows, 0.0);
        self.value_out
            .forward(pc, &s.critic.features, rows, &mut s.value);
        (&s.mean, &s.log_std, &s.value)
    }

    /// How many sequences the rollout holds (the units a minibatch draws).
    pub(crate) fn units(&self, r: &Rollout) -> usize {
        r.len / self.seq_len * r.n_envs
    }

    /// Gathers the sequences `units` step-major, as `Batches::forward` lays them out:
    /// step l of sequence j at row l·u + j; with the interleaved layout the chunks end
    /// to end read step-major, each replay's start state reset where its first sample
    /// starts an episode.
    fn gather(
        &mut self,
        r: &Rollout,
        memory: &Memory,
        units: &[i64],
        advantages: &[f32],
        returns: &[f32],
    ) {
        let (d, a, l, e) = (self.input_dim, self.action_dim, self.seq_len, r.n_envs);
        let u = units.len();
        let rows = l * u;
        let h = self.actor.width;
        self.x.resize(rows * d, 0.0);
        self.actions.resize(rows * a, 0.0);
        let per = if self.per_dimension { a } else { 1 };
        self.old_log_probs.resize(rows * per, 0.0);
        for v in [
            &mut self.old_values,
            &mut self.advantages,
            &mut self.targets,
            &mut self.keep,
        ] {
            v.resize(rows, 0.0);
        }
        // The rollout row of step `step` of sequence `unit` (sequence s·E + e holds
        // steps s·L.. of instance e; rollout row t·E + e).
        let rollout_row = |unit: usize, step: usize| (unit / e * l + step) * e + unit % e;
        for row in 0..rows {
            let (step, j) = (row / u, row % u);
            let (unit, step) = match self.interleaved {
                true => (units[row / l] as usize, row % l),
                false => (units[j] as usize, step),
            };
            let src = rollout_row(unit, step);
            self.x[row * d..(row + 1) * d].copy_from_slice(&r.inputs[src * d..(src + 1) * d]);
            self.actions[row * a..(row + 1) * a]
                .copy_from_slice(&r.actions[src * a..(src + 1) * a]);
            if self.per_dimension {
                self.old_log_probs[row * a..(row + 1) * a]
                    .copy_from_slice(&r.log_probs_dims[src * a..(src + 1) * a]);
            } else {
                self.old_log_probs[row] = r.log_probs[src];
            }
            self.old_values[row] = r.values[src];
            self.advantages[row] = advantages[src];
            self.targets[row] = returns[src];
            // An episode starts at this step when the instance's previous step ended one.
            self.keep[row] = match src.checked_sub(e) {
                Some(prev) if r.dones[prev] => 0.0,
                _ => 1.0,
            };
        }
        for (h0, stored) in [
            (&mut self.h0_actor, &memory.rollout_actor),
            (&mut self.h0_critic, &memory.rollout_critic),
        ] {
            h0.resize(u * h, 0.0);
            for (j, &unit) in units.iter().enumerate() {
                let src = rollout_row(unit as usize, 0);
                let first = if self.interleaved { self.keep[j] } else { 1.0 };
                for c in 0..h {
                    h0[j * h + c] = stored[src * h + c] * first;
                }
            }
        }
        self.units = u;
    }

    /// The forward pass and the losses of the minibatch of sequences `units`: its
    /// diagnostics, with the gradients with respect to the heads' outputs kept for
    /// [`Recurrent::backward`]. The value normaliser takes in the minibatch's returns
    /// first, and the critic is fitted to them normalised (the paper code's order).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &mut self,
        adam_actor: &Adam,
        adam_critic: &Adam,
        r: &Rollout,
        memory: &Memory,
        units: &[i64],
        (advantages, returns): (&[f32], &[f32]),
        value_norm: Option<&mut ValueNorm>,
        cfg: &LearnConfig,
    ) -> Diagnostics {
        self.gather(r, memory, units, advantages, returns);
        let u = self.units;
        let rows = self.keep.len();
        let pa = adam_actor.host_params();
        let pc = adam_critic.host_params();
        self.actor.forward(
            pa,
            &self.x,
            u,
            &self.h0_actor,
            &self.keep,
            self.relu,
            &mut self.actor_s,
        );
        self.critic.forward(
            pc,
            &self.x,
            u,
            &self.h0_critic,
            &self.keep,
            self.relu,
            &mut self.critic_s,
        );
        let (mean, raw, log_std) = (&mut self.mean, &mut self.log_std_raw, &mut self.log_std);
        let actor_heads = (&self.mean_out, &self.head);
        heads(
            actor_heads,
            pa,
            &self.actor_s.features,
            rows,
            mean,
            raw,
            log_std,
        );
        let mut values = vec![0.0f32; rows];
        self.value_out
            .forward(pc, &self.critic_s.features, rows, &mut values);
        if cfg.advantage_norm == AdvantageNorm::Minibatch {
            normalize_sample(&mut self.advantages);
        }
        if let Some(vn) = value_norm {
            vn.update_host(&self.targets);
            vn.normalize_host(&mut self.targets);
        }
        let policy = self.policy_loss(cfg);
        let value_loss = self.value_loss(&values, cfg);
        let entropy = self
            .log_std
            .iter()
            .map(|&s| (s as f64) + 0.5 + LOG_SQRT_2PI)
            .sum::<f64>()
            / rows as f64;
        Diagnostics {
            value_loss,
            entropy,
            ..policy
        }
    }

    /// The clipped surrogate of the joint or the per-dimension ratios with the entropy
    /// bonus: the policy's diagnostics (on the joint ratio either way), and the
    /// gradients with respect to the means and the log-stds (after their clamp) into
    /// `d_mean` and `d_log_std`.
    fn policy_loss(&mut self, cfg: &LearnConfig) -> Diagnostics {
        let (rows, a) = (self.keep.len(), self.action_dim);
        let (lo, hi) = ((1.0 - cfg.clip) as f32, (1.0 + cfg.clip) as f32);
        self.d_mean.resize(rows * a, 0.0);
        self.d_log_std.resize(rows * a, 0.0);
        let (mut pg_sum, mut kl_sum, mut clipped, mut ratio_sum, mut ratio_max) =
            (0.0f64, 0.0f64, 0usize, 0.0f64, f64::NEG_INFINITY);
        let inv_rows = 1.0 / rows as f32;
        let surrogate = |adv: f32, ratio: f32| clipped_surrogate(adv, ratio, (lo, hi));
        let mut lp = vec![0.0f32; a];
        let mut d_lp = vec![0.0f32; a];
        for i in 0..rows {
            let adv = self.advantages[i];
            let mut joint = 0.0f32;
            for k in 0..a {
                let s = self.log_std[i * a + k];
                let var = (s * 2.0).exp();
                let diff = self.actions[i * a + k] - self.mean[i * a + k];
                lp[k] = -(diff * diff / (var * 2.0)) - s - LOG_SQRT_2PI as f32;
                joint += lp[k];
            }
            let joint_log_ratio = if self.per_dimension {
                let mut sum = 0.0f32;
                for k in 0..a {
                    let log_ratio = lp[k] - self.old_log_probs[i * a + k];
                    let (loss, d) = surrogate(adv, log_ratio.exp());
                    pg_sum += loss as f64;
                    d_lp[k] = d * log_ratio.exp() * inv_rows;
                    sum += log_ratio;
                }
                sum
            } else {
                let log_ratio = joint - self.old_log_probs[i];
                let ratio = log_ratio.exp();
                let (loss, d) = surrogate(adv, ratio);
                pg_sum += loss as f64;
                d_lp.fill(d * ratio * inv_rows);
                log_ratio
            };
            let ratio = joint_log_ratio.exp();
            kl_sum += ((ratio - 1.0) - joint_log_ratio) as f64;
            clipped += ((ratio - 1.0).abs() as f64 > cfg.clip) as usize;
            ratio_sum += ratio as f64;
            ratio_max = ratio_max.max(ratio as f64);
            for k in 0..a {
                let s = self.log_std[i * a + k];
                let var = (s * 2.0).exp();
                let diff = self.actions[i * a + k] - self.mean[i * a + k];
                self.d_mean[i * a + k] = d_lp[k] * diff / var;
                // The entropy bonus: −coef · mean over rows of Σ (log σ + …).
                self.d_log_std[i * a + k] =
                    d_lp[k] * (diff * diff / var - 1.0) - cfg.entropy_coef as f32 * inv_rows;
            }
        }
        let n = rows as f64;
        Diagnostics {
            policy_loss: pg_sum / n,
            approx_kl: kl_sum / n,
            clip_frac: clipped as f64 / n,
            ratio_mean: ratio_sum / n,
            ratio_max,
            ..Diagnostics::default()
        }
    }

    /// The value loss of `values` ([`clipped_value_loss`]), its gradient into `d_value`.
    fn value_loss(&mut self, values: &[f32], cfg: &LearnConfig) -> f64 {
        self.d_value.resize(values.len(), 0.0);
        let (old, targets) = (&self.old_values, &self.targets);
        clipped_value_loss((values, old, targets), cfg, &mut self.d_value)
    }

    /// The backward pass of the last [`Recurrent::forward`]: every parameter's gradient
    /// into the Adams' flat gradient buffers. Returns the squared L2 norms of the
    /// actor's and the critic's gradients (for the clip).
    pub(crate) fn backward(&mut self, adam_actor: &mut Adam, adam_critic: &mut Adam) -> (f64, f64) {
        let (rows, a, u) = (self.keep.len(), self.action_dim, self.units);
        let h = self.actor.width;
        let (pa, ga) = adam_actor.host_slices();
        ga.fill(0.0);
        self.d_features.resize(rows * h, 0.0);
        self.actor_s.d_features.resize(rows * h, 0.0);
        self.critic_s.d_features.resize(rows * h, 0.0);
        self.mean_out.backward(
            pa,
            &self.actor_s.features,
            &self.d_mean,
            rows,
            ga,
            Some(&mut self.actor_s.d_features),
        );
        match &self.head {
            LogStdPlace::Parameter(at) => {
                let d = &mut ga[*at..*at + a];
                d.fill(0.0);
                for row in self.d_log_std.chunks_exact(a) {
                    for (g, v) in d.iter_mut().zip(row) {
                        *g += v;
                    }
                }
            }
            LogStdPlace::Linear { dense, min, max } => {
                // Through the clamp: the gradient passes within [min, max], inclusive.
                for (i, d) in self.d_log_std.iter_mut().enumerate() {
                    let (x, k) = (self.log_std_raw[i], i % a);
                    if x < min[k] || x > max[k] {
                        *d = 0.0;
                    }
                }
                dense.backward(
                    pa,
                    &self.actor_s.features,
                    &self.d_log_std,
                    rows,
                    ga,
                    Some(&mut self.d_features),
                );
                for (d, v) in self.actor_s.d_features.iter_mut().zip(&self.d_features) {
                    *d += v;
                }
            }
        }
        self.actor
            .backward(pa, u, &self.keep, self.relu, &mut self.actor_s, ga);
        let actor_sq = sum_squares(ga);
        let (pc, gc) = adam_critic.host_slices();
        gc.fill(0.0);
        self.value_out.backward(
            pc,
            &self.critic_s.features,
            &self.d_value,
            rows,
            gc,
            Some(&mut self.critic_s.d_features),
        );
        self.critic
            .backward(pc, u, &self.keep, self.relu, &mut self.critic_s, gc);
        (actor_sq, sum_squares(gc))
    }

    /// Each dimension's log-std averaged over the last minibatch's rows (measured
    /// before its step), as the update reports the linear head's.
    pub(crate) fn mean_log_std(&self) -> Vec<f32> {
        let a = self.action_dim;
        let rows = (self.log_std.len() / a.max(1)).max(1);
        (0..a)
            .map(|k| self.log_std.iter().skip(k).step_by(a).sum::<f32>() / rows as f32)
            .collect()
    }
}
