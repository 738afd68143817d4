//! One instance of the configured environment, of whichever kind: the one place that
//! knows every environment type.

use protocol::config::{Config, EnvKind, Physics};

use crate::coverage::Coverage;
use crate::env::{EnvError, Environment};
use crate::formation::Formation;
use crate::multiwalker::{Multiwalker, MultiwalkerParams};

/// Builds one instance of the configured environment. Only `physics = "box2d"` can
/// fail (its Python server may not start); the message says why.
pub fn make_env(config: &Config) -> Result<Box<dyn Environment>, EnvError> {
    Ok(match (config.env, config.physics) {
        (EnvKind::Coverage, _) => Box::new(Coverage::new(config.n_agents, config.n_landmarks())),
        (EnvKind::Formation, _) => Box::new(Formation::new(config.n_agents)),
        (EnvKind::Multiwalker, Physics::Rapier) => Box::new(Multiwalker::new(MultiwalkerParams {
            forward_reward: config.forward_reward as f32,
            ..MultiwalkerParams::paper(config.n_agents)
        })),
        (EnvKind::Multiwalker, Physics::RapierUncalibrated) => {
            Box::new(Multiwalker::new(MultiwalkerParams {
                forward_reward: config.forward_reward as f32,
                ..MultiwalkerParams::uncalibrated(config.n_agents)
            }))
        }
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

    /// `physics` picks the port's settings: the calibrated one starts from Box2D's
    /// settled pose (knees bent), the uncalibrated one with straight legs (knees at 0,
    /// the observation's +1).
    #[test]
    fn physics_picks_the_calibrated_or_the_uncalibrated_port() {
        for (physics, knee) in [
            ("rapier", crate::multiwalker::SETTLED.joints[1]),
            ("rapier_uncalibrated", 0.0),
        ] {
            let toml = format!(
                "env = \"multiwalker\"\nn_agents = 3\nn_envs = 1\nsteps = 10\nmethod = \"priority\"\nslots = 1\nphysics = \"{physics}\"\n[policy]\nkind = \"random\"\n"
            );
            let config = Config::from_toml(&toml, "t", &[]).unwrap();
            let mut instance = make_env(&config).unwrap();
            instance.reset(&mut ChaCha8Rng::seed_from_u64(3));
            let mut obs = vec![f32::NAN; dims(&config).obs];
            instance.observe(0, &mut obs);
            assert!(
                (obs[6] - 1.0 - knee).abs() < 1e-4,
                "{physics}: knee {}",
                obs[6] - 1.0
            );
        }
    }
}
