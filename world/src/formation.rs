//! Formation Control: N agents, one landmark uniform in [-0.25, 0.25]². Targets: N points
//! on the circle of radius 0.5 about the landmark, 2π/N apart, anchored at the angle of
//! the agent with the smallest angle about the landmark. Shared reward: minus the mean
//! distance under the optimal one-to-one assignment of agents to targets (Hungarian
//! algorithm). Local observation: own velocity, own position, landmark relative to self.

use std::f32::consts::PI;

use pathfinding::kuhn_munkres::kuhn_munkres_min;
use pathfinding::matrix::Matrix;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::env::{Dims, Environment};
use crate::particle::{dist, Particles};

/// Radius of the formation circle, metres.
pub const RADIUS: f32 = 0.5;
/// Distances are scaled to integers for the exact assignment solver (µm resolution).
const ASSIGNMENT_SCALE: f32 = 1e6;

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Formation {
    agents: Particles,
    landmark: [f32; 2],
}

impl Formation {
    /// [`Dims::FORMATION`].
    pub const DIMS: Dims = Dims::FORMATION;

    pub fn new(n_agents: usize) -> Self {
        Self {
            agents: Particles::new(n_agents),
            landmark: [0.0; 2],
        }
    }

    /// Target points for the current positions.
    pub fn targets(&self) -> Vec<[f32; 2]> {
        let [lx, ly] = self.landmark;
        let anchor = self
            .agents
            .pos
            .iter()
            .map(|p| (p[1] - ly).atan2(p[0] - lx))
            .fold(f32::INFINITY, f32::min);
        let n = self.agents.pos.len();
        (0..n)
            .map(|k| {
                let a = anchor + 2.0 * PI * k as f32 / n as f32;
                [lx + RADIUS * a.cos(), ly + RADIUS * a.sin()]
            })
            .collect()
    }

    /// The shared reward: minus the mean distance of the optimal assignment.
    pub fn reward(&self) -> f32 {
        let targets = self.targets();
        let n = targets.len();
        let mut cost = Vec::with_capacity(n * n);
        for &p in &self.agents.pos {
            for &t in &targets {
                cost.push((dist(p, t) * ASSIGNMENT_SCALE).round() as i64);
            }
        }
        let weights = Matrix::from_vec(n, n, cost).expect("n × n costs");
        let (_, assignment) = kuhn_munkres_min(&weights);
        let total: f32 = assignment
            .iter()
            .enumerate()
            .map(|(i, &k)| dist(self.agents.pos[i], targets[k]))
            .sum();
        -total / n as f32
    }

    pub fn landmark(&self) -> [f32; 2] {
        self.landmark
    }
}

impl Environment for Formation {
    fn n_agents(&self) -> usize {
        self.agents.pos.len()
    }
    fn dims(&self) -> Dims {
        Self::DIMS
    }
    fn reset(&mut self, rng: &mut ChaCha8Rng) {
        self.agents.scatter(rng);
        self.landmark = [
            rng.random_range(-0.25..=0.25),
            rng.random_range(-0.25..=0.25),
        ];
    }
    fn step(&mut self, controls: &[f32], _rng: &mut ChaCha8Rng) -> (f32, bool) {
        self.agents.step(controls);
        (self.reward(), false)
    }
    fn observe(&self, agent: usize, out: &mut [f32]) {
        self.agents.observe_self(agent, out);
        let p = self.agents.pos[agent];
        out[4] = self.landmark[0] - p[0];
        out[5] = self.landmark[1] - p[1];
    }
    fn payload(&self, agent: usize) -> [f32; 4] {
        self.agents.payload(agent)
    }
    fn trace_columns(&self) -> Vec<String> {
        vec!["landmark_x".to_string(), "landmark_y".to_string()]
    }
    /// The landmark the circle is about (fixed within an episode).
    fn trace(&self) -> Vec<f32> {
        self.landmark.to_vec()
    }
    crate::postcard_state!();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trace_gives_the_landmark() {
        let mut f = Formation::new(4);
        f.landmark = [0.1, -0.2];
        assert_eq!(f.trace_columns(), ["landmark_x", "landmark_y"]);
        assert_eq!(f.trace(), [0.1, -0.2]);
    }

    #[test]
    fn perfect_formation_scores_zero_whatever_the_agent_order() {
        let n = 8;
        let mut f = Formation::new(n);
        f.landmark = [0.1, -0.2];
        // Agents on the circle, listed in a scrambled order.
        let order = [3, 7, 0, 5, 1, 6, 2, 4];
        for (i, &k) in order.iter().enumerate() {
            let a = -PI + 0.3 + 2.0 * PI * k as f32 / n as f32;
            f.agents.pos[i] = [0.1 + RADIUS * a.cos(), -0.2 + RADIUS * a.sin()];
        }
        assert!(f.reward().abs() < 1e-5, "{}", f.reward());
    }

    #[test]
    fn assignment_is_optimal_not_greedy() {
        // Two agents, targets at angle anchor and anchor + π. Shift both agents: the
        // optimal matching is the crossed one only if cheaper; check against brute force.
        let mut f = Formation::new(2);
        f.landmark = [0.0, 0.0];
        f.agents.pos = vec![[0.6, 0.1], [-0.2, 0.3]];
        let t = f.targets();
        let straight = dist(f.agents.pos[0], t[0]) + dist(f.agents.pos[1], t[1]);
        let crossed = dist(f.agents.pos[0], t[1]) + dist(f.agents.pos[1], t[0]);
        assert!((f.reward() + straight.min(crossed) / 2.0).abs() < 1e-5);
    }
}
