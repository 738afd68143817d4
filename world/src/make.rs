//! One instance of the configured environment, of whichever kind: the one place that
//! knows every environment type.

use protocol::config::{Config, EnvKind, Physics};

use crate::coverage::Coverage;
use crate::env::{EnvError, Environment};
use crate::formation::Formation;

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
    use crate::env::dims;
    use protocol::limits::{MAX_CONTROL_DIM, MAX_LANDMARKS, MAX_OBS_DIM};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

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
