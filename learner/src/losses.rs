//! The losses of the PPO update and the advantage and gradient arithmetic around them,
//! as plain functions of tensors (each tested on its own).

use tch::{Kind, Tensor};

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
    clip_factor(total, max_norm)
}

/// The factor that brings a gradient of L2 norm `total` down to `max_norm`.
pub fn clip_factor(total: f64, max_norm: f64) -> f64 {
    if total > max_norm {
        max_norm / (total + 1e-6)
    } else {
        1.0
    }
}
