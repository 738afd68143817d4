//! The checks of a whole config: every value against the others and against
//! [`crate::limits`], before anything starts. The `[learn]` and `[network]` sections'
//! own checks are beside their schemas.

use super::{Config, ConfigError, EnvKind, Physics, PolicyKind, MAX_RESTARTS};
use crate::limits::{MAX_AGENTS, MAX_ENVS, MAX_LANDMARKS, MAX_OBS_DIM};

impl Config {
    /// Checks every value; the message names the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if let Some(ev) = &self.evaluate {
            if self.policy.kind != PolicyKind::Learned {
                return bad(
                    "[evaluate] needs policy.kind = \"learned\": it loads trained agents".into(),
                );
            }
            if ev.episodes == 0 {
                return bad("evaluate.episodes = 0: must be at least 1".into());
            }
        }
        self.check_sizes()?;
        self.check_environment()?;
        self.check_networks()?;
        self.check_timeouts()?;
        self.check_learn()?;
        if self.output.stats_every == 0 {
            return bad("output.stats_every = 0: must be at least 1".into());
        }
        self.check_deployment()
    }

    /// N, E, L, the steps and the world's threads.
    fn check_sizes(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let n = self.n_agents;
        if !(2..=MAX_AGENTS).contains(&n) {
            return bad(format!(
                "n_agents = {n}: must be in 2..={MAX_AGENTS} (the supported maximum)"
            ));
        }
        if self.world_threads > 64 {
            return bad(format!(
                "world_threads = {}: at most 64 (0 picks one per core for Multiwalker)",
                self.world_threads
            ));
        }
        if !(1..=MAX_ENVS).contains(&self.n_envs) {
            return bad(format!(
                "n_envs = {}: must be in 1..={MAX_ENVS}",
                self.n_envs
            ));
        }
        if self.slots == 0 || self.slots >= n {
            return bad(format!(
                "slots = {}: must be at least 1 and less than n_agents = {n} (with L >= N every agent always broadcasts and there is nothing to schedule)",
                self.slots
            ));
        }
        if self.steps == 0 || self.steps > u32::MAX as u64 {
            return bad(format!(
                "steps = {}: must be in 1..={}",
                self.steps,
                u32::MAX
            ));
        }
        Ok(())
    }

    /// The environment's own keys, and the policies and physics it has.
    fn check_environment(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if self.env == EnvKind::Multiwalker && self.policy.kind == PolicyKind::Heuristic {
            return bad("policy.kind = \"heuristic\" with env = \"multiwalker\": there is no scripted multiwalker heuristic; use \"random\" or \"learned\"".into());
        }
        if !(self.forward_reward.is_finite() && self.forward_reward >= 0.0) {
            return bad(format!(
                "forward_reward = {}: must be a non-negative number",
                self.forward_reward
            ));
        }
        if self.physics != Physics::Rapier && self.env != EnvKind::Multiwalker {
            return bad(format!(
                "physics = \"{}\" with env = \"{}\": only multiwalker has another physics engine",
                self.physics.name(),
                self.env.name()
            ));
        }
        if let Some(0) = self.episode_steps {
            return bad("episode_steps = 0: an episode needs at least one step".into());
        }
        if let Some(m) = self.landmarks {
            if self.env != EnvKind::Coverage {
                return bad(format!(
                    "landmarks = {m}: only the coverage environment has a landmark count"
                ));
            }
            if m == 0 || m > MAX_LANDMARKS {
                return bad(format!(
                    "landmarks = {m}: must be at least 1 and at most {MAX_LANDMARKS} (the observation holds {MAX_OBS_DIM} values)"
                ));
            }
        }
        Ok(())
    }

    fn check_timeouts(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let t = &self.timeouts;
        for (name, v) in [
            ("timeouts.startup_s", t.startup_s),
            ("timeouts.peer_silence_s", t.peer_silence_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 86_400.0) {
                return bad(format!(
                    "{name} = {v}: must be a positive number of seconds, at most a day"
                ));
            }
        }
        if !(1..=10_000).contains(&t.liveness_poll_ms) {
            return bad(format!(
                "timeouts.liveness_poll_ms = {}: must be in 1..=10000",
                t.liveness_poll_ms
            ));
        }
        Ok(())
    }

    /// How the deployment is spread and supervised: `[hosts]`, the gateway's name,
    /// supervised restarts.
    fn check_deployment(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let n = self.n_agents;
        super::hosts::validate(&self.hosts, n)?;
        if !self.hosts.is_empty() && self.supervise.restarts > 0 {
            return bad(format!(
                "supervise.restarts = {} with [hosts]: supervised restarts need every process's checkpoints in one run folder; across hosts a failure ends the deployment (set supervise.restarts = 0)",
                self.supervise.restarts
            ));
        }
        let name = &self.gateway.name;
        if !super::hosts::is_plain_name(name) {
            return bad(format!(
                "gateway.name = {name:?}: letters, digits, '-' and '_' (it is part of every Zenoh key)"
            ));
        }
        if self.supervise.restarts > MAX_RESTARTS {
            return bad(format!(
                "supervise.restarts = {}: must be at most {MAX_RESTARTS}",
                self.supervise.restarts
            ));
        }
        Ok(())
    }
}
