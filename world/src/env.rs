//! The environment trait. One instance holds N agents; the world runs E of them.

use protocol::config::Config;
use protocol::limits::PAYLOAD_DIM;
pub use protocol::messages::Dims;
use rand_chacha::ChaCha8Rng;

/// One multi-agent environment instance with a shared (team) reward.
pub trait Environment: Send {
    /// N.
    fn n_agents(&self) -> usize;
    /// Lengths of one agent's local observation and control action (each control value
    /// in [-1, 1]): what [`dims`] says for this instance's config.
    fn dims(&self) -> Dims;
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
    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError>;
    /// Facts of the episode that just ended, read before its reset (none by default).
    fn episode_facts(&self) -> EpisodeFacts {
        EpisodeFacts::default()
    }
    /// Names of the values [`Environment::trace`] gives.
    fn trace_columns(&self) -> Vec<String> {
        Vec::new()
    }
    /// Positions worth plotting beside an evaluation trace (Multiwalker: the package's
    /// and each hull's x; Coverage and Formation: the landmarks' x and y).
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
        fn restore(&mut self, bytes: &[u8]) -> Result<(), $crate::env::EnvError> {
            *self = postcard::from_bytes(bytes).map_err(|e| {
                $crate::env::EnvError::Undecodable(format!("environment state: {e}"))
            })?;
            Ok(())
        }
    };
}

/// The dimensions of the configured environment ([`Config::dims`]; an instance's own
/// [`Environment::dims`] are these, a test).
pub fn dims(config: &Config) -> Dims {
    config.dims()
}

/// Why an environment could not be made or restored.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The configured environment cannot run here (a Box2D interpreter that does not
    /// start or lacks PettingZoo): a configuration problem, exit 2.
    #[error("{0}")]
    Unavailable(String),
    /// A checkpoint's bytes are not a state of this environment and configuration.
    #[error("{0}")]
    Undecodable(String),
    /// The environment's server (Box2D's Python process) failed; the message says how.
    #[error("{0}")]
    Server(String),
}
