//! The agent process: [`AgentStep`] is its work per step with no IPC (what `pdc-bench`
//! drives in one process), [`Agent`] the process around it: its ports, checkpoints,
//! metrics and evaluation files, and the step loop.
//!
//! Per step t: wait for Obs(t) and Delivery(t) → drop stale frames → hand r(t-1) to the
//! policy → (checkpoint) → act → publish Action(t). At t = steps only Obs(t) is awaited
//! and the sample sent is the acknowledgement.

use std::cell::{Cell, RefCell};
use std::time::Instant;

use learner::{metrics_header, UpdateStats};
use protocol::config::{LearnConfig, Method};
use protocol::limits::{MAX_CONTROL_DIM, PAYLOAD_DIM, PRIORITY_LEVELS};
use protocol::messages::{ActionRecord, DeliveryRecord, Dims, ObsRecord};
use protocol::peers::Role;
use protocol::ports::AgentPorts;
use protocol::priority::quantise3;
use protocol::runtime::{
    checkpoint_path, prune_checkpoints, resume_checkpoint, write_toml, ProcessError, RunDir,
};
use protocol::tables::CsvWriter;
use protocol::PAPER_EPISODE_LENGTH;
use protocol::{Config, ConfigError};
use tracing::info;

use crate::input::assemble;
use crate::policy::{make_policy, Policy};
use crate::stale;

/// The agent's own counters, checkpointed beside its learner.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Per instance: the step its current episode began at (see [`stale`]).
    pub episode_start: Vec<u64>,
    pub histogram: Vec<u64>,
    pub frames_received: u64,
    pub frames_from: Vec<u64>,
    pub steps_with_delivery: u64,
    pub reward_sum: f64,
}

/// One agent's work per step: what it read, its policy, its counters.
pub struct AgentStep {
    pub me: usize,
    pub policy: Box<dyn Policy>,
    pub counters: Counters,
    n_agents: usize,
    method: Method,
    obs_dim: usize,
    control_dim: usize,
    input_dim: usize,
    obs: Vec<f32>,
    /// Per instance: this agent's own payload (absolute x, y, vx, vy).
    pub own: Vec<[f32; PAYLOAD_DIM]>,
    pub rewards: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    delivered: Vec<DeliveryRecord>,
    inputs: Vec<f32>,
    controls: Vec<f32>,
    /// The priorities of the last action, per instance.
    pub priorities: Vec<f32>,
    /// Bit j: instance 0 heard agent j in the last step.
    pub heard0: u32,
}

impl AgentStep {
    pub fn new(config: &Config, me: usize, policy: Box<dyn Policy>) -> Self {
        let (n, e) = (config.n_agents, config.n_envs);
        let Dims {
            obs: obs_dim,
            control: control_dim,
        } = config.dims();
        let input_dim = crate::input::input_dim(obs_dim, n);
        Self {
            me,
            policy,
            counters: Counters {
                episode_start: vec![0; e],
                histogram: vec![0; PRIORITY_LEVELS as usize],
                frames_received: 0,
                frames_from: vec![0; n],
                steps_with_delivery: 0,
                reward_sum: 0.0,
            },
            n_agents: n,
            method: config.method,
            obs_dim,
            control_dim,
            input_dim,
            obs: vec![0.0; e * obs_dim],
            own: vec![[0.0; PAYLOAD_DIM]; e],
            rewards: vec![0.0; e],
            terminated: vec![false; e],
            truncated: vec![false; e],
            delivered: vec![DeliveryRecord::default(); e * n],
            inputs: vec![0.0; e * input_dim],
            controls: vec![0.0; e * control_dim],
            priorities: vec![0.5; e],
            heard0: 0,
        }
    }

    /// The environment dimensions this agent was built for.
    pub fn dims(&self) -> Dims {
        Dims {
            obs: self.obs_dim,
            control: self.control_dim,
        }
    }

    /// Takes this agent's part of Obs(t) (`[E·N]`, instance-major).
    pub fn take_observation(&mut self, records: &[ObsRecord]) {
        let (n, d) = (self.n_agents, self.obs_dim);
        for env in 0..self.own.len() {
            let r = &records[env * n + self.me];
            self.obs[env * d..(env + 1) * d].copy_from_slice(&r.obs[..d]);
            self.own[env] = r.payload;
            self.rewards[env] = r.reward;
            self.terminated[env] = r.terminated != 0;
            self.truncated[env] = r.truncated != 0;
        }
    }

    /// Takes Delivery(t) (`[E·N]`, instance-major, by sender).
    pub fn take_delivery(&mut self, records: &[DeliveryRecord]) {
        self.delivered.copy_from_slice(records);
    }

    /// Step t's bookkeeping once Obs(t) and Delivery(t) are in: episode starts, stale
    /// frames dropped. Returns whether r(t-1) is news to hand to the policy (not at t = 0,
    /// not at the step a resumed run starts at: its checkpoint holds it already).
    pub fn begin_step(&mut self, t: u64, resumed_here: bool) -> bool {
        let c = &mut self.counters;
        if !resumed_here {
            stale::note_episode_ends(&mut c.episode_start, t, &self.terminated, &self.truncated);
        }
        stale::drop_stale_frames(&c.episode_start, &mut self.delivered, self.n_agents);
        let news = t > 0 && !resumed_here;
        if news {
            c.reward_sum += self.rewards.iter().map(|&r| r as f64).sum::<f64>();
        }
        news
    }

    /// Hands r(t-1) and the episode ends to the policy.
    pub fn observe(&mut self) {
        self.policy
            .observe(&self.rewards, &self.terminated, &self.truncated);
    }

    /// Decides Action(t) for every instance into `records` (one per instance).
    pub fn act(&mut self, records: &mut [ActionRecord]) {
        let (n, me, d, c) = (self.n_agents, self.me, self.obs_dim, self.control_dim);
        let k = self.input_dim;
        self.heard0 = 0;
        for env in 0..self.own.len() {
            let counters = &mut self.counters;
            let delivered = &self.delivered[env * n..(env + 1) * n];
            let received = assemble(
                me,
                &self.obs[env * d..(env + 1) * d],
                &self.own[env],
                delivered,
                &mut self.inputs[env * k..(env + 1) * k],
            );
            counters.frames_received += received as u64;
            for (j, rec) in delivered.iter().enumerate() {
                let heard = j != me && rec.reached(me);
                counters.frames_from[j] += heard as u64;
                if env == 0 && heard {
                    self.heard0 |= 1 << j;
                }
            }
            counters.steps_with_delivery += (received > 0) as u64;
        }
        self.policy
            .act(&self.inputs, &mut self.controls, &mut self.priorities);
        for (env, r) in records.iter_mut().enumerate() {
            let mut control = [0.0f32; MAX_CONTROL_DIM];
            control[..c].copy_from_slice(&self.controls[env * c..(env + 1) * c]);
            let level = self.level(env);
            self.counters.histogram[level as usize] += 1;
            *r = ActionRecord::new(control, self.own[env], level);
        }
    }

    /// The 3-bit level instance `env`'s last priority is sent as (0 for round-robin).
    pub fn level(&self, env: usize) -> u8 {
        match self.method {
            Method::Priority => quantise3(self.priorities[env]),
            Method::RoundRobin => 0,
        }
    }
}

/// What the agent saw, written to `agent-I_summary.toml`.
#[derive(serde::Serialize)]
pub struct Summary {
    pub agent: usize,
    pub steps: u64,
    /// Observation frames of other agents that reached this agent.
    pub frames_received: u64,
    /// Frames received from each sender, agent 0 first.
    pub frames_from: Vec<u64>,
    /// Steps (summed over instances) in which at least one frame arrived.
    pub instance_steps_with_delivery: u64,
    pub mean_reward: f64,
    /// How often each 3-bit level was sent, level 0 first.
    pub priority_histogram: Vec<u64>,
}

/// An agent process of the deployment in a run folder.
pub struct Agent {
    run: RunDir,
    ports: AgentPorts,
    work: AgentStep,
    role: String,
    first_step: u64,
    resume_step: Option<u64>,
    /// A learner in training: a row per update.
    metrics: Option<CsvWriter>,
    evaluation: Option<Evaluation>,
}

impl Agent {
    /// Joins the deployment of `run` as agent `me` (from its checkpoint at
    /// `resume_step`, if given).
    pub fn open(run: RunDir, me: usize, resume_step: Option<u64>) -> Result<Self, ProcessError> {
        let cfg = &run.config;
        let n = cfg.n_agents;
        if me >= n {
            return Err(ConfigError::Invalid(format!(
                "--id {me}: the deployment has agents 0..{n}"
            ))
            .into());
        }
        let role = Role::Agent(me).node_name();
        let mut work = AgentStep::new(cfg, me, make_policy(cfg, me)?);
        let first_step = resume_step.unwrap_or(0);
        if let Some(step) = resume_step {
            let path = resume_checkpoint(&run.path, &role, step)?;
            let extra = work.policy.load(&path)?;
            work.counters = postcard::from_bytes(&extra).map_err(|err| {
                ProcessError::undecodable(&path, format!("agent counters: {err}"))
            })?;
            info!(step, "{role} resumed from {}", path.display());
        }
        let metrics = match work.policy.learns() {
            true => Some(CsvWriter::resume(
                run.file(&format!("metrics-{role}.csv")),
                metrics_header(),
                // Rows of updates before the checkpoint stay; later ones are redone.
                "steps",
                |steps| steps < first_step,
            )?),
            false => None,
        };
        let evaluation = match cfg.evaluate {
            Some(_) => Some(Evaluation::new(&run, &role, cfg.n_envs)?),
            None => None,
        };
        // Local files first, so that a run folder that cannot be written stops this
        // process before it joins the deployment.
        let ports = AgentPorts::open(&run, me, work.dims())?;
        Ok(Self {
            run,
            ports,
            work,
            role,
            first_step,
            resume_step,
            metrics,
            evaluation,
        })
    }

    /// Runs every step to the end of the run and writes the summary.
    pub fn run(mut self) -> Result<Summary, ProcessError> {
        let cfg = self.run.config.clone();
        let (steps, me) = (cfg.steps, self.work.me);
        let started = Instant::now();
        for t in self.first_step..=steps {
            let last = t == steps;
            self.receive(t, last)?;
            let resumed_here = self.resume_step == Some(t);
            if self.work.begin_step(t, resumed_here) {
                if let Some(ev) = self.evaluation.as_mut() {
                    // The baseline sends no priority and pays no penalty (its a_p is
                    // a placeholder 0.5), as in training.
                    let xi = match cfg.method {
                        Method::Priority => cfg.learn.xi,
                        Method::RoundRobin => 0.0,
                    };
                    ev.observe(&self.work, xi)?;
                }
                // An evaluated recurrent policy resets its memory at episode ends.
                self.work.observe();
            }
            if self.work.policy.learns() && cfg.checkpoint_at(t) && !resumed_here {
                self.checkpoint(t)?;
            }
            let first_step = self.first_step;
            let (work, metrics, evaluation) =
                (&mut self.work, &mut self.metrics, &mut self.evaluation);
            self.ports.publish_action(t, |records| {
                if last {
                    return Ok(()); // the acknowledgement carries no action
                }
                work.act(records);
                if let Some(stats) = work.policy.take_update() {
                    if let Some(m) = metrics.as_mut() {
                        m.write(&stats)?;
                    }
                    if me == 0 {
                        report_progress(&stats, &cfg.learn, t, steps, first_step, started);
                    }
                }
                if let Some(ev) = evaluation.as_mut() {
                    ev.trace(t, work)?;
                }
                Ok(())
            })?;
        }
        if let Some(m) = self.metrics {
            m.finish()?;
        }
        if let Some(ev) = self.evaluation {
            ev.finish()?;
        }
        let c = &self.work.counters;
        let summary = Summary {
            agent: me,
            steps,
            frames_received: c.frames_received,
            frames_from: c.frames_from.clone(),
            instance_steps_with_delivery: c.steps_with_delivery,
            mean_reward: c.reward_sum / (steps * cfg.n_envs as u64) as f64,
            priority_histogram: c.histogram.clone(),
        };
        write_toml(
            &self.run.file(&format!("{}_summary.toml", self.role)),
            &summary,
        )?;
        info!(
            frames_received = summary.frames_received,
            mean_reward = format!("{:.4}", summary.mean_reward),
            "{} done",
            self.role
        );
        Ok(summary)
    }

    /// Waits for Obs(t) and (but at the last step) Delivery(t).
    fn receive(&mut self, t: u64, last: bool) -> Result<(), ProcessError> {
        let (have_obs, have_delivery) = (Cell::new(false), Cell::new(last));
        let (ports, work) = (&self.ports, RefCell::new(&mut self.work));
        ports.link.waiter.wait_until(
            &format!("{} waiting for observation and delivery", self.role),
            t,
            || {
                while let Some(s) = ports.receive_observation(t)? {
                    work.borrow_mut().take_observation(s.payload());
                    have_obs.set(true);
                }
                while let Some(s) = ports.receive_delivery(t)? {
                    work.borrow_mut().take_delivery(s.payload());
                    have_delivery.set(true);
                }
                Ok(have_obs.get() && have_delivery.get())
            },
            || {
                let mut awaited = Vec::new();
                if !have_obs.get() {
                    awaited.push(Role::World);
                }
                if !have_delivery.get() {
                    awaited.push(Role::Arbiter);
                }
                awaited
            },
            false,
        )?;
        Ok(())
    }

    fn checkpoint(&mut self, t: u64) -> Result<(), ProcessError> {
        let extra = postcard::to_allocvec(&self.work.counters).expect("counters serialise");
        if let Some(m) = self.metrics.as_mut() {
            m.flush()?;
        }
        let dir = self.run.path.join(protocol::runtime::CHECKPOINT_DIR);
        std::fs::create_dir_all(&dir).map_err(|e| ProcessError::write(&dir, e))?;
        self.work
            .policy
            .save(&checkpoint_path(&self.run.path, &self.role, t), &extra)?;
        prune_checkpoints(&self.run.path, &self.role, 2);
        Ok(())
    }
}

/// One progress line per update (agent 0 only): where the run is and when it ends.
/// A warning instead when the update left a healthy range (approximate KL, clip
/// fraction, critic).
fn report_progress(
    stats: &UpdateStats,
    learn: &LearnConfig,
    t: u64,
    steps: u64,
    first_step: u64,
    started: Instant,
) {
    let elapsed = started.elapsed().as_secs_f64();
    let rate = (t - first_step) as f64 / elapsed.max(1e-9);
    let left = (steps - t) as f64 / rate.max(1e-9);
    info!(
        "progress: step {t}/{steps} ({:.1} %), {rate:.0} steps/s, update {}, mean return {:.3} (control {:.3}), {PAPER_EPISODE_LENGTH} x step reward {:.1}, KL {:.4}, clip {:.2}, about {:.0} s left",
        100.0 * t as f64 / steps as f64,
        stats.update,
        stats.mean_return,
        stats.mean_return_control,
        PAPER_EPISODE_LENGTH * stats.step_reward,
        stats.approx_kl,
        stats.clip_frac,
        left
    );
    if let Some(why) = stats.health_warning(learn) {
        tracing::warn!("update {} unhealthy: {why}", stats.update);
    }
}

/// An evaluation agent's own records: each episode's return with its priority penalty
/// (`episodes-agent-I.csv`), and instance 0's first episode step by step
/// (`trace-agent-I.csv`: its priority, level, whom it heard, its own position).
struct Evaluation {
    episodes: CsvWriter,
    trace: CsvWriter,
    tracing: bool,
    returns: Vec<f64>,
    penalties: Vec<f64>,
    counts: Vec<u64>,
}

impl Evaluation {
    fn new(run: &RunDir, role: &str, e: usize) -> Result<Self, ProcessError> {
        Ok(Self {
            episodes: CsvWriter::create(
                run.file(&format!("episodes-{role}.csv")),
                &["env", "episode", "return", "penalty"],
            )?,
            trace: CsvWriter::create(
                run.file(&format!("trace-{role}.csv")),
                &["step", "a_p", "level", "heard", "x", "y"],
            )?,
            tracing: true,
            returns: vec![0.0; e],
            penalties: vec![0.0; e],
            counts: vec![0; e],
        })
    }

    /// r(t-1) and the episode ends after the previous action, whose priorities are
    /// still the step's.
    fn observe(&mut self, work: &AgentStep, xi: f64) -> Result<(), ProcessError> {
        for env in 0..work.rewards.len() {
            let penalty = xi * work.priorities[env] as f64;
            self.returns[env] += work.rewards[env] as f64 - penalty;
            self.penalties[env] += penalty;
            if work.terminated[env] || work.truncated[env] {
                self.episodes.write(&(
                    env,
                    self.counts[env],
                    self.returns[env],
                    self.penalties[env],
                ))?;
                self.counts[env] += 1;
                self.returns[env] = 0.0;
                self.penalties[env] = 0.0;
                if env == 0 {
                    self.tracing = false;
                }
            }
        }
        Ok(())
    }

    /// Instance 0's row of step `t`, while its first episode lasts.
    fn trace(&mut self, t: u64, work: &AgentStep) -> Result<(), ProcessError> {
        if self.tracing {
            let own = &work.own[0];
            self.trace.write(&(
                t,
                work.priorities[0],
                work.level(0),
                work.heard0,
                own[0],
                own[1],
            ))?;
        }
        Ok(())
    }

    fn finish(self) -> Result<(), ProcessError> {
        self.episodes.finish()?;
        self.trace.finish()
    }
}
