//! Running normalisers: of the policy input, and of rewards by the running standard
//! deviation of the discounted return (as in CleanRL's `NormalizeObservation` and
//! `NormalizeReward` wrappers). Plain f64 state, so checkpoints hold it exactly.

use serde::{Deserialize, Serialize};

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
}
