//! The world process: [`WorldStep`] is its work per step with no IPC (what `pdc-bench`
//! drives in one process), [`World`] the process around it: its ports, checkpoints and
//! output files, and the step loop.
//!
//! Per step t (see `protocol::messages` for the whole round):
//! publish Obs(t) → wait for every agent's Action(t) → step the physics → t + 1.
//! At t = steps the agents' samples are acknowledgements and nothing is stepped.

use std::cell::Cell;
use std::time::{Duration, Instant};

use protocol::messages::{ActionRecord, ObsRecord};
use protocol::peers::Role;
use protocol::ports::WorldPorts;
use protocol::runtime::{
    atomic_write, read_checkpoint, write_checkpoint, write_toml, ProcessError, RunDir,
};
use protocol::tables::CsvWriter;
use serde::Serialize;
use tracing::info;

use crate::env::{Dims, EnvError};
use crate::{EpisodeRecord, VecEnv};

/// Evaluation: instance 0's traced episode is drawn every this many steps
/// (`frames/frame-STEP.svg`, for the animation `pdc-plots animation` makes).
const FRAME_EVERY: u64 = 2;

/// The header of `episodes.csv`, a row per finished episode.
pub const EPISODES_HEADER: [&str; 8] = [
    "env",
    "episode",
    "end_step",
    "length",
    "return",
    "terminated",
    "displacement",
    "fallen",
];

/// The world's work per step: E instances, and the controls the agents sent.
pub struct WorldStep {
    pub envs: VecEnv,
    n_agents: usize,
    dims: Dims,
    /// E × N × C, instance-major, then agent.
    controls: Vec<f32>,
}

impl WorldStep {
    /// Fails only where an instance cannot be built (a Box2D server that does not start).
    pub fn new(config: &protocol::Config) -> Result<Self, EnvError> {
        let dims = crate::env::dims(config);
        let (n, e, c) = (config.n_agents, config.n_envs, dims.control);
        Ok(Self {
            envs: VecEnv::new(config)?,
            n_agents: n,
            dims,
            controls: vec![0.0; e * n * c],
        })
    }

    /// The environment's dimensions (what every observation sample states).
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Writes Obs(t) (`[E·N]`, instance-major): each agent's local observation, its own
    /// payload, the shared reward of the step that led here and the episode ends.
    pub fn observe(&self, records: &mut [ObsRecord]) {
        let n = self.n_agents;
        for (env, result) in self.envs.results().iter().enumerate() {
            let instance = self.envs.instance(env);
            for agent in 0..n {
                let r = &mut records[env * n + agent];
                instance.observe(agent, &mut r.obs[..self.dims.obs]);
                r.payload = instance.payload(agent);
                r.reward = result.reward;
                r.terminated = result.terminated as u8;
                r.truncated = result.truncated as u8;
            }
        }
    }

    /// Takes agent `agent`'s controls (one record per instance, already checked finite
    /// on receipt), clamped to [-1, 1].
    pub fn take_controls(&mut self, agent: usize, records: &[ActionRecord]) {
        let (n, c) = (self.n_agents, self.dims.control);
        for (env, r) in records.iter().enumerate() {
            let dst = &mut self.controls[(env * n + agent) * c..(env * n + agent + 1) * c];
            for (d, &u) in dst.iter_mut().zip(&r.control[..c]) {
                *d = u.clamp(-1.0, 1.0);
            }
        }
    }

    /// Steps every instance with the controls taken; `finished` gets each episode that
    /// ended (instances reset themselves).
    pub fn step(&mut self, finished: impl FnMut(EpisodeRecord)) {
        self.envs.step(&self.controls, finished);
    }
}

/// What the world checkpoints: its instances and its episode totals.
#[derive(serde::Serialize, serde::Deserialize)]
struct Checkpoint {
    envs: Vec<u8>,
    n_episodes: u64,
    return_sum: f64,
}

/// Timing of the run, written to `world_summary.toml`.
#[derive(serde::Serialize)]
pub struct Summary {
    pub steps: u64,
    pub n_envs: usize,
    pub n_agents: usize,
    pub episodes: u64,
    pub mean_episode_return: f64,
    pub wall_s: f64,
    pub steps_per_s: f64,
    pub env_steps_per_s: f64,
    pub physics_s: f64,
    pub waiting_for_agents_s: f64,
}

/// The world process of the deployment in a run folder.
pub struct World {
    run: RunDir,
    ports: WorldPorts,
    work: WorldStep,
    first_step: u64,
    resumed: bool,
    n_episodes: u64,
    return_sum: f64,
    episodes: CsvWriter,
    /// Evaluation: instance 0's positions per step of its first episode.
    trace: Option<CsvWriter>,
}

impl World {
    /// Joins the deployment of `run` (from its checkpoint at `resume_step`, if given).
    pub fn open(run: RunDir, resume_step: Option<u64>) -> Result<Self, ProcessError> {
        let cfg = &run.config;
        let mut work = WorldStep::new(cfg).map_err(|e| {
            ProcessError::Config(protocol::config::ConfigError::Invalid(e.to_string()))
        })?;
        let (mut n_episodes, mut return_sum) = (0, 0.0);
        let first_step = resume_step.unwrap_or(0);
        if let Some(step) = resume_step {
            let ckpt: Checkpoint = read_checkpoint(&run.path, "world", step)?;
            let path = protocol::runtime::checkpoint_path(&run.path, "world", step);
            work.envs
                .restore(&ckpt.envs)
                .map_err(|e| ProcessError::undecodable(&path, e))?;
            (n_episodes, return_sum) = (ckpt.n_episodes, ckpt.return_sum);
            info!(step, "world resumed from its checkpoint");
        }
        let episodes = CsvWriter::resume(
            run.file("episodes.csv"),
            &EPISODES_HEADER,
            "end_step",
            |end| end <= first_step,
        )?;
        let trace = match cfg.evaluate {
            Some(_) => {
                let mut header = vec!["step".to_string()];
                header.extend(work.envs.instance(0).trace_columns());
                Some(CsvWriter::create(run.file("trace-world.csv"), &header)?)
            }
            None => None,
        };
        // Local files first, so that a run folder that cannot be written stops this
        // process before it joins the deployment.
        let ports = WorldPorts::open(&run, work.dims())?;
        let cfg = &run.config;
        info!(
            env = cfg.env.name(),
            n = cfg.n_agents,
            e = cfg.n_envs,
            steps = cfg.steps,
            "world running"
        );
        Ok(Self {
            run,
            ports,
            work,
            first_step,
            resumed: resume_step.is_some(),
            n_episodes,
            return_sum,
            episodes,
            trace,
        })
    }

    /// Runs every step to the end of the run and writes the summary.
    pub fn run(mut self) -> Result<Summary, ProcessError> {
        let steps = self.run.config.steps;
        let n = self.run.config.n_agents;
        let all_agents = (1u32 << n) - 1;
        let started = Instant::now();
        let (mut physics, mut waiting) = (Duration::ZERO, Duration::ZERO);
        let mut tracing_episode = true;
        for t in self.first_step..=steps {
            let last = t == steps;
            if self.run.config.checkpoint_at(t) && !(self.resumed && t == self.first_step) {
                self.checkpoint(t)?;
            }
            if self.trace.is_some() {
                let r = self.work.envs.results()[0];
                tracing_episode &= !(t > 0 && (r.terminated || r.truncated));
                if tracing_episode && !last {
                    self.trace_step(t)?;
                }
            }
            let work = &mut self.work;
            self.ports.publish_observations(t, |records| {
                work.observe(records);
                Ok(())
            })?;

            // Action(t) of every agent (at t = steps: their acknowledgements).
            let got = Cell::new(0u32);
            let wait_start = Instant::now();
            let ports = &self.ports;
            ports.link.waiter.wait_until(
                "world waiting for actions",
                t,
                || {
                    while let Some(s) = ports.receive_action(t)? {
                        let agent = s.user_header().agent as usize;
                        if !last {
                            work.take_controls(agent, s.payload());
                        }
                        got.set(got.get() | 1 << agent);
                    }
                    Ok(got.get() == all_agents)
                },
                || missing(got.get(), n),
                last,
            )?;
            waiting += wait_start.elapsed();
            if last {
                break;
            }
            let physics_start = Instant::now();
            let (episodes, n_episodes, return_sum) = (
                &mut self.episodes,
                &mut self.n_episodes,
                &mut self.return_sum,
            );
            work.step(|ep| {
                *n_episodes += 1;
                *return_sum += ep.episode_return;
                // A failed write is reported at finish(); the row is kept in the buffer.
                let _ = episodes.write(&EpisodeRow::of(&ep));
            });
            physics += physics_start.elapsed();
        }
        self.episodes.finish()?;
        if let Some(w) = self.trace {
            w.finish()?;
        }
        let wall = started.elapsed().as_secs_f64();
        let done = steps - self.first_step;
        let e = self.run.config.n_envs;
        let summary = Summary {
            steps,
            n_envs: e,
            n_agents: n,
            episodes: self.n_episodes,
            mean_episode_return: if self.n_episodes > 0 {
                self.return_sum / self.n_episodes as f64
            } else {
                0.0
            },
            wall_s: wall,
            steps_per_s: done as f64 / wall,
            env_steps_per_s: (done * e as u64) as f64 / wall,
            physics_s: physics.as_secs_f64(),
            waiting_for_agents_s: waiting.as_secs_f64(),
        };
        write_toml(&self.run.file("world_summary.toml"), &summary)?;
        info!(
            steps,
            wall_s = format!("{wall:.3}"),
            steps_per_s = format!("{:.1}", summary.steps_per_s),
            episodes = summary.episodes,
            mean_return = format!("{:.3}", summary.mean_episode_return),
            "world done"
        );
        Ok(summary)
    }

    fn checkpoint(&mut self, t: u64) -> Result<(), ProcessError> {
        self.episodes.flush()?;
        let ckpt = Checkpoint {
            envs: self.work.envs.snapshot(),
            n_episodes: self.n_episodes,
            return_sum: self.return_sum,
        };
        write_checkpoint(&self.run.path, "world", t, &ckpt)
    }

    /// Evaluation: instance 0's trace row at step `t`, and its picture every
    /// [`FRAME_EVERY`] steps.
    fn trace_step(&mut self, t: u64) -> Result<(), ProcessError> {
        let instance = self.work.envs.instance(0);
        if let Some(w) = self.trace.as_mut() {
            w.write(&(t, instance.trace()))?;
        }
        if t.is_multiple_of(FRAME_EVERY) {
            if let Some(svg) = instance.frame_svg(&format!("step {t}")) {
                let frames = self.run.path.join("frames");
                std::fs::create_dir_all(&frames).map_err(|e| ProcessError::write(&frames, e))?;
                atomic_write(&frames.join(format!("frame-{t:04}.svg")), svg.as_bytes())?;
            }
        }
        Ok(())
    }
}

/// A row of `episodes.csv` ([`EPISODES_HEADER`]).
#[derive(Serialize)]
struct EpisodeRow {
    env: usize,
    episode: u64,
    end_step: u64,
    length: u32,
    #[serde(rename = "return")]
    episode_return: f64,
    terminated: u8,
    displacement: f32,
    fallen: u32,
}

impl EpisodeRow {
    fn of(ep: &EpisodeRecord) -> Self {
        Self {
            env: ep.env,
            episode: ep.episode,
            end_step: ep.end_step,
            length: ep.length,
            episode_return: ep.episode_return,
            terminated: ep.terminated as u8,
            displacement: ep.facts.displacement,
            fallen: ep.facts.fallen,
        }
    }
}

fn missing(got: u32, n: usize) -> Vec<Role> {
    (0..n)
        .filter(|i| got & (1 << i) == 0)
        .map(Role::Agent)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EpisodeFacts;

    #[test]
    fn an_episode_row_has_the_columns_of_the_header() {
        let ep = EpisodeRecord {
            env: 1,
            episode: 2,
            end_step: 30,
            length: 25,
            episode_return: -3.5,
            terminated: true,
            facts: EpisodeFacts::default(),
        };
        let names = protocol::tables::field_names(&EpisodeRow::of(&ep)).unwrap();
        assert_eq!(names, EPISODES_HEADER);
    }
}
