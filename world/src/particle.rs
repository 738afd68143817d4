//! The particle world of the paper's particle tasks: one double integrator per agent.
//!
//! Per step of `DT_S`: `v ← v·(1 − DAMPING) + (FORCE_GAIN·u / MASS)·DT_S`, then
//! `x ← x + v·DT_S` (the standard MPE integrator; the paper's public code adds `v·dt`
//! twice per step, see the README). No collisions.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Step length, seconds.
pub const DT_S: f32 = 0.1;
/// Fraction of velocity lost per step.
pub const DAMPING: f32 = 0.25;
/// Agent mass.
pub const MASS: f32 = 1.0;
/// Force per unit of control.
pub const FORCE_GAIN: f32 = 5.0;
/// Agent radius, metres (informational: no collisions are simulated).
pub const AGENT_RADIUS: f32 = 0.03;

/// Positions and velocities of N point agents.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Particles {
    pub pos: Vec<[f32; 2]>,
    pub vel: Vec<[f32; 2]>,
}

impl Particles {
    pub fn new(n: usize) -> Self {
        Self {
            pos: vec![[0.0; 2]; n],
            vel: vec![[0.0; 2]; n],
        }
    }

    /// Agents uniform in [-1, 1]², at rest.
    pub fn scatter(&mut self, rng: &mut ChaCha8Rng) {
        for (p, v) in self.pos.iter_mut().zip(self.vel.iter_mut()) {
            *p = [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)];
            *v = [0.0; 2];
        }
    }

    /// One integration step with controls `u` (N × 2, each in [-1, 1]).
    pub fn step(&mut self, u: &[f32]) {
        for (i, (p, v)) in self.pos.iter_mut().zip(self.vel.iter_mut()).enumerate() {
            for k in 0..2 {
                let force = FORCE_GAIN * u[2 * i + k].clamp(-1.0, 1.0);
                v[k] = v[k] * (1.0 - DAMPING) + force / MASS * DT_S;
                p[k] += v[k] * DT_S;
            }
        }
    }

    /// The particle tasks' observation prefix: own velocity, own position.
    pub fn observe_self(&self, agent: usize, out: &mut [f32]) {
        out[0] = self.vel[agent][0];
        out[1] = self.vel[agent][1];
        out[2] = self.pos[agent][0];
        out[3] = self.pos[agent][1];
    }

    pub fn payload(&self, agent: usize) -> [f32; 4] {
        let (p, v) = (self.pos[agent], self.vel[agent]);
        [p[0], p[1], v[0], v[1]]
    }
}

/// Euclidean distance.
pub fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_control_reaches_terminal_speed() {
        let mut p = Particles::new(1);
        for _ in 0..200 {
            p.step(&[1.0, 0.0]);
        }
        // v* = FORCE_GAIN·DT_S / (MASS·DAMPING) = 2.
        assert!((p.vel[0][0] - 2.0).abs() < 1e-4, "{:?}", p.vel[0]);
        assert_eq!(p.vel[0][1], 0.0);
    }

    #[test]
    fn one_step_matches_hand_computation() {
        let mut p = Particles::new(1);
        p.vel[0] = [1.0, -1.0];
        p.step(&[0.5, 3.0]); // the second control is clipped to 1
        let v = [0.75 + 0.25, -0.75 + 0.5];
        assert!((p.vel[0][0] - v[0]).abs() < 1e-6 && (p.vel[0][1] - v[1]).abs() < 1e-6);
        assert!((p.pos[0][0] - 0.1 * v[0]).abs() < 1e-6 && (p.pos[0][1] - 0.1 * v[1]).abs() < 1e-6);
    }
}
