//! The environment trait. One instance holds N agents; the world runs E of them.

use protocol::config::{Config, EnvKind, Physics};
use protocol::limits::PAYLOAD_DIM;
pub use protocol::messages::Dims;
use rand_chacha::ChaCha8Rng;

use crate::{coverage::Coverage, formation::Formation};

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

/// Builds one instance of the configured environment. Only `physics = "box2d"` can
/// fail (its Python server may not start); the message says why.
pub fn make_env(config: &Config) -> Result<Box<dyn Environment>, EnvError> {
    Ok(match (config.env, config.physics) {
        (EnvKind::Coverage, _) => Box::new(Coverage::new(config.n_agents, config.n_landmarks())),
        (EnvKind::Formation, _) => Box::new(Formation::new(config.n_agents)),
        (EnvKind::Multiwalker, Physics::Rapier) => Box::new(crate::multiwalker::Multiwalker::new(
            crate::multiwalker::MultiwalkerParams {
                forward_reward: config.forward_reward as f32,
                ..crate::multiwalker::MultiwalkerParams::paper(config.n_agents)
            },
        )),
        (EnvKind::Multiwalker, Physics::Box2d) => Box::new(
            crate::multiwalker_box2d::Box2dMultiwalker::new(
                config.n_agents,
                config.forward_reward as f32,
            )
            .map_err(|e| EnvError::Unavailable(format!("physics = \"box2d\": {e}")))?,
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::limits::{MAX_CONTROL_DIM, MAX_LANDMARKS, MAX_OBS_DIM};
    use rand::SeedableRng;

    #[test]
    fn every_instance_has_the_dimensions_dims_states_and_fills_its_observation() {
        for (env, extra) in [
            ("coverage", ""),
            ("coverage", &*format!("landmarks = {MAX_LANDMARKS}\n")),
            ("formation", ""),
            ("multiwalker", ""),
        ] {
            let toml = format!(
                "env = \"{env}\"\nn_agents = 3\nn_envs = 1\nsteps = 10\nmethod = \"priority\"\nslots = 1\n{extra}[policy]\nkind = \"random\"\n"
            );
            let config = Config::from_toml(&toml, "t", &[]).unwrap();
            let d = dims(&config);
            assert!(
                d.obs <= MAX_OBS_DIM && d.control <= MAX_CONTROL_DIM,
                "{env}: {d:?}"
            );
            let mut instance = make_env(&config).unwrap();
            assert_eq!(instance.dims(), d, "{env}");
            instance.reset(&mut ChaCha8Rng::seed_from_u64(3));
            // Every value of the observation is written (none left at the NaN put there).
            let mut obs = vec![f32::NAN; d.obs];
            instance.observe(1, &mut obs);
            assert!(obs.iter().all(|v| v.is_finite()), "{env}: {obs:?}");
        }
    }
}
