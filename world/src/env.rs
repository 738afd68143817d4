//! The environment trait. One instance holds N agents; the world runs E of them.

use protocol::config::{Config, EnvKind};
use protocol::limits::PAYLOAD_DIM;
use rand_chacha::ChaCha8Rng;

use crate::{coverage::Coverage, formation::Formation};

/// One multi-agent environment instance with a shared (team) reward.
pub trait Environment: Send {
    /// N.
    fn n_agents(&self) -> usize;
    /// Length of one agent's local observation.
    fn obs_dim(&self) -> usize;
    /// Length of one agent's control action; each value in [-1, 1].
    fn control_dim(&self) -> usize;
    /// Starts a new episode, drawing everything random from `rng`.
    fn reset(&mut self, rng: &mut ChaCha8Rng);
    /// Applies `controls` (N × control_dim, agent-major, clipped to [-1, 1] by the
    /// caller) for one step. Returns the shared control reward of the step and whether
    /// the episode reached a terminal state (time limits are the caller's).
    fn step(&mut self, controls: &[f32], rng: &mut ChaCha8Rng) -> (f32, bool);
    /// Writes agent `agent`'s local observation into `out` (`obs_dim` values).
    fn observe(&self, agent: usize, out: &mut [f32]);
    /// Agent `agent`'s broadcast payload: absolute x, y, vx, vy.
    fn payload(&self, agent: usize) -> [f32; PAYLOAD_DIM];
    /// The instance's whole state, for checkpoints.
    fn snapshot(&self) -> Vec<u8>;
    /// Restores a state taken by [`Environment::snapshot`].
    fn restore(&mut self, bytes: &[u8]) -> Result<(), String>;
    /// Facts of the episode that just ended, read before its reset (none by default).
    fn episode_facts(&self) -> EpisodeFacts {
        EpisodeFacts::default()
    }
    /// Names of the values [`Environment::trace`] gives.
    fn trace_columns(&self) -> Vec<String> {
        Vec::new()
    }
    /// Positions worth plotting beside an evaluation trace (Multiwalker: the package's
    /// and each hull's x).
    fn trace(&self) -> Vec<f32> {
        Vec::new()
    }
    /// A picture of the instance as an SVG document, for the evaluation's animation
    /// (Multiwalker; none elsewhere).
    fn frame_svg(&self, _caption: &str) -> Option<String> {
        None
    }
}

/// What an episode achieved beyond its return (Multiwalker; NaN and 0 elsewhere).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeFacts {
    /// How far the package moved from its spawn point, in metres (Box2D units).
    pub displacement: f32,
    /// Walkers fallen when it ended.
    pub fallen: u32,
}

impl Default for EpisodeFacts {
    fn default() -> Self {
        Self {
            displacement: f32::NAN,
            fallen: 0,
        }
    }
}

/// Implements `snapshot`/`restore` with postcard for a serde type.
#[macro_export]
macro_rules! postcard_state {
    () => {
        fn snapshot(&self) -> Vec<u8> {
            postcard::to_allocvec(self).expect("environment state serialises")
        }
        fn restore(&mut self, bytes: &[u8]) -> Result<(), String> {
            *self = postcard::from_bytes(bytes).map_err(|e| format!("environment state: {e}"))?;
            Ok(())
        }
    };
}

/// Builds one instance of the configured environment.
pub fn make_env(config: &Config) -> Box<dyn Environment> {
    match config.env {
        EnvKind::Coverage => Box::new(Coverage::new(config.n_agents, config.n_landmarks())),
        EnvKind::Formation => Box::new(Formation::new(config.n_agents)),
        EnvKind::Multiwalker => Box::new(crate::multiwalker::Multiwalker::new(
            crate::multiwalker::MultiwalkerParams {
                forward_reward: config.forward_reward as f32,
                ..crate::multiwalker::MultiwalkerParams::paper(config.n_agents)
            },
        )),
    }
}
