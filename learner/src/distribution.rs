//! The policy's distribution. Control: a diagonal Gaussian over raw actions (the world
//! clips them to [-1, 1]). Priority: a logistic-squashed Gaussian, `a_p = σ(z)`,
//! `z ~ N(μ, s²)`, so `a_p ∈ (0, 1)` with density
//! `p(a_p) = N(logit(a_p); μ, s²) / (a_p (1 − a_p))`.
//!
//! PPO's ratio uses log-densities of the stored raw sample `z`; the Jacobian term
//! `−log(a_p(1−a_p))` is the same under the old and the new policy and cancels, so the
//! learner works in z-space. [`squashed_log_prob`] gives the density of `a_p` itself.

use protocol::config::PrioritySquash;
use tch::Tensor;

/// ln √(2π).
pub const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_7;

/// Element-wise log N(x; mean, exp(log_std)²).
pub fn gaussian_log_prob(x: &Tensor, mean: &Tensor, log_std: &Tensor) -> Tensor {
    let var = (log_std * 2.0).exp();
    -((x - mean).square() / (var * 2.0)) - log_std - LOG_SQRT_2PI
}

/// Entropy of a diagonal Gaussian, summed over dimensions: of log-stds `[a]` (one
/// distribution), or of `[B, a]` (one per row), then averaged over the rows.
pub fn gaussian_entropy(log_std: &Tensor) -> Tensor {
    let per_dim = log_std + 0.5 + LOG_SQRT_2PI;
    match log_std.dim() {
        1 => per_dim.sum(tch::Kind::Float),
        _ => per_dim
            .sum_dim_intlist(-1, false, tch::Kind::Float)
            .mean(tch::Kind::Float),
    }
}

/// The priority in (0, 1) from its raw Gaussian sample.
pub fn squash(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

/// The priority a_p in [0, 1] from its raw sample (or mean) `z`, as `squash_kind` says.
/// Either way PPO's ratio is taken over `z`'s Gaussian density: the logistic's Jacobian
/// cancels in it, and the paper's clamp is a map of `z` its code left out of the
/// density.
pub fn to_priority(z: f32, squash_kind: PrioritySquash) -> f32 {
    match squash_kind {
        PrioritySquash::Logistic => squash(z),
        PrioritySquash::Clip => z.clamp(0.0, 1.0),
    }
}

/// log p(a_p) of the squashed Gaussian (scalar).
pub fn squashed_log_prob(a_p: f64, mean: f64, log_std: f64) -> f64 {
    let z = (a_p / (1.0 - a_p)).ln();
    let std = log_std.exp();
    -((z - mean) / std).powi(2) / 2.0 - log_std - LOG_SQRT_2PI - (a_p * (1.0 - a_p)).ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn squashed_density_integrates_to_one_and_matches_the_cdf() {
        for (mean, log_std) in [(0.0, 0.0), (1.5, -0.7), (-2.0, 0.4)] {
            // Midpoint rule over (0, 1).
            let n = 200_000;
            let integral: f64 = (0..n)
                .map(|i| {
                    let a = (i as f64 + 0.5) / n as f64;
                    squashed_log_prob(a, mean, log_std).exp() / n as f64
                })
                .sum();
            assert!(
                (integral - 1.0).abs() < 1e-3,
                "{mean} {log_std}: {integral}"
            );
            // Numerical derivative of the CDF P(a_p < a) = Φ((logit a − μ)/s).
            let cdf = |a: f64| {
                let z = ((a / (1.0 - a)).ln() - mean) / log_std.exp();
                0.5 * (1.0 + erf(z / std::f64::consts::SQRT_2))
            };
            for a in [0.05, 0.3, 0.5, 0.8, 0.97] {
                let h = 1e-5;
                let numeric = (cdf(a + h) - cdf(a - h)) / (2.0 * h);
                let analytic = squashed_log_prob(a, mean, log_std).exp();
                if analytic < 1e-2 {
                    continue; // far in a tail the CDF difference is all rounding
                }
                assert!(
                    (numeric - analytic).abs() / analytic < 1e-4,
                    "a = {a}: {numeric} vs {analytic}"
                );
            }
        }
    }

    #[test]
    fn gaussian_log_prob_matches_the_formula() {
        let x = Tensor::from_slice(&[0.3f32, -1.0]);
        let m = Tensor::from_slice(&[0.0f32, 0.5]);
        let s = Tensor::from_slice(&[-0.5f32, 0.2]);
        let lp: Vec<f32> = Vec::try_from(gaussian_log_prob(&x, &m, &s)).unwrap();
        for (i, (x, m, s)) in [(0.3f64, 0.0f64, -0.5f64), (-1.0, 0.5, 0.2)]
            .into_iter()
            .enumerate()
        {
            let expected = -((x - m) / s.exp()).powi(2) / 2.0 - s - LOG_SQRT_2PI;
            assert!((lp[i] as f64 - expected).abs() < 1e-5);
        }
    }

    /// Abramowitz–Stegun 7.1.26 is too coarse for a 1e-4 check: use the series/continued
    /// fraction via erfc of high precision.
    fn erf(x: f64) -> f64 {
        // Taylor series converges fast for |x| < 3; beyond, erf is 1 to double precision
        // for the values used here.
        if x.abs() > 5.0 {
            return x.signum();
        }
        let mut sum = x;
        let mut term = x;
        for n in 1..200 {
            term *= -x * x / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }
}
