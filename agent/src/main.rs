//! `agent --run-dir DIR --id I`: agent I of the deployment in DIR. Each step it reads its
//! observations and what the network delivered, asks its policy for control and
//! priority, and publishes one action sample that world and arbiter both read.

use std::cell::Cell;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use agent::input::assemble;
use agent::policy::make_policy;
use clap::Parser;
use protocol::config::Method;
use protocol::limits::{MAX_CONTROL_DIM, PAYLOAD_DIM, PRIORITY_LEVELS};
use protocol::messages::{ActionHeader, ActionRecord, DeliveryRecord};
use protocol::peers::{Role, Waiter};
use protocol::priority::quantise3;
use protocol::runtime::{atomic_write, init_tracing, ProcessError, RunDir};
use protocol::services::{create_node, ServiceError, Services};
use protocol::ConfigError;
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
}

fn main() -> ExitCode {
    init_tracing();
    let args = Args::parse();
    let id = args.id;
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!(agent = id, "{e}");
            ExitCode::from(e.exit_code())
        }
    }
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
    let waiter = Waiter {
        node: &node,
        listener: &listener,
        peers: Role::all(n)
            .into_iter()
            .filter(|&r| r != Role::Agent(me))
            .collect(),
        liveness_poll: Duration::from_millis(cfg.timeouts.liveness_poll_ms),
        peer_silence: Duration::from_secs_f64(cfg.timeouts.peer_silence_s),
    };
    waiter.wait_for_startup(
        &format!("agent-{me} starting"),
        Duration::from_secs_f64(cfg.timeouts.startup_s),
        || services.all_ports_connected(),
    )?;

    let mut policy = make_policy(cfg, me);
    // Per instance: local obs, own payload, r(t-1), episode ends; deliveries per sender.
    let mut obs = vec![0.0f32; e * obs_dim];
    let mut own = vec![[0.0f32; PAYLOAD_DIM]; e];
    let mut rewards = vec![0.0f32; e];
    let mut terminated = vec![false; e];
    let mut truncated = vec![false; e];
    let mut delivered = vec![DeliveryRecord::default(); e * n];
    // Per instance: the step its current episode began at. A frame transmitted before
    // then belongs to the previous episode and is dropped (the arbiter clears its
    // pipeline at an episode end, but Delivery(t) leaves before it learns of one at t).
    let mut episode_start = vec![0u64; e];
    let mut inputs = vec![0.0f32; e * in_dim];
    let mut controls = vec![0.0f32; e * ctrl_dim];
    let mut priorities = vec![0.5f32; e];
    let mut histogram = vec![0u64; PRIORITY_LEVELS as usize];
    let (mut frames_received, mut steps_with_delivery, mut reward_sum) = (0u64, 0u64, 0.0f64);
    let mut frames_from = vec![0u64; n];

    for t in 0..=cfg.steps {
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
        for env in 0..e {
            if terminated[env] || truncated[env] {
                episode_start[env] = t;
            }
            for rec in delivered[env * n..(env + 1) * n].iter_mut() {
                if (rec.round as u64) < episode_start[env] {
                    rec.receivers = 0;
                }
            }
        }
        if t > 0 {
            policy.observe(&rewards, &terminated, &truncated);
            reward_sum += rewards.iter().map(|&r| r as f64).sum::<f64>();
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
            for env in 0..e {
                let received = assemble(
                    me,
                    &obs[env * obs_dim..(env + 1) * obs_dim],
                    &own[env],
                    &delivered[env * n..(env + 1) * n],
                    &mut inputs[env * in_dim..(env + 1) * in_dim],
                );
                frames_received += received as u64;
                for (j, rec) in delivered[env * n..(env + 1) * n].iter().enumerate() {
                    frames_from[j] += (j != me && rec.reached(me)) as u64;
                }
                steps_with_delivery += (received > 0) as u64;
            }
            policy.act(&inputs, &mut controls, &mut priorities);
            for (env, r) in sample.payload_mut().iter_mut().enumerate() {
                let mut control = [0.0f32; MAX_CONTROL_DIM];
                control[..ctrl_dim]
                    .copy_from_slice(&controls[env * ctrl_dim..(env + 1) * ctrl_dim]);
                let level = match cfg.method {
                    Method::Priority => quantise3(priorities[env]),
                    Method::RoundRobin => 0,
                };
                histogram[level as usize] += 1;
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
    let summary = Summary {
        agent: me,
        steps: cfg.steps,
        frames_received,
        frames_from,
        instance_steps_with_delivery: steps_with_delivery,
        mean_reward: reward_sum / (cfg.steps * e as u64) as f64,
        priority_histogram: histogram,
    };
    atomic_write(
        &run.file(&format!("agent-{me}_summary.toml")),
        toml::to_string(&summary)
            .expect("summary serialises")
            .as_bytes(),
    )?;
    info!(
        frames_received,
        mean_reward = format!("{:.4}", summary.mean_reward),
        "agent-{me} done"
    );
    Ok(())
}
