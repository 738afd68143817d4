//! The feed-forward learner's minibatch step without libtorch (`learn.update_engine =
//! "fused"`): the forward pass of actor and critic, the PPO losses and their backward
//! pass written out over flat f32 buffers, with `matrixmultiply`'s sgemm for the
//! products. Adam, the gradient clip and the log-std projection stay the learner's.
//!
//! Why: at this project's sizes (hidden 64, a few hundred samples a minibatch) a
//! libtorch minibatch step is about a hundred dispatched operators and autograd nodes
//! whose fixed cost is several times their arithmetic. Here a step is the products and
//! a few loops that each do what several operators did. The formulas are those of
//! `losses`, `distribution` and `nets`, including PyTorch's rules at the edges
//! (`maximum` splits its gradient at a tie; `clamp` passes it at the bounds); the
//! rounding is not libtorch's, so a run differs from the libtorch engine's in the last
//! bits from its first step on (the tests bound one step's difference).
//!
//! Parameters are read from, and gradients written into, the flat buffers of the two
//! [`Adam`]s, where every parameter of the `VarStore`s lives: checkpoints, acting and
//! evaluation see the same tensors whichever engine updates them.

use protocol::config::{Activation, AdvantageNorm, LearnConfig};

use crate::adam::Adam;
use crate::buffer::Rollout;
use crate::distribution::LOG_SQRT_2PI;
use crate::metrics::Diagnostics;

mod dense;
use dense::{fast_tanh, tanh_in_place, Dense};

/// An MLP body and its linear output, as [`crate::nets`] builds them.
struct Mlp {
    hidden: Vec<Dense>,
    out: Dense,
}

impl Mlp {
    fn find(adam: &Adam, prefix: &str, layers: usize) -> Result<Self, String> {
        Ok(Self {
            hidden: (0..layers)
                .map(|k| Dense::find(adam, &format!("{prefix}.fc{k}")))
                .collect::<Result<_, _>>()?,
            out: Dense::find(adam, &format!("{prefix}.out"))?,
        })
    }

    /// The hidden activations (kept for the backward pass) and the output of `x`.
    fn forward(&self, p: &[f32], x: &[f32], rows: usize, relu: bool, s: &mut NetScratch) {
        s.acts.resize_with(self.hidden.len(), Vec::new);
        for (k, layer) in self.hidden.iter().enumerate() {
            let (done, rest) = s.acts.split_at_mut(k);
            let input = if k == 0 { x } else { &done[k - 1] };
            let y = &mut rest[0];
            y.resize(rows * layer.out, 0.0);
            layer.forward(p, input, rows, y);
            if relu {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            } else {
                tanh_in_place(y);
            }
        }
        let last = self.hidden.len().checked_sub(1).map_or(x, |k| &s.acts[k]);
        s.out.resize(rows * self.out.out, 0.0);
        self.out.forward(p, last, rows, &mut s.out);
    }

    /// The gradient of every parameter into `g`, from the loss's gradient with respect
    /// to the output, `s.d_out`.
    fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        rows: usize,
        relu: bool,
        s: &mut NetScratch,
        g: &mut [f32],
    ) {
        let n = self.hidden.len();
        let last = n.checked_sub(1).map_or(x, |k| &s.acts[k]);
        let width = self
            .hidden
            .iter()
            .map(|l| l.inp.max(l.out))
            .max()
            .unwrap_or(0);
        s.d_a.resize(rows * width, 0.0);
        s.d_b.resize(rows * width, 0.0);
        self.out.backward(
            p,
            last,
            &s.d_out,
            rows,
            g,
            (n > 0).then_some(&mut s.d_a[..]),
        );
        for k in (0..n).rev() {
            let layer = &self.hidden[k];
            let (y, dy) = (&s.acts[k], &mut s.d_a[..rows * layer.out]);
            // Through the activation, from its output y: tanh' = 1 − y², relu' = [y > 0]
            // (PyTorch's threshold_backward on the result).
            if relu {
                dy.iter_mut().zip(y).for_each(|(d, &y)| {
                    if y <= 0.0 {
                        *d = 0.0
                    }
                });
            } else {
                dy.iter_mut().zip(y).for_each(|(d, &y)| *d *= 1.0 - y * y);
            }
            let input = if k == 0 { x } else { &s.acts[k - 1] };
            layer.backward(p, input, dy, rows, g, (k > 0).then_some(&mut s.d_b[..]));
            std::mem::swap(&mut s.d_a, &mut s.d_b);
        }
    }
}

/// One network's buffers, kept between minibatches (no allocation on the hot path).
#[derive(Default)]
struct NetScratch {
    acts: Vec<Vec<f32>>,
    out: Vec<f32>,
    d_out: Vec<f32>,
    d_a: Vec<f32>,
    d_b: Vec<f32>,
}

/// The fused engine of one learner: where its parameters lie and its buffers.
pub(crate) struct Fused {
    actor: Mlp,
    critic: Mlp,
    /// The actor's log-std parameter `[a]` in the actor's flat buffer.
    log_std: usize,
    relu: bool,
    input_dim: usize,
    action_dim: usize,
    /// The minibatch gathered from the rollout.
    x: Vec<f32>,
    actions: Vec<f32>,
    old_log_probs: Vec<f32>,
    old_values: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    /// Per sample, kept from the forward pass for the backward pass.
    ratio: Vec<f32>,
    log_ratio: Vec<f32>,
    actor_s: NetScratch,
    critic_s: NetScratch,
    /// Acting's buffers (kept apart from the update's).
    acting_actor: NetScratch,
    acting_critic: NetScratch,
}

impl Fused {
    /// The engine for the networks whose parameters the two Adams hold.
    pub(crate) fn new(
        adam_actor: &Adam,
        adam_critic: &Adam,
        cfg: &LearnConfig,
        input_dim: usize,
        action_dim: usize,
    ) -> Result<Self, String> {
        let (log_std, len) = adam_actor
            .span("actor_log_std")
            .ok_or("the actor has no log-std parameter (the linear head is not fused)")?;
        if len != action_dim {
            return Err(format!("the log-std has {len} values, not {action_dim}"));
        }
        Ok(Self {
            actor: Mlp::find(adam_actor, "actor", cfg.layers)?,
            critic: Mlp::find(adam_critic, "critic", cfg.layers)?,
            log_std,
            relu: cfg.activation == Activation::Relu,
            input_dim,
            action_dim,
            x: Vec::new(),
            actions: Vec::new(),
            old_log_probs: Vec::new(),
            old_values: Vec::new(),
            advantages: Vec::new(),
            returns: Vec::new(),
            ratio: Vec::new(),
            log_ratio: Vec::new(),
            actor_s: NetScratch::default(),
            critic_s: NetScratch::default(),
            acting_actor: NetScratch::default(),
            acting_critic: NetScratch::default(),
        })
    }

    /// Acting's forward pass of `rows` inputs `x`: the policy's means `[rows, a]`, its
    /// log-std `[a]` and the values `[rows]`.
    pub(crate) fn act<'s>(
        &'s mut self,
        adam_actor: &'s Adam,
        adam_critic: &Adam,
        x: &[f32],
        rows: usize,
    ) -> (&'s [f32], &'s [f32], &'s [f32]) {
        let (pa, pc) = (adam_actor.host_params(), adam_critic.host_params());
        self.actor
            .forward(pa, x, rows, self.relu, &mut self.acting_actor);
        self.critic
            .forward(pc, x, rows, self.relu, &mut self.acting_critic);
        (
            &self.acting_actor.out,
            &pa[self.log_std..self.log_std + self.action_dim],
            &self.acting_critic.out,
        )
    }

    /// Gathers the samples `units` (rows `t·E + e` of the rollout) and their targets.
    fn gather(&mut self, r: &Rollout, units: &[i64], advantages: &[f32], returns: &[f32]) {
        let (d, a) = (self.input_dim, self.action_dim);
        let b = units.len();
        self.x.resize(b * d, 0.0);
        self.actions.resize(b * a, 0.0);
        for v in [
            &mut self.old_log_probs,
            &mut self.old_values,
            &mut self.advantages,
            &mut self.returns,
        ] {
            v.resize(b, 0.0);
        }
        for (i, &u) in units.iter().enumerate() {
            let u = u as usize;
            self.x[i * d..(i + 1) * d].copy_from_slice(&r.inputs[u * d..(u + 1) * d]);
            self.actions[i * a..(i + 1) * a].copy_from_slice(&r.actions[u * a..(u + 1) * a]);
            self.old_log_probs[i] = r.log_probs[u];
            self.old_values[i] = r.values[u];
            self.advantages[i] = advantages[u];
            self.returns[i] = returns[u];
        }
    }

    /// The forward pass and the losses of the minibatch `units`: its diagnostics, and
    /// the loss's gradients with respect to the actor's means (`actor_s.d_out`), the
    /// log-std (returned) and the values (`critic_s.d_out`), ready for
    /// [`Fused::backward`].
    pub(crate) fn forward(
        &mut self,
        adam_actor: &mut Adam,
        adam_critic: &mut Adam,
        r: &Rollout,
        units: &[i64],
        targets: (&[f32], &[f32]),
        cfg: &LearnConfig,
    ) -> (Diagnostics, Vec<f32>) {
        self.gather(r, units, targets.0, targets.1);
        let (b, a) = (units.len(), self.action_dim);
        let (pa, _) = adam_actor.host_slices();
        let (pc, _) = adam_critic.host_slices();
        self.actor
            .forward(pa, &self.x, b, self.relu, &mut self.actor_s);
        self.critic
            .forward(pc, &self.x, b, self.relu, &mut self.critic_s);
        if cfg.advantage_norm == AdvantageNorm::Minibatch {
            normalize_sample(&mut self.advantages);
        }
        let log_std = &pa[self.log_std..self.log_std + a];
        let (policy, d_log_std) = self.policy_loss(log_std, cfg);
        let value_loss = self.value_loss(cfg);
        let entropy: f32 = log_std.iter().map(|s| s + 0.5 + LOG_SQRT_2PI as f32).sum();
        let diag = Diagnostics {
            value_loss,
            entropy: entropy as f64,
            ..policy
        };
        (diag, d_log_std)
    }

    /// The clipped surrogate of the joint ratio over the gathered minibatch, with the
    /// entropy bonus's gradient: the policy's diagnostics (the value loss and entropy
    /// left at 0), and the gradients with respect to the means (into `actor_s.d_out`)
    /// and to the log-std (returned).
    fn policy_loss(&mut self, log_std: &[f32], cfg: &LearnConfig) -> (Diagnostics, Vec<f32>) {
        let (b, a) = (self.old_log_probs.len(), self.action_dim);
        let var: Vec<f32> = log_std.iter().map(|s| (s * 2.0).exp()).collect();
        let (lo, hi) = ((1.0 - cfg.clip) as f32, (1.0 + cfg.clip) as f32);
        let mean = &self.actor_s.out;
        self.ratio.resize(b, 0.0);
        self.log_ratio.resize(b, 0.0);
        let (mut pg_sum, mut kl_sum, mut clipped, mut ratio_sum, mut ratio_max) =
            (0.0f64, 0.0f64, 0usize, 0.0f64, f64::NEG_INFINITY);
        let mut d_log_prob = vec![0.0f32; b];
        for i in 0..b {
            let mut lp = 0.0f32;
            for k in 0..a {
                let diff = self.actions[i * a + k] - mean[i * a + k];
                lp += -(diff * diff / (var[k] * 2.0)) - log_std[k] - LOG_SQRT_2PI as f32;
            }
            let log_ratio = lp - self.old_log_probs[i];
            let ratio = log_ratio.exp();
            let (loss, d_ratio) = clipped_surrogate(self.advantages[i], ratio, (lo, hi));
            pg_sum += loss as f64;
            d_log_prob[i] = d_ratio * ratio / b as f32;
            self.ratio[i] = ratio;
            self.log_ratio[i] = log_ratio;
            kl_sum += ((ratio - 1.0) - log_ratio) as f64;
            clipped += ((ratio - 1.0).abs() as f64 > cfg.clip) as usize;
            ratio_sum += ratio as f64;
            ratio_max = ratio_max.max(ratio as f64);
        }
        // d loss / d mean and d loss / d log-std (the entropy's −coef included).
        let d_mean = &mut self.actor_s.d_out;
        d_mean.resize(b * a, 0.0);
        let mut d_log_std = vec![-cfg.entropy_coef as f32; a];
        for i in 0..b {
            for k in 0..a {
                let diff = self.actions[i * a + k] - mean[i * a + k];
                d_mean[i * a + k] = d_log_prob[i] * diff / var[k];
                d_log_std[k] += d_log_prob[i] * (diff * diff / var[k] - 1.0);
            }
        }
        let n = b as f64;
        let diag = Diagnostics {
            policy_loss: pg_sum / n,
            approx_kl: kl_sum / n,
            clip_frac: clipped as f64 / n,
            ratio_mean: ratio_sum / n,
            ratio_max,
            ..Diagnostics::default()
        };
        (diag, d_log_std)
    }

    /// ½·mean of the squared error of the values, clipped around the rollout's values:
    /// the loss, and its gradient (times `value_coef`) into `critic_s.d_out`.
    fn value_loss(&mut self, cfg: &LearnConfig) -> f64 {
        let d_value = &mut self.critic_s.d_out;
        d_value.resize(self.returns.len(), 0.0);
        let (values, old) = (&self.critic_s.out, &self.old_values);
        clipped_value_loss((values, old, &self.returns), cfg, d_value)
    }

    /// The backward pass of the last [`Fused::forward`]: every parameter's gradient into
    /// the Adams' flat gradient buffers. Returns the squared L2 norms of the actor's and
    /// the critic's gradients (for the clip).
    pub(crate) fn backward(
        &mut self,
        adam_actor: &mut Adam,
        adam_critic: &mut Adam,
        d_log_std: &[f32],
    ) -> (f64, f64) {
        let b = self.ratio.len();
        let (pa, ga) = adam_actor.host_slices();
        self.actor
            .backward(pa, &self.x, b, self.relu, &mut self.actor_s, ga);
        ga[self.log_std..self.log_std + d_log_std.len()].copy_from_slice(d_log_std);
        let actor_sq = sum_squares(ga);
        let (pc, gc) = adam_critic.host_slices();
        self.critic
            .backward(pc, &self.x, b, self.relu, &mut self.critic_s, gc);
        (actor_sq, sum_squares(gc))
    }
}

/// PPO's clipped surrogate of one ratio, max(−A·ρ, −A·clip(ρ, lo, hi)), and its
/// derivative in ρ the way PyTorch's autograd takes it: a tie of `maximum` splits the
/// gradient, `clamp` passes it within its bounds (inclusive).
fn clipped_surrogate(adv: f32, ratio: f32, (lo, hi): (f32, f32)) -> (f32, f32) {
    let unclipped = -adv * ratio;
    let clipped = -adv * ratio.clamp(lo, hi);
    let inside = (lo..=hi).contains(&ratio) as u8 as f32;
    let d_ratio = if unclipped > clipped {
        -adv
    } else if unclipped < clipped {
        -adv * inside
    } else {
        0.5 * (-adv) + 0.5 * (-adv * inside)
    };
    (unclipped.max(clipped), d_ratio)
}

/// `losses::value_loss` of `values` against `targets`, clipped around `old` values
/// (`value_clip` > 0): ½·mean of max(ℓ(v − R), ℓ(v_clipped − R)), ℓ the square or twice
/// the Huber loss (`huber_value_loss`). Returns the loss; its gradient (times
/// `value_coef`) goes into `d_value`, with PyTorch's rules at ties and bounds (and
/// `where(|e| ≤ δ)` taking the square at δ).
fn clipped_value_loss(
    (values, old, targets): (&[f32], &[f32], &[f32]),
    cfg: &LearnConfig,
    d_value: &mut [f32],
) -> f64 {
    let rows = values.len();
    let huber = cfg.huber_value_loss.then_some(cfg.huber_delta as f32);
    // ℓ(e) and dℓ/de.
    let loss = |e: f32| match huber {
        Some(delta) if e.abs() > delta => (
            (e.abs() - delta / 2.0) * delta * 2.0,
            2.0 * delta * e.signum(),
        ),
        _ => (e * e, 2.0 * e),
    };
    let c = cfg.value_clip as f32;
    let scale = (cfg.value_coef * 0.5 / rows as f64) as f32;
    let mut sum = 0.0f64;
    for i in 0..rows {
        let (v, old, target) = (values[i], old[i], targets[i]);
        let (unclipped, d_u) = loss(v - target);
        if c > 0.0 {
            let step = v - old;
            let vc = old + step.clamp(-c, c);
            let (clipped, d_c) = loss(vc - target);
            let inside = (-c..=c).contains(&step) as u8 as f32;
            let d_c = d_c * inside;
            d_value[i] = scale
                * if unclipped > clipped {
                    d_u
                } else if unclipped < clipped {
                    d_c
                } else {
                    0.5 * d_u + 0.5 * d_c
                };
            sum += unclipped.max(clipped) as f64;
        } else {
            d_value[i] = scale * d_u;
            sum += unclipped as f64;
        }
    }
    sum / rows as f64 * 0.5
}

fn sum_squares(v: &[f32]) -> f64 {
    v.iter().map(|&x| (x as f64) * (x as f64)).sum()
}

/// Mean 0 and sample std 1 (+1e-8), as `losses::normalize_advantages`.
fn normalize_sample(v: &mut [f32]) {
    let n = v.len() as f64;
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let std = var.sqrt() + 1e-8;
    for x in v {
        *x = ((*x as f64 - mean) / std) as f32;
    }
}

// Its loops index several parallel buffers at once, as the formulas read.
#[allow(clippy::needless_range_loop)]
mod recurrent;
pub(crate) use recurrent::Recurrent;

#[cfg(test)]
mod tests;
