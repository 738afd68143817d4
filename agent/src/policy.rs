//! Policies: the decision of one agent for all E instances at once. Scripted ones
//! (random, and a heuristic per particle task: baselines and test oracles) and the
//! learner, in training or evaluated, are all behind [`Policy`].

use std::path::Path;

use learner::{Learner, UpdateStats};
use protocol::config::{Config, EnvKind, Method, PolicyKind};
use protocol::runtime::{checkpoint_path, ProcessError};
use protocol::ConfigError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tracing::info;

/// Decides control and priority for a batch of E policy inputs.
pub trait Policy {
    /// For each instance e: reads `inputs[e·D..(e+1)·D]`, writes `controls[e·C..(e+1)·C]`
    /// (each in [-1, 1]) and `priorities[e]` in (0, 1).
    fn act(&mut self, inputs: &[f32], controls: &mut [f32], priorities: &mut [f32]);

    /// What followed the last action: shared reward and episode ends per instance.
    fn observe(&mut self, _rewards: &[f32], _terminated: &[bool], _truncated: &[bool]) {}

    /// Whether it learns: it then has a state to checkpoint and updates to report.
    fn learns(&self) -> bool {
        false
    }

    /// The update the last [`Policy::act`] finished, if it finished one.
    fn take_update(&mut self) -> Option<UpdateStats> {
        None
    }

    /// Saves its state with `extra` (the agent's own counters) beside it.
    fn save(&self, path: &Path, _extra: &[u8]) -> Result<(), ProcessError> {
        Err(ConfigError::Invalid(format!(
            "{}: only learned policies checkpoint",
            path.display()
        ))
        .into())
    }

    /// Restores a state written by [`Policy::save`]; returns its `extra`.
    fn load(&mut self, path: &Path) -> Result<Vec<u8>, ProcessError> {
        Err(ConfigError::Invalid(format!(
            "--resume-step ({}): only learned policies checkpoint",
            path.display()
        ))
        .into())
    }
}

/// Layout facts the scripted policies read their inputs by.
#[derive(Debug, Clone, Copy)]
pub struct Layout {
    pub env: EnvKind,
    pub n_agents: usize,
    pub obs_dim: usize,
    pub control_dim: usize,
    pub n_landmarks: usize,
}

impl Layout {
    pub fn of(config: &Config) -> Self {
        let dims = config.dims();
        Self {
            env: config.env,
            n_agents: config.n_agents,
            obs_dim: dims.obs,
            control_dim: dims.control,
            n_landmarks: config.n_landmarks(),
        }
    }

    pub fn input_dim(&self) -> usize {
        crate::input::input_dim(self.obs_dim, self.n_agents)
    }
}

/// Builds agent `agent`'s policy: a scripted one, a learner to train, or (with
/// `[evaluate]`) the trained learner of the checkpoint it names, acting on its mean.
pub fn make_policy(config: &Config, agent: usize) -> Result<Box<dyn Policy>, ProcessError> {
    let layout = Layout::of(config);
    let seed = protocol::seeds::derive(
        config.seed,
        protocol::seeds::Stream::ScriptedPolicy,
        agent as u64,
    );
    Ok(match config.policy.kind {
        PolicyKind::Random => Box::new(RandomPolicy::new(layout, seed)),
        PolicyKind::Heuristic => Box::new(Heuristic::new(layout)),
        PolicyKind::Learned => learned(config, agent)?,
    })
}

fn learned(config: &Config, agent: usize) -> Result<Box<dyn Policy>, ProcessError> {
    tch::set_num_threads(1); // N agents share the machine's cores
    let _ = learner::alloc::keep_freed_memory();
    let role = format!("agent-{agent}");
    let layout = Layout::of(config);
    let shape = learner::Shape {
        n_envs: config.n_envs,
        input_dim: layout.input_dim(),
        control_dim: layout.control_dim,
        with_priority: config.method == Method::Priority,
    };
    let mut l = Learner::new(&config.learn, shape, config.steps, config.seed, agent)
        .map_err(|err| ConfigError::Invalid(err.to_string()))?;
    match l.cpu_fallback() {
        Some(why) => tracing::warn!("{role}: learn.device = \"cuda\" runs on the CPU: {why}"),
        None => info!("{role}: networks on {:?}", l.device()),
    }
    let Some(ev) = &config.evaluate else {
        return Ok(Box::new(Training(l, None)));
    };
    // A trained agent's checkpoint that is missing is the caller's error.
    let path = checkpoint_path(&ev.run_dir, &role, ev.checkpoint);
    if !path.exists() {
        return Err(ConfigError::Invalid(format!(
            "evaluate: no checkpoint {} (evaluate.checkpoint = {})",
            path.display(),
            ev.checkpoint
        ))
        .into());
    }
    l.load(&path)
        .map_err(|err| ProcessError::undecodable(&path, err))?;
    info!("{role} evaluates {}", path.display());
    Ok(Box::new(Evaluated(l)))
}

/// A learner in training: samples its actions, updates every rollout.
struct Training(Learner, Option<UpdateStats>);

impl Policy for Training {
    fn act(&mut self, inputs: &[f32], controls: &mut [f32], priorities: &mut [f32]) {
        self.1 = self.0.act(inputs, controls, priorities);
    }

    fn observe(&mut self, rewards: &[f32], terminated: &[bool], truncated: &[bool]) {
        self.0.observe(rewards, terminated, truncated);
    }

    fn learns(&self) -> bool {
        true
    }

    fn take_update(&mut self) -> Option<UpdateStats> {
        self.1.take()
    }

    fn save(&self, path: &Path, extra: &[u8]) -> Result<(), ProcessError> {
        self.0.save(path, extra).map_err(|err| match err {
            learner::LearnError::Write(e) => e,
            err => ProcessError::write(path, std::io::Error::other(err.to_string())),
        })
    }

    fn load(&mut self, path: &Path) -> Result<Vec<u8>, ProcessError> {
        self.0
            .load(path)
            .map_err(|err| ProcessError::undecodable(path, err))
    }
}

/// A trained learner evaluated: acts on its mean action, learns nothing.
struct Evaluated(Learner);

impl Policy for Evaluated {
    fn act(&mut self, inputs: &[f32], controls: &mut [f32], priorities: &mut [f32]) {
        self.0.act_mean(inputs, controls, priorities);
    }

    fn observe(&mut self, _rewards: &[f32], terminated: &[bool], truncated: &[bool]) {
        self.0.end_eval_episodes(terminated, truncated);
    }
}

/// Uniform random control in [-1, 1]^C and priority uniform in (0, 1).
pub struct RandomPolicy {
    layout: Layout,
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    pub fn new(layout: Layout, seed: u64) -> Self {
        Self {
            layout,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Policy for RandomPolicy {
    fn act(&mut self, _inputs: &[f32], controls: &mut [f32], priorities: &mut [f32]) {
        debug_assert_eq!(controls.len(), priorities.len() * self.layout.control_dim);
        for u in controls.iter_mut() {
            *u = self.rng.random_range(-1.0..=1.0);
        }
        for p in priorities.iter_mut() {
            *p = self.rng.random_range(0.001..0.999);
        }
    }
}

/// Proportional-derivative gains of the scripted particle controller: with the particle
/// world's dynamics (v' = 0.75 v + 0.5 u) these reach a target ~1 m away in about 10
/// steps without much overshoot.
const KP: f32 = 3.0;
const KD: f32 = 1.2;
/// Speed (m/s) mapped to the highest priority: the particle world's terminal speed.
const TOP_SPEED: f32 = 2.0;

/// Scripted policy for the particle tasks.
///
/// - Coverage: greedy assignment of the landmarks to self and to the agents whose
///   positions were delivered this step (closest pairs first); head for its own landmark,
///   or for the nearest one when every landmark is taken.
/// - Formation: head for the circle of radius 0.5 about the landmark, at its own angle,
///   spread from the delivered agents' angles when all are known.
///
/// Priority: how fast the agent moves, relative to the top speed: an agent that moves
/// makes the others' picture of it stale fastest.
pub struct Heuristic {
    layout: Layout,
}

impl Heuristic {
    pub fn new(layout: Layout) -> Self {
        assert!(
            layout.env != EnvKind::Multiwalker,
            "no scripted heuristic for multiwalker"
        );
        Self { layout }
    }

    /// Target position relative to self for one instance's input.
    fn target(&self, x: &[f32]) -> [f32; 2] {
        let l = self.layout;
        let rel = &x[l.obs_dim..l.obs_dim + 4 * l.n_agents];
        let mask = &x[l.obs_dim + 4 * l.n_agents..];
        // Known agents' positions relative to self (self at the origin).
        let known = (0..l.n_agents)
            .filter(|&j| mask[j] > 0.5)
            .map(|j| [rel[4 * j], rel[4 * j + 1]]);
        match l.env {
            EnvKind::Coverage => {
                let landmarks: Vec<[f32; 2]> = (0..l.n_landmarks)
                    .map(|m| [x[4 + 2 * m], x[5 + 2 * m]])
                    .collect();
                let mut agents = vec![[0.0f32, 0.0]];
                agents.extend(known);
                let mut pairs: Vec<(f32, usize, usize)> =
                    Vec::with_capacity(agents.len() * landmarks.len());
                for (a, p) in agents.iter().enumerate() {
                    for (m, q) in landmarks.iter().enumerate() {
                        pairs.push((dist(*p, *q), a, m));
                    }
                }
                pairs.sort_by(|u, v| u.0.total_cmp(&v.0));
                let (mut agent_done, mut landmark_done) =
                    (vec![false; agents.len()], vec![false; landmarks.len()]);
                for (_, a, m) in pairs.iter().copied() {
                    if agent_done[a] || landmark_done[m] {
                        continue;
                    }
                    if a == 0 {
                        return landmarks[m];
                    }
                    agent_done[a] = true;
                    landmark_done[m] = true;
                }
                // More agents than landmarks: help at the nearest one.
                *landmarks
                    .iter()
                    .min_by(|p, q| dist(**p, [0.0; 2]).total_cmp(&dist(**q, [0.0; 2])))
                    .expect("at least one landmark")
            }
            EnvKind::Formation => {
                let centre = [x[4], x[5]];
                let angle_of = |p: [f32; 2]| (p[1] - centre[1]).atan2(p[0] - centre[0]);
                let own = angle_of([0.0, 0.0]);
                let others: Vec<f32> = known.map(angle_of).collect();
                let angle = if others.len() + 1 == l.n_agents {
                    // Everyone known: take its rank's slot from the smallest angle on.
                    let anchor = others.iter().copied().fold(own, f32::min);
                    let rank = others.iter().filter(|&&a| a < own).count();
                    anchor + std::f32::consts::TAU * rank as f32 / l.n_agents as f32
                } else {
                    own
                };
                [centre[0] + 0.5 * angle.cos(), centre[1] + 0.5 * angle.sin()]
            }
            EnvKind::Multiwalker => unreachable!(),
        }
    }
}

impl Policy for Heuristic {
    fn act(&mut self, inputs: &[f32], controls: &mut [f32], priorities: &mut [f32]) {
        let d = self.layout.input_dim();
        for (e, x) in inputs.chunks_exact(d).enumerate() {
            let target = self.target(x);
            let v = [x[0], x[1]];
            for k in 0..2 {
                controls[2 * e + k] = (KP * target[k] - KD * v[k]).clamp(-1.0, 1.0);
            }
            let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
            priorities[e] = (speed / TOP_SPEED).clamp(0.01, 0.99);
        }
    }
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::input::assemble;
    use protocol::messages::DeliveryRecord;
    use world::make_env;

    fn config(env: &str, n: usize) -> Config {
        Config::from_toml(
            &format!(
                "env = \"{env}\"\nn_agents = {n}\nsteps = 1\nmethod = \"priority\"\nslots = 1\n"
            ),
            "t",
            &[],
        )
        .unwrap()
    }

    /// Mean episode return of `policy` on fresh episodes with full (perfect, same-step)
    /// communication, no IPC: the oracle check of the scripted policies.
    fn mean_return(cfg: &Config, mut policies: Vec<Box<dyn Policy>>, episodes: u64) -> f64 {
        use rand::SeedableRng;
        let l = Layout::of(cfg);
        let n = cfg.n_agents;
        let mut total = 0.0;
        for ep in 0..episodes {
            let mut rng = ChaCha8Rng::seed_from_u64(ep);
            let mut env = make_env(cfg).unwrap();
            env.reset(&mut rng);
            for _ in 0..cfg.episode_steps() {
                let all = (1u32 << n) - 1;
                let delivered: Vec<DeliveryRecord> = (0..n)
                    .map(|j| DeliveryRecord {
                        payload: env.payload(j),
                        receivers: all & !(1 << j),
                        round: 0,
                    })
                    .collect();
                let mut controls = vec![0.0; n * 2];
                for (i, p) in policies.iter_mut().enumerate() {
                    let mut obs = vec![0.0; l.obs_dim];
                    env.observe(i, &mut obs);
                    let mut x = vec![0.0; l.input_dim()];
                    assemble(i, &obs, &env.payload(i), &delivered, &mut x);
                    let mut prio = [0.0];
                    p.act(&x, &mut controls[2 * i..2 * i + 2], &mut prio);
                    assert!(prio[0] > 0.0 && prio[0] < 1.0);
                }
                total += env.step(&controls, &mut rng).0 as f64;
            }
        }
        total / episodes as f64
    }

    #[test]
    fn heuristic_beats_random_on_both_particle_tasks() {
        for (env, n) in [("coverage", 3), ("formation", 8)] {
            let cfg = config(env, n);
            let random = mean_return(
                &cfg,
                (0..n)
                    .map(|i| {
                        Box::new(RandomPolicy::new(Layout::of(&cfg), i as u64)) as Box<dyn Policy>
                    })
                    .collect(),
                50,
            );
            let heuristic = mean_return(
                &cfg,
                (0..n)
                    .map(|_| Box::new(Heuristic::new(Layout::of(&cfg))) as Box<dyn Policy>)
                    .collect(),
                50,
            );
            assert!(
                heuristic > random + 2.0,
                "{env}: heuristic {heuristic:.2} vs random {random:.2}"
            );
        }
    }
}
