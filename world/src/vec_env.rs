//! E instances of one environment, stepped together, with auto-reset and the
//! bookkeeping of finished episodes.

use protocol::config::Config;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::env::{make_env, Environment};

/// One finished episode of one instance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRecord {
    pub env: usize,
    /// Index of the episode within its instance, from 0.
    pub episode: u64,
    /// The deployment step at which the episode ended.
    pub end_step: u64,
    pub length: u32,
    /// Sum of the shared control reward over the episode.
    pub episode_return: f64,
    /// True when it ended by a terminal event, false by its time limit.
    pub terminated: bool,
}

/// What one step did to one instance.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepResult {
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct VecEnvState {
    envs: Vec<Vec<u8>>,
    rngs: Vec<ChaCha8Rng>,
    elapsed: Vec<u32>,
    returns: Vec<f64>,
    episodes: Vec<u64>,
    results: Vec<StepResult>,
    step: u64,
}

/// E instances; instance `e` draws from its own seeded stream, so runs replay.
pub struct VecEnv {
    envs: Vec<Box<dyn Environment>>,
    rngs: Vec<ChaCha8Rng>,
    episode_steps: u32,
    elapsed: Vec<u32>,
    returns: Vec<f64>,
    episodes: Vec<u64>,
    results: Vec<StepResult>,
    step: u64,
}

impl VecEnv {
    pub fn new(config: &Config) -> Self {
        let e = config.n_envs;
        let mut v = Self {
            envs: (0..e).map(|_| make_env(config)).collect(),
            rngs: (0..e)
                .map(|i| ChaCha8Rng::seed_from_u64(config.seed ^ 0x5752_4c44_0000_0000 ^ i as u64))
                .collect(),
            episode_steps: config.episode_steps(),
            elapsed: vec![0; e],
            returns: vec![0.0; e],
            episodes: vec![0; e],
            results: vec![StepResult::default(); e],
            step: 0,
        };
        for (env, rng) in v.envs.iter_mut().zip(v.rngs.iter_mut()) {
            env.reset(rng);
        }
        v
    }

    /// The whole state, for checkpoints: instances, random streams, episode counters.
    pub fn snapshot(&self) -> Vec<u8> {
        let state = VecEnvState {
            envs: self.envs.iter().map(|e| e.snapshot()).collect(),
            rngs: self.rngs.clone(),
            elapsed: self.elapsed.clone(),
            returns: self.returns.clone(),
            episodes: self.episodes.clone(),
            results: self.results.clone(),
            step: self.step,
        };
        postcard::to_allocvec(&state).expect("state serialises")
    }

    /// Restores a state taken by [`VecEnv::snapshot`] of the same configuration.
    pub fn restore(&mut self, bytes: &[u8]) -> Result<(), String> {
        let state: VecEnvState =
            postcard::from_bytes(bytes).map_err(|e| format!("world state: {e}"))?;
        if state.envs.len() != self.envs.len() {
            return Err(format!(
                "world state has {} instances, this run {}",
                state.envs.len(),
                self.envs.len()
            ));
        }
        for (env, bytes) in self.envs.iter_mut().zip(&state.envs) {
            env.restore(bytes)?;
        }
        self.rngs = state.rngs;
        self.elapsed = state.elapsed;
        self.returns = state.returns;
        self.episodes = state.episodes;
        self.results = state.results;
        self.step = state.step;
        Ok(())
    }

    pub fn n_envs(&self) -> usize {
        self.envs.len()
    }

    pub fn instance(&self, env: usize) -> &dyn Environment {
        self.envs[env].as_ref()
    }

    /// What the last step did to each instance (all zero before the first step).
    pub fn results(&self) -> &[StepResult] {
        &self.results
    }

    /// Steps every instance with `controls` (E × N × control_dim). Instances whose episode
    /// ended are reset at once; their finished episodes are passed to `finished`.
    pub fn step(&mut self, controls: &[f32], mut finished: impl FnMut(EpisodeRecord)) {
        self.step += 1;
        let per_env = controls.len() / self.envs.len();
        for (e, env) in self.envs.iter_mut().enumerate() {
            let (reward, terminated) =
                env.step(&controls[e * per_env..(e + 1) * per_env], &mut self.rngs[e]);
            self.elapsed[e] += 1;
            self.returns[e] += reward as f64;
            let truncated = !terminated && self.elapsed[e] >= self.episode_steps;
            self.results[e] = StepResult {
                reward,
                terminated,
                truncated,
            };
            if terminated || truncated {
                finished(EpisodeRecord {
                    env: e,
                    episode: self.episodes[e],
                    end_step: self.step,
                    length: self.elapsed[e],
                    episode_return: self.returns[e],
                    terminated,
                });
                self.episodes[e] += 1;
                self.elapsed[e] = 0;
                self.returns[e] = 0.0;
                env.reset(&mut self.rngs[e]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> Config {
        Config::from_toml(
            "env = \"coverage\"\nn_agents = 3\nn_envs = 2\nsteps = 100\nmethod = \"priority\"\nslots = 1\n",
            "t",
            &[],
        )
        .unwrap()
    }

    #[test]
    fn episodes_truncate_at_their_length_and_reset() {
        let mut v = VecEnv::new(&config());
        let controls = vec![0.3; 2 * 3 * 2];
        let mut ended = Vec::new();
        for _ in 0..60 {
            v.step(&controls, |r| ended.push(r));
        }
        assert_eq!(ended.len(), 4, "two instances, 25-step episodes, 60 steps");
        assert!(ended.iter().all(|r| r.length == 25 && !r.terminated));
        assert_eq!(ended[2].end_step, 50);
    }

    #[test]
    fn snapshot_restore_continues_identically() {
        let mut a = VecEnv::new(&config());
        let step = |v: &mut VecEnv, t: usize| v.step(&[(t as f32 * 0.3).cos(); 12], |_| {});
        for t in 0..37 {
            step(&mut a, t);
        }
        let snap = a.snapshot();
        let mut b = VecEnv::new(&Config {
            seed: 99,
            ..config()
        });
        b.restore(&snap).unwrap();
        let (mut oa, mut ob) = (vec![0.0; 10], vec![0.0; 10]);
        for t in 37..80 {
            step(&mut a, t);
            step(&mut b, t);
            a.instance(1).observe(0, &mut oa);
            b.instance(1).observe(0, &mut ob);
            assert_eq!(oa, ob, "step {t}");
            assert_eq!(a.results(), b.results());
        }
    }

    #[test]
    fn same_seed_same_rollout() {
        let run = || {
            let mut v = VecEnv::new(&config());
            let mut obs = vec![0.0; 10];
            for t in 0..30 {
                v.step(&[(t as f32 * 0.1).sin(); 12], |_| {});
            }
            v.instance(1).observe(2, &mut obs);
            obs
        };
        assert_eq!(run(), run());
    }
}
