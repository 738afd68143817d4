//! Running normalisers: of the policy input, and of rewards by the running standard
//! deviation of the discounted return (as in CleanRL's `NormalizeObservation` and
//! `NormalizeReward` wrappers), plain f64 state, so checkpoints hold it exactly; and of
//! the critic's targets ([`ValueNorm`], the paper code's), a tensor on the learner's
//! device, updated inside the update without a round trip to the host.

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// Values are clipped to ±CLIP after normalisation.
pub const CLIP: f32 = 10.0;
const EPS: f64 = 1e-8;

/// Running mean and variance per dimension (parallel-variance update of Chan et al.).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
}

impl RunningMeanStd {
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
        }
    }

    /// Folds in a batch of rows (`batch.len()` a multiple of the dimension).
    pub fn update(&mut self, batch: &[f32]) {
        let dim = self.mean.len();
        let rows = batch.len() / dim;
        if rows == 0 {
            return;
        }
        for k in 0..dim {
            let column = batch.iter().skip(k).step_by(dim).map(|&x| x as f64);
            let batch_mean = column.clone().sum::<f64>() / rows as f64;
            let batch_var = column.map(|x| (x - batch_mean).powi(2)).sum::<f64>() / rows as f64;
            let delta = batch_mean - self.mean[k];
            let total = self.count + rows as f64;
            self.mean[k] += delta * rows as f64 / total;
            let m2 = self.var[k] * self.count
                + batch_var * rows as f64
                + delta * delta * self.count * rows as f64 / total;
            self.var[k] = m2 / total;
        }
        self.count += rows as f64;
    }

    /// Normalises rows in place: (x − mean) / sqrt(var + ε), clipped to ±CLIP.
    pub fn normalize(&self, rows: &mut [f32]) {
        let dim = self.mean.len();
        for row in rows.chunks_exact_mut(dim) {
            for (k, x) in row.iter_mut().enumerate() {
                let z = (*x as f64 - self.mean[k]) / (self.var[k] + EPS).sqrt();
                *x = (z as f32).clamp(-CLIP, CLIP);
            }
        }
    }
}

/// Scales rewards by the running std of each instance's discounted return.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardScaler {
    gamma: f64,
    returns: Vec<f64>,
    rms: RunningMeanStd,
}

impl RewardScaler {
    pub fn new(n_envs: usize, gamma: f64) -> Self {
        Self {
            gamma,
            returns: vec![0.0; n_envs],
            rms: RunningMeanStd::new(1),
        }
    }

    /// Scales one step's rewards (one per instance) in place; `done[e]` ends e's return.
    pub fn scale(&mut self, rewards: &mut [f32], done: &[bool]) {
        for (g, &r) in self.returns.iter_mut().zip(rewards.iter()) {
            *g = *g * self.gamma + r as f64;
        }
        let returns: Vec<f32> = self.returns.iter().map(|&g| g as f32).collect();
        self.rms.update(&returns);
        let std = (self.rms.var[0] + EPS).sqrt();
        for (r, (g, &d)) in rewards.iter_mut().zip(self.returns.iter_mut().zip(done)) {
            *r = ((*r as f64 / std) as f32).clamp(-CLIP, CLIP);
            if d {
                *g = 0.0;
            }
        }
    }
}

/// The critic's targets normalised by debiased exponential running averages of the
/// returns and of their squares (`learn.value_norm`; the paper code's `ValueNorm`:
/// β = 0.99999 per update call, the debiasing weight clamped at 1e-5 below, the
/// variance at 1e-2). The critic learns normalised returns; GAE denormalises its
/// outputs.
pub struct ValueNorm {
    /// `[3]`: running mean, running mean of squares, debiasing weight (all start at 0).
    pub stats: Tensor,
}

impl ValueNorm {
    pub const BETA: f64 = 0.99999;

    pub fn new(device: Device) -> Self {
        Self {
            stats: Tensor::zeros([3], (Kind::Float, device)),
        }
    }

    /// Folds in a batch of returns (any shape).
    pub fn update(&mut self, returns: &Tensor) {
        let batch = tch::no_grad(|| {
            Tensor::stack(
                &[
                    returns.mean(Kind::Float),
                    returns.square().mean(Kind::Float),
                    Tensor::ones([], (Kind::Float, self.stats.device())),
                ],
                0,
            )
        });
        self.fold(&batch);
    }

    /// stats ← β·stats + (1 − β)·batch, `batch` = [mean, mean square, 1].
    fn fold(&mut self, batch: &Tensor) {
        tch::no_grad(|| {
            let _ = self.stats.g_mul_scalar_(Self::BETA);
            let _ = self.stats.g_add_(&(batch * (1.0 - Self::BETA)));
        });
    }

    /// [`ValueNorm::update`] of returns on the host (the fused engine's): the batch's
    /// mean and mean square, folded in by the same tensor arithmetic.
    pub fn update_host(&mut self, returns: &[f32]) {
        let n = returns.len() as f64;
        let mean = returns.iter().map(|&r| r as f64).sum::<f64>() / n;
        let mean_sq = returns.iter().map(|&r| (r as f64).powi(2)).sum::<f64>() / n;
        let batch =
            Tensor::from_slice(&[mean as f32, mean_sq as f32, 1.0]).to_device(self.stats.device());
        self.fold(&batch);
    }

    /// [`ValueNorm::normalize`] in place on the host: `(x − mean) / √var` in f32.
    pub fn normalize_host(&self, values: &mut [f32]) {
        let (mean, std) = self.host_mean_std();
        for v in values {
            *v = (*v - mean) / std;
        }
    }

    /// Debiased mean and √variance as f32 on the host.
    fn host_mean_std(&self) -> (f32, f32) {
        let (mean, var) = tch::no_grad(|| self.mean_var());
        (
            mean.double_value(&[]) as f32,
            var.sqrt().double_value(&[]) as f32,
        )
    }

    /// Debiased mean and variance, 0-d tensors.
    fn mean_var(&self) -> (Tensor, Tensor) {
        let debias = self.stats.get(2).clamp_min(1e-5);
        let mean = self.stats.get(0) / &debias;
        let mean_sq = self.stats.get(1) / &debias;
        let var = (mean_sq - mean.square()).clamp_min(1e-2);
        (mean, var)
    }

    /// `(x − mean) / √var`.
    pub fn normalize(&self, x: &Tensor) -> Tensor {
        let (mean, var) = self.mean_var();
        (x - mean) / var.sqrt()
    }

    /// Denormalises values in place on the host: `v · √var + mean`.
    pub fn denormalize(&self, values: &mut [f32]) {
        let (mean, std) = self.host_mean_std();
        for v in values {
            *v = *v * std + mean;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_stats_match_the_batch_statistics() {
        let data: Vec<f32> = (0..1000)
            .map(|i| ((i * 37) % 101) as f32 * 0.1 - 3.0)
            .collect();
        let mut rms = RunningMeanStd::new(2);
        for chunk in data.chunks(10) {
            rms.update(chunk);
        }
        for k in 0..2 {
            let col: Vec<f64> = data.iter().skip(k).step_by(2).map(|&x| x as f64).collect();
            let mean = col.iter().sum::<f64>() / col.len() as f64;
            let var = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / col.len() as f64;
            assert!(
                (rms.mean[k] - mean).abs() < 1e-3,
                "{} {}",
                rms.mean[k],
                mean
            );
            assert!((rms.var[k] - var).abs() / var < 1e-3);
        }
        let mut x = vec![rms.mean[0] as f32, 1e9];
        rms.normalize(&mut x);
        assert!(x[0].abs() < 1e-4);
        assert_eq!(x[1], CLIP);
    }

    #[test]
    fn value_norm_debiases_and_round_trips() {
        let mut vn = ValueNorm::new(Device::Cpu);
        // Before any update the debiasing weight is clamped: mean 0, variance 1e-2.
        let mut v = vec![1.0f32, -2.0];
        vn.denormalize(&mut v);
        assert!(
            (v[0] - 0.1).abs() < 1e-6 && (v[1] + 0.2).abs() < 1e-6,
            "{v:?}"
        );
        // After one update the debiased statistics are the batch's own.
        let returns = Tensor::from_slice(&[1.0f32, 3.0, 5.0, 7.0]);
        vn.update(&returns);
        let z: Vec<f32> = Vec::try_from(vn.normalize(&returns)).unwrap();
        let std = 5.0f32.sqrt(); // population variance of 1, 3, 5, 7
        for (z, r) in z.iter().zip([1.0f32, 3.0, 5.0, 7.0]) {
            assert!((z - (r - 4.0) / std).abs() < 1e-3, "{z} for {r}");
        }
        let mut back = z.clone();
        vn.denormalize(&mut back);
        for (b, r) in back.iter().zip([1.0f32, 3.0, 5.0, 7.0]) {
            assert!((b - r).abs() < 1e-3, "{b} for {r}");
        }
    }
}
