//! `agent --run-dir DIR --id I`: agent I of the deployment in DIR. Each step it reads its
//! observations and what the network delivered, asks its policy for control and
//! priority, and publishes one action sample that world and arbiter both read.

use std::cell::Cell;
use std::path::PathBuf;
use std::process::ExitCode;

use agent::input::assemble;
use agent::policy::make_policy;
use agent::stale;
use clap::Parser;
use learner::{UpdateStats, METRICS_HEADER};
use protocol::config::Method;
use protocol::config::PolicyKind;
use protocol::limits::{MAX_CONTROL_DIM, PAYLOAD_DIM, PRIORITY_LEVELS};
use protocol::messages::{ActionHeader, ActionRecord, DeliveryRecord};
use protocol::peers::{Role, Waiter, WAITING_DIR};
use protocol::priority::quantise3;
use protocol::runtime::{atomic_write, init_tracing, ProcessError, RunDir};
use protocol::runtime::{checkpoint_path, prune_checkpoints, CsvWriter};
use protocol::services::{create_node, ServiceError, Services};
use protocol::ConfigError;
use std::time::Instant;
use tracing::info;

#[derive(Parser)]
#[command(about = "One agent process of a deployment")]
struct Args {
    /// Run folder holding config.toml; outputs are written there.
    #[arg(long)]
    run_dir: PathBuf,
    /// This agent's id, 0..N.
    #[arg(long)]
    id: usize,
    /// Continue from this agent's checkpoint at this step (learned policies).
    #[arg(long)]
    resume_step: Option<u64>,
}

/// The agent's own counters, checkpointed beside its learner.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Counters {
    /// Per instance: the step its current episode began at. A frame transmitted before
    /// then belongs to the previous episode and is dropped (the arbiter clears its
    /// pipeline at an episode end, but Delivery(t) leaves before it learns of one at t).
    episode_start: Vec<u64>,
    histogram: Vec<u64>,
    frames_received: u64,
    frames_from: Vec<u64>,
    steps_with_delivery: u64,
    reward_sum: f64,
}

/// What decides: a scripted policy, or a learner.
enum Brain {
    Scripted(Box<dyn agent::policy::Policy>),
    Learned(Box<learner::Learner>),
}

fn main() -> ExitCode {
    init_tracing();
    protocol::runtime::exit_with(run(Args::parse()))
}

/// What the agent saw, written to `agent-I_summary.toml`.
#[derive(serde::Serialize)]
struct Summary {
    agent: usize,
    steps: u64,
    /// Observation frames of other agents that reached this agent.
    frames_received: u64,
    /// Frames received from each sender, agent 0 first.
    frames_from: Vec<u64>,
    /// Steps (summed over instances) in which at least one frame arrived.
    instance_steps_with_delivery: u64,
    mean_reward: f64,
    /// How often each 3-bit level was sent, level 0 first.
    priority_histogram: Vec<u64>,
}

fn run(args: Args) -> Result<(), ProcessError> {
    let run = RunDir::open(&args.run_dir)?;
    let cfg = &run.config;
    let (n, e, me) = (cfg.n_agents, cfg.n_envs, args.id);
    if me >= n {
        return Err(
            ConfigError::Invalid(format!("--id {me}: the deployment has agents 0..{n}")).into(),
        );
    }
    let (obs_dim, ctrl_dim, in_dim) = (cfg.obs_dim(), cfg.control_dim(), cfg.policy_input_dim());
    let iox = run.iox_config()?;
    let node = create_node(&iox, &Role::Agent(me).node_name())?;
    let services = Services::open(&node, cfg)?;
    let publisher = services.action_publisher()?;
    let observations = services
        .obs
        .subscriber_builder()
        .create()
        .map_err(|err| ServiceError::iox("observation subscriber", err))?;
    let deliveries = services
        .delivery
        .subscriber_builder()
        .create()
        .map_err(|err| ServiceError::iox("delivery subscriber", err))?;
    let listener = services
        .wake_agents
        .listener_builder()
        .create()
        .map_err(|err| ServiceError::iox("agent listener", err))?;
    let wake_world = services
        .wake_world
        .notifier_builder()
        .create()
        .map_err(|err| ServiceError::iox("world notifier", err))?;
    let wake_arbiter = services
        .wake_arbiter
        .notifier_builder()
        .create()
        .map_err(|err| ServiceError::iox("arbiter notifier", err))?;
    let waiter = Waiter::new(&node, &listener, Role::Agent(me), cfg)
        .announcing_in(&run.path.join(WAITING_DIR), Role::Agent(me));
    waiter.wait_for_deployment(&format!("agent-{me} starting"), cfg, || {
        services.all_ports_connected()
    })?;

    let role = Role::Agent(me).node_name();
    let mut brain = match cfg.policy.kind {
        PolicyKind::Learned => {
            tch::set_num_threads(1); // N agents share the machine's cores
            let _ = learner::alloc::keep_freed_memory();
            let shape = learner::Shape {
                n_envs: e,
                input_dim: in_dim,
                control_dim: ctrl_dim,
                with_priority: cfg.method == Method::Priority,
            };
            let mut l = learner::Learner::new(&cfg.learn, shape, cfg.steps, cfg.seed, me)
                .map_err(|err| ConfigError::Invalid(err.to_string()))?;
            if let Some(ev) = &cfg.evaluate {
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
                    .map_err(|err| ConfigError::Invalid(err.to_string()))?;
                info!("{role} evaluates {}", path.display());
            }
            match l.cpu_fallback() {
                Some(why) => {
                    tracing::warn!("{role}: learn.device = \"cuda\" runs on the CPU: {why}")
                }
                None => info!("{role}: networks on {:?}", l.device()),
            }
            Brain::Learned(Box::new(l))
        }
        _ => Brain::Scripted(make_policy(cfg, me)),
    };
    let mut c = Counters {
        episode_start: vec![0; e],
        histogram: vec![0; PRIORITY_LEVELS as usize],
        frames_received: 0,
        frames_from: vec![0; n],
        steps_with_delivery: 0,
        reward_sum: 0.0,
    };
    let first_step = args.resume_step.unwrap_or(0);
    if let Some(step) = args.resume_step {
        let Brain::Learned(l) = &mut brain else {
            return Err(ConfigError::Invalid(
                "--resume-step: only learned policies checkpoint".into(),
            )
            .into());
        };
        let path = checkpoint_path(&run.path, &role, step);
        let extra = l
            .load(&path)
            .map_err(|err| ProcessError::Protocol(err.to_string()))?;
        c = postcard::from_bytes(&extra).map_err(|err| {
            ProcessError::Protocol(format!("{}: agent counters: {err}", path.display()))
        })?;
        info!(step, "{role} resumed from {}", path.display());
    }
    let evaluating = cfg.evaluate.is_some();
    let mut metrics = match brain {
        Brain::Learned(_) if !evaluating => Some(CsvWriter::resume(
            run.file(&format!("metrics-{role}.csv")),
            METRICS_HEADER,
            // Rows of updates before the checkpoint stay; later ones are redone.
            "steps",
            |steps| steps < first_step,
        )?),
        _ => None,
    };
    let mut eval = match evaluating {
        true => Some(Evaluation::new(&run, &role, e)?),
        false => None,
    };
    let mut obs = vec![0.0f32; e * obs_dim];
    let mut own = vec![[0.0f32; PAYLOAD_DIM]; e];
    let mut rewards = vec![0.0f32; e];
    let mut terminated = vec![false; e];
    let mut truncated = vec![false; e];
    let mut delivered = vec![DeliveryRecord::default(); e * n];
    let mut inputs = vec![0.0f32; e * in_dim];
    let mut controls = vec![0.0f32; e * ctrl_dim];
    let mut priorities = vec![0.5f32; e];
    let started = Instant::now();

    for t in first_step..=cfg.steps {
        let last = t == cfg.steps;
        let (have_obs, have_delivery) = (Cell::new(false), Cell::new(last));
        waiter.wait_until(
            &format!("agent-{me} waiting for observation and delivery"),
            t,
            || {
                while let Some(s) = observations
                    .receive()
                    .map_err(|err| format!("receive observations: {err:?}"))?
                {
                    if s.user_header().step != t || s.payload().len() != e * n {
                        return Err(format!(
                            "observation sample for step {}, expected {t}",
                            s.user_header().step
                        ));
                    }
                    for env in 0..e {
                        let r = &s.payload()[env * n + me];
                        obs[env * obs_dim..(env + 1) * obs_dim].copy_from_slice(&r.obs[..obs_dim]);
                        own[env] = r.payload;
                        rewards[env] = r.reward;
                        terminated[env] = r.terminated != 0;
                        truncated[env] = r.truncated != 0;
                    }
                    have_obs.set(true);
                }
                while let Some(s) = deliveries
                    .receive()
                    .map_err(|err| format!("receive delivery: {err:?}"))?
                {
                    if s.user_header().step != t || s.payload().len() != e * n {
                        return Err(format!(
                            "delivery sample for step {}, expected {t}",
                            s.user_header().step
                        ));
                    }
                    delivered.copy_from_slice(s.payload());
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
        let resumed_here = args.resume_step == Some(t);
        // On resume the episode starts of step t are already in the checkpoint.
        if !resumed_here {
            stale::note_episode_ends(&mut c.episode_start, t, &terminated, &truncated);
        }
        stale::drop_stale_frames(&c.episode_start, &mut delivered, n);
        // On resume, r(t-1) is already in the checkpoint.
        if t > 0 && !resumed_here {
            match (&mut brain, eval.as_mut()) {
                (_, Some(ev)) => {
                    ev.observe(&rewards, &terminated, &truncated, &priorities, cfg.learn.xi)?
                }
                (Brain::Scripted(p), None) => p.observe(&rewards, &terminated, &truncated),
                (Brain::Learned(l), None) => l.observe(&rewards, &terminated, &truncated),
            }
            c.reward_sum += rewards.iter().map(|&r| r as f64).sum::<f64>();
        }
        if let Brain::Learned(l) = &brain {
            if cfg.checkpoint_at(t) && !resumed_here && !evaluating {
                let extra = postcard::to_allocvec(&c).expect("counters serialise");
                if let Some(m) = metrics.as_mut() {
                    m.flush()?;
                }
                l.save(&checkpoint_path(&run.path, &role, t), &extra)
                    .map_err(|err| ProcessError::Protocol(err.to_string()))?;
                prune_checkpoints(&run.path, &role, 2);
            }
        }
        let mut sample = publisher
            .loan_slice(e)
            .map_err(|err| ServiceError::iox("loan action sample", err))?;
        *sample.user_header_mut() = ActionHeader {
            step: t,
            agent: me as u32,
            last: last as u32,
        };
        if !last {
            let mut heard0 = 0u32;
            for env in 0..e {
                let received = assemble(
                    me,
                    &obs[env * obs_dim..(env + 1) * obs_dim],
                    &own[env],
                    &delivered[env * n..(env + 1) * n],
                    &mut inputs[env * in_dim..(env + 1) * in_dim],
                );
                c.frames_received += received as u64;
                for (j, rec) in delivered[env * n..(env + 1) * n].iter().enumerate() {
                    let heard = j != me && rec.reached(me);
                    c.frames_from[j] += heard as u64;
                    if env == 0 && heard {
                        heard0 |= 1 << j;
                    }
                }
                c.steps_with_delivery += (received > 0) as u64;
            }
            match &mut brain {
                Brain::Scripted(p) => p.act(&inputs, &mut controls, &mut priorities),
                Brain::Learned(l) if evaluating => {
                    l.act_mean(&inputs, &mut controls, &mut priorities)
                }
                Brain::Learned(l) => {
                    if let Some(stats) = l.act(&inputs, &mut controls, &mut priorities) {
                        if let Some(m) = metrics.as_mut() {
                            m.row(&stats.csv_row())?;
                        }
                        if me == 0 {
                            report_progress(&stats, &cfg.learn, t, cfg.steps, first_step, started);
                        }
                    }
                }
            }
            if let Some(ev) = eval.as_mut() {
                let level = match cfg.method {
                    Method::Priority => quantise3(priorities[0]),
                    Method::RoundRobin => 0,
                };
                ev.trace(t, priorities[0], level, heard0, &own[0])?;
            }
            for (env, r) in sample.payload_mut().iter_mut().enumerate() {
                let mut control = [0.0f32; MAX_CONTROL_DIM];
                control[..ctrl_dim]
                    .copy_from_slice(&controls[env * ctrl_dim..(env + 1) * ctrl_dim]);
                let level = match cfg.method {
                    Method::Priority => quantise3(priorities[env]),
                    Method::RoundRobin => 0,
                };
                c.histogram[level as usize] += 1;
                *r = ActionRecord::new(control, own[env], level);
            }
        }
        sample
            .send()
            .map_err(|err| ServiceError::iox("send action", err))?;
        wake_world
            .notify()
            .map_err(|err| ServiceError::iox("wake world", err))?;
        wake_arbiter
            .notify()
            .map_err(|err| ServiceError::iox("wake arbiter", err))?;
    }
    if let Some(m) = metrics {
        m.finish()?;
    }
    if let Some(ev) = eval {
        ev.finish()?;
    }
    let summary = Summary {
        agent: me,
        steps: cfg.steps,
        frames_received: c.frames_received,
        frames_from: c.frames_from,
        instance_steps_with_delivery: c.steps_with_delivery,
        mean_reward: c.reward_sum / (cfg.steps * e as u64) as f64,
        priority_histogram: c.histogram,
    };
    atomic_write(
        &run.file(&format!("agent-{me}_summary.toml")),
        toml::to_string(&summary)
            .expect("summary serialises")
            .as_bytes(),
    )?;
    info!(
        frames_received = summary.frames_received,
        mean_reward = format!("{:.4}", summary.mean_reward),
        "agent-{me} done"
    );
    Ok(())
}

/// One progress line per update (agent 0 only): where the run is and when it ends.
/// A warning instead when the update left a healthy range (approximate KL, clip
/// fraction, critic).
fn report_progress(
    stats: &UpdateStats,
    learn: &protocol::config::LearnConfig,
    t: u64,
    steps: u64,
    first_step: u64,
    started: Instant,
) {
    let elapsed = started.elapsed().as_secs_f64();
    let rate = (t - first_step) as f64 / elapsed.max(1e-9);
    let left = (steps - t) as f64 / rate.max(1e-9);
    info!(
        "progress: step {t}/{steps} ({:.1} %), {rate:.0} steps/s, update {}, mean return {:.3} (control {:.3}), 375 x step reward {:.1}, KL {:.4}, clip {:.2}, about {:.0} s left",
        100.0 * t as f64 / steps as f64,
        stats.update,
        stats.mean_return,
        stats.mean_return_control,
        375.0 * stats.step_reward,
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
                "env,episode,return,penalty",
            )?,
            trace: CsvWriter::create(
                run.file(&format!("trace-{role}.csv")),
                "step,a_p,level,heard,x,y",
            )?,
            tracing: true,
            returns: vec![0.0; e],
            penalties: vec![0.0; e],
            counts: vec![0; e],
        })
    }

    /// r(t-1) and the episode ends after the previous action, whose priorities are
    /// still in `priorities`.
    fn observe(
        &mut self,
        rewards: &[f32],
        terminated: &[bool],
        truncated: &[bool],
        priorities: &[f32],
        xi: f64,
    ) -> Result<(), ProcessError> {
        for env in 0..rewards.len() {
            let penalty = xi * priorities[env] as f64;
            self.returns[env] += rewards[env] as f64 - penalty;
            self.penalties[env] += penalty;
            if terminated[env] || truncated[env] {
                self.episodes.row(&format!(
                    "{env},{},{:.6},{:.6}",
                    self.counts[env], self.returns[env], self.penalties[env]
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

    fn trace(
        &mut self,
        t: u64,
        a_p: f32,
        level: u8,
        heard: u32,
        own: &[f32; PAYLOAD_DIM],
    ) -> Result<(), ProcessError> {
        if self.tracing {
            self.trace.row(&format!(
                "{t},{a_p:.5},{level},{heard},{:.4},{:.4}",
                own[0], own[1]
            ))?;
        }
        Ok(())
    }

    fn finish(self) -> Result<(), ProcessError> {
        self.episodes.finish()?;
        self.trace.finish()
    }
}
