//! E instances of one environment, stepped together, with auto-reset and the
//! bookkeeping of finished episodes.
//!
//! Instances are independent (each has its own state and random stream), so they can be
//! stepped on several threads with results identical to one thread. That pays for
//! Multiwalker, whose rapier2d physics is the deployment's critical path while the
//! agents wait for observations; a particle step is too short to be worth a hand-off.

use protocol::config::Config;
use protocol::seeds::{derive, Stream};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::env::{EnvError, Environment, EpisodeFacts};
use crate::make::make_env;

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
    /// What it achieved (Multiwalker: the package's displacement, walkers fallen).
    pub facts: EpisodeFacts,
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
    /// Facts of the episode each instance ended in the last step (read before reset).
    facts: Vec<EpisodeFacts>,
    step: u64,
    /// Threads stepping the instances; None steps them on the caller's thread.
    pool: Option<rayon::ThreadPool>,
}

impl VecEnv {
    /// E instances of the configured environment, each reset to its first episode.
    pub fn new(config: &Config) -> Result<Self, EnvError> {
        let e = config.n_envs;
        let threads = config.world_threads().min(e);
        let pool = (threads > 1).then(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("world-step-{i}"))
                .build()
                .expect("the world's step threads start")
        });
        // Built on the step threads: a Box2D instance waits for its Python server to
        // import PettingZoo (about a second each).
        let build = || {
            use rayon::prelude::*;
            (0..e)
                .into_par_iter()
                .map(|_| make_env(config))
                .collect::<Result<Vec<_>, _>>()
        };
        let envs = match &pool {
            Some(pool) => pool.install(build),
            None => (0..e).map(|_| make_env(config)).collect::<Result<_, _>>(),
        }?;
        let mut v = Self {
            envs,
            rngs: (0..e)
                .map(|i| {
                    ChaCha8Rng::seed_from_u64(derive(config.seed, Stream::WorldInstance, i as u64))
                })
                .collect(),
            episode_steps: config.episode_steps(),
            elapsed: vec![0; e],
            returns: vec![0.0; e],
            episodes: vec![0; e],
            results: vec![StepResult::default(); e],
            facts: vec![EpisodeFacts::default(); e],
            step: 0,
            pool,
        };
        for (env, rng) in v.envs.iter_mut().zip(v.rngs.iter_mut()) {
            env.reset(rng);
        }
        Ok(v)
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
    pub fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let state: VecEnvState = postcard::from_bytes(bytes)
            .map_err(|e| EnvError::Undecodable(format!("world state: {e}")))?;
        if state.envs.len() != self.envs.len() {
            return Err(EnvError::Undecodable(format!(
                "world state has {} instances, this run {}",
                state.envs.len(),
                self.envs.len()
            )));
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

    /// Threads that step the instances (1: the caller's own).
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, |p| p.current_num_threads())
    }

    /// Steps every instance with `controls` (E × N × control_dim). Instances whose episode
    /// ended are reset at once; their finished episodes are passed to `finished`, in
    /// instance order.
    pub fn step(&mut self, controls: &[f32], mut finished: impl FnMut(EpisodeRecord)) {
        use rayon::prelude::*;
        self.step += 1;
        let per_env = controls.len() / self.envs.len();
        let episode_steps = self.episode_steps;
        // Physics and resets, per instance: touches only that instance's own state.
        let step_one = |e: usize,
                        env: &mut Box<dyn Environment>,
                        rng: &mut ChaCha8Rng,
                        elapsed: u32,
                        facts: &mut EpisodeFacts| {
            let (reward, terminated) = env.step(&controls[e * per_env..(e + 1) * per_env], rng);
            let truncated = !terminated && elapsed + 1 >= episode_steps;
            if terminated || truncated {
                *facts = env.episode_facts();
                env.reset(rng);
            }
            StepResult {
                reward,
                terminated,
                truncated,
            }
        };
        let (envs, rngs, results, facts, elapsed) = (
            &mut self.envs,
            &mut self.rngs,
            &mut self.results,
            &mut self.facts,
            &self.elapsed,
        );
        match &self.pool {
            None => {
                let all = envs
                    .iter_mut()
                    .zip(rngs.iter_mut())
                    .zip(results.iter_mut())
                    .zip(facts.iter_mut());
                for (e, (((env, rng), result), facts)) in all.enumerate() {
                    *result = step_one(e, env, rng, elapsed[e], facts);
                }
            }
            Some(pool) => pool.install(|| {
                let all = envs
                    .par_iter_mut()
                    .zip(rngs.par_iter_mut())
                    .zip(results.par_iter_mut())
                    .zip(facts.par_iter_mut());
                all.enumerate()
                    .for_each(|(e, (((env, rng), result), facts))| {
                        *result = step_one(e, env, rng, elapsed[e], facts);
                    })
            }),
        }
        // Episode bookkeeping, in instance order.
        for e in 0..self.envs.len() {
            let StepResult {
                reward,
                terminated,
                truncated,
            } = self.results[e];
            self.elapsed[e] += 1;
            self.returns[e] += reward as f64;
            if terminated || truncated {
                finished(EpisodeRecord {
                    env: e,
                    episode: self.episodes[e],
                    end_step: self.step,
                    length: self.elapsed[e],
                    episode_return: self.returns[e],
                    terminated,
                    facts: self.facts[e],
                });
                self.episodes[e] += 1;
                self.elapsed[e] = 0;
                self.returns[e] = 0.0;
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
        let mut v = VecEnv::new(&config()).unwrap();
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
        let mut a = VecEnv::new(&config()).unwrap();
        let step = |v: &mut VecEnv, t: usize| v.step(&[(t as f32 * 0.3).cos(); 12], |_| {});
        for t in 0..37 {
            step(&mut a, t);
        }
        let snap = a.snapshot();
        let mut b = VecEnv::new(&Config {
            seed: 99,
            ..config()
        })
        .unwrap();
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
            let mut v = VecEnv::new(&config()).unwrap();
            let mut obs = vec![0.0; 10];
            for t in 0..30 {
                v.step(&[(t as f32 * 0.1).sin(); 12], |_| {});
            }
            v.instance(1).observe(2, &mut obs);
            obs
        };
        assert_eq!(run(), run());
    }

    /// Every instance of every master seed starts from its own state: with `seed ^ C ^ i`
    /// master seeds 0 and 1 had the same 14 instances in another order, which this
    /// catches (it compares every instance with every other, across seeds too).
    #[test]
    fn master_seeds_give_distinct_instances() {
        let mut firsts: Vec<(u64, usize, Vec<u32>)> = Vec::new();
        for seed in 0..8u64 {
            let cfg = Config {
                seed,
                n_envs: 14,
                ..config()
            };
            let v = VecEnv::new(&cfg).unwrap();
            for e in 0..14 {
                let mut obs = vec![0.0f32; 10];
                v.instance(e).observe(0, &mut obs);
                let bits: Vec<u32> = obs.iter().map(|x| x.to_bits()).collect();
                if let Some((s, i, _)) = firsts.iter().find(|(_, _, b)| *b == bits) {
                    panic!("seed {seed} instance {e} starts as seed {s} instance {i}");
                }
                firsts.push((seed, e, bits));
            }
        }
    }

    /// Multiwalker on 3 threads gives exactly the one-thread run: same step results,
    /// same finished episodes in the same order, same observations.
    #[test]
    fn threads_do_not_change_the_rollout() {
        let run = |threads: usize| {
            let cfg = Config::from_toml(
                &format!(
                    "env = \"multiwalker\"\nn_agents = 3\nn_envs = 5\nsteps = 100\n\
                     method = \"priority\"\nslots = 1\nworld_threads = {threads}\n\
                     [policy]\nkind = \"random\"\n"
                ),
                "t",
                &[],
            )
            .unwrap();
            let mut v = VecEnv::new(&cfg).unwrap();
            assert_eq!(v.threads(), threads);
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let (mut results, mut ended, mut obs) = (Vec::new(), Vec::new(), vec![0.0; 17]);
            for _ in 0..150 {
                let controls: Vec<f32> = (0..5 * 3 * 4)
                    .map(|_| rand::Rng::random_range(&mut rng, -1.0..1.0))
                    .collect();
                v.step(&controls, |r| ended.push(r));
                results.extend_from_slice(v.results());
                v.instance(4).observe(1, &mut obs);
                results.push(StepResult {
                    reward: obs.iter().sum(),
                    ..Default::default()
                });
            }
            assert!(!ended.is_empty(), "random walkers fall within 150 steps");
            (results, ended)
        };
        assert_eq!(run(1), run(3));
    }
}
