//! Coverage Control: N agents, M landmarks uniform in [-1, 1]². Shared reward: minus the
//! mean over landmarks of the distance to the nearest agent. Local observation: own
//! velocity (2), own position (2), landmark positions relative to self (2M).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use protocol::limits::{MAX_LANDMARKS, MAX_OBS_DIM};

use crate::env::{Dims, Environment};
use crate::particle::{dist, Particles};

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Coverage {
    agents: Particles,
    landmarks: Vec<[f32; 2]>,
}

const _: () = assert!(Coverage::dims_for(MAX_LANDMARKS).obs <= MAX_OBS_DIM);

impl Coverage {
    /// With `m` landmarks ([`Dims::coverage`]).
    pub const fn dims_for(m: usize) -> Dims {
        Dims::coverage(m)
    }

    pub fn new(n_agents: usize, n_landmarks: usize) -> Self {
        Self {
            agents: Particles::new(n_agents),
            landmarks: vec![[0.0; 2]; n_landmarks],
        }
    }

    /// The shared reward of the current positions.
    pub fn reward(&self) -> f32 {
        let total: f32 = self
            .landmarks
            .iter()
            .map(|&l| {
                self.agents
                    .pos
                    .iter()
                    .map(|&p| dist(p, l))
                    .fold(f32::INFINITY, f32::min)
            })
            .sum();
        -total / self.landmarks.len() as f32
    }

    pub fn landmarks(&self) -> &[[f32; 2]] {
        &self.landmarks
    }

    pub fn agents_mut(&mut self) -> &mut Particles {
        &mut self.agents
    }
}

impl Environment for Coverage {
    fn n_agents(&self) -> usize {
        self.agents.pos.len()
    }
    fn dims(&self) -> Dims {
        Self::dims_for(self.landmarks.len())
    }
    fn reset(&mut self, rng: &mut ChaCha8Rng) {
        self.agents.scatter(rng);
        for l in self.landmarks.iter_mut() {
            *l = [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)];
        }
    }
    fn step(&mut self, controls: &[f32], _rng: &mut ChaCha8Rng) -> (f32, bool) {
        self.agents.step(controls);
        (self.reward(), false)
    }
    fn observe(&self, agent: usize, out: &mut [f32]) {
        self.agents.observe_self(agent, out);
        let p = self.agents.pos[agent];
        for (m, l) in self.landmarks.iter().enumerate() {
            out[4 + 2 * m] = l[0] - p[0];
            out[5 + 2 * m] = l[1] - p[1];
        }
    }
    fn payload(&self, agent: usize) -> [f32; 4] {
        self.agents.payload(agent)
    }
    fn trace_columns(&self) -> Vec<String> {
        (0..self.landmarks.len())
            .flat_map(|m| [format!("landmark{m}_x"), format!("landmark{m}_y")])
            .collect()
    }
    /// The landmarks (fixed within an episode), so that a trace shows what the agents
    /// were covering.
    fn trace(&self) -> Vec<f32> {
        self.landmarks.concat()
    }
    crate::postcard_state!();
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn trace_names_and_gives_each_landmark() {
        let mut c = Coverage::new(3, 2);
        c.reset(&mut ChaCha8Rng::seed_from_u64(4));
        assert_eq!(
            c.trace_columns(),
            ["landmark0_x", "landmark0_y", "landmark1_x", "landmark1_y"]
        );
        let [a, b] = [c.landmarks[0], c.landmarks[1]];
        assert_eq!(c.trace(), [a[0], a[1], b[0], b[1]]);
    }

    #[test]
    fn reward_is_minus_mean_nearest_distance() {
        let mut c = Coverage::new(2, 2);
        c.agents.pos = vec![[0.0, 0.0], [1.0, 0.0]];
        c.landmarks = vec![[0.0, 0.5], [3.0, 0.0]];
        // nearest: 0.5 and 2.0
        assert!((c.reward() + 1.25).abs() < 1e-6);
    }

    #[test]
    fn observation_layout() {
        let mut c = Coverage::new(3, 3);
        c.reset(&mut ChaCha8Rng::seed_from_u64(1));
        let mut o = vec![0.0; c.dims().obs];
        c.observe(1, &mut o);
        assert_eq!(o.len(), 10);
        assert_eq!(&o[2..4], &c.agents.pos[1]);
        assert!((o[4] - (c.landmarks[0][0] - c.agents.pos[1][0])).abs() < 1e-7);
        assert_eq!(c.payload(1)[..2], c.agents.pos[1]);
    }
}
