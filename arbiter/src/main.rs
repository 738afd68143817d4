//! `arbiter --run-dir DIR`: the wireless network of the deployment in DIR. Per step t it
//! hands out Delivery(t) (what round t-d carried), then runs round t on the agents'
//! outputs; Delivery(t+1) leaves at once, while the world steps the physics.

use std::cell::{Cell, RefCell};
use std::path::PathBuf;
use std::process::ExitCode;

use arbiter::stats::CSV_HEADER;
use arbiter::{NetworkModel, RadioStats, RoundInput};
use clap::Parser;
use protocol::limits::{MAX_AGENTS, PRIORITY_LEVELS};
use protocol::messages::StepHeader;
use protocol::peers::{Role, Waiter, WAITING_DIR};
use protocol::runtime::{
    atomic_write, exit_with, init_tracing, read_checkpoint, write_checkpoint, CsvWriter,
    ProcessError, RunDir,
};
use protocol::services::{create_node, ServiceError, Services};
use tracing::info;

#[derive(Parser)]
#[command(about = "The arbiter process of a deployment: the emulated wireless network")]
struct Args {
    /// Run folder holding config.toml; outputs are written there.
    #[arg(long)]
    run_dir: PathBuf,
    /// Continue from the arbiter's checkpoint at this step.
    #[arg(long)]
    resume_step: Option<u64>,
}

/// What the arbiter checkpoints: the network's state and its statistics so far.
#[derive(serde::Serialize, serde::Deserialize)]
struct Checkpoint {
    model: Vec<u8>,
    window: RadioStats,
    total: RadioStats,
    window_start: u64,
}

fn main() -> ExitCode {
    init_tracing();
    exit_with(run(Args::parse()))
}

/// Totals of the run, written to `arbiter_summary.toml`.
#[derive(serde::Serialize)]
struct Summary {
    steps: u64,
    rounds: u64,
    priority_sent: u64,
    priority_lost: u64,
    obs_sent: u64,
    obs_lost: u64,
    receptions: u64,
    fallbacks: u64,
    bytes_per_round: f64,
    full_bytes_per_round: f64,
    saving_vs_full: f64,
}

fn run(args: Args) -> Result<(), ProcessError> {
    let run = RunDir::open(&args.run_dir)?;
    let cfg = &run.config;
    let (n, e) = (cfg.n_agents, cfg.n_envs);
    let iox = run.iox_config()?;
    let node = create_node(&iox, &Role::Arbiter.node_name())?;
    let services = Services::open(&node, cfg)?;
    let publisher = services.delivery_publisher()?;
    let actions = services
        .actions
        .subscriber_builder()
        .create()
        .map_err(|err| ServiceError::iox("action subscriber", err))?;
    let observations = services
        .obs
        .subscriber_builder()
        .create()
        .map_err(|err| ServiceError::iox("observation subscriber", err))?;
    let listener = services
        .wake_arbiter
        .listener_builder()
        .create()
        .map_err(|err| ServiceError::iox("arbiter listener", err))?;
    let wake_agents = services
        .wake_agents
        .notifier_builder()
        .create()
        .map_err(|err| ServiceError::iox("agent notifier", err))?;
    let waiter = Waiter::new(&node, &listener, Role::Arbiter, cfg)
        .announcing_in(&run.path.join(WAITING_DIR), Role::Arbiter);
    waiter.wait_for_deployment("arbiter starting", cfg, || services.all_ports_connected())?;

    let mut model = NetworkModel::new(
        n,
        e,
        cfg.method,
        cfg.slots,
        cfg.network_schedule(),
        protocol::seeds::derive(cfg.seed, protocol::seeds::Stream::Arbiter, 0),
    );
    let full_bits = model.full_communication_bits();
    let (mut window, mut total) = (RadioStats::default(), RadioStats::default());
    let mut window_start = 0u64;
    let first_step = args.resume_step.unwrap_or(0);
    if let Some(step) = args.resume_step {
        let ckpt: Checkpoint = read_checkpoint(&run.path, "arbiter", step)?;
        model.restore(&ckpt.model).map_err(ProcessError::Protocol)?;
        (window, total, window_start) = (ckpt.window, ckpt.total, ckpt.window_start);
        info!(step, "arbiter resumed from its checkpoint");
    }
    let mut csv = CsvWriter::resume(run.file("arbiter.csv"), CSV_HEADER, "step_to", |to| {
        to <= first_step
    })?;
    // inputs[env][agent]: what each agent handed the radio this round.
    let inputs = RefCell::new(vec![[RoundInput::default(); MAX_AGENTS]; e]);
    let all_agents = (1u32 << n) - 1;
    // Final acknowledgements: an agent sends its last sample as soon as it has the final
    // observation, which may be before this arbiter has read every agent's last action
    // (samples of different publishers are not ordered), so acks are collected apart.
    let acked = Cell::new(0u32);
    info!(method = ?cfg.method, slots = cfg.slots, n, e, "arbiter running");
    // Evaluation: instance 0's rounds during its first episode, a row per agent.
    let mut trace = match cfg.evaluate {
        Some(_) => Some(CsvWriter::create(
            run.file("trace-arbiter.csv"),
            "step,agent,level_sent,slot,fallback",
        )?),
        None => None,
    };
    let mut tracing_episode = true;

    for t in first_step..=cfg.steps {
        let last = t == cfg.steps;
        if cfg.checkpoint_at(t) && args.resume_step != Some(t) {
            csv.flush()?;
            let ckpt = Checkpoint {
                model: model.snapshot(),
                window,
                total,
                window_start,
            };
            write_checkpoint(
                &run.path,
                "arbiter",
                t,
                &postcard::to_allocvec(&ckpt).expect("checkpoint serialises"),
            )?;
        }
        // Delivery(t) = what round t-d carried (nothing at t = 0). Published as soon as
        // round t-1 is done, in parallel with the world's physics.
        if !last {
            publish_delivery(&publisher, &mut model, t, e, n)?;
            wake_agents
                .notify()
                .map_err(|err| ServiceError::iox("wake agents", err))?;
        }
        // Round t: every agent's priority and payload (at t = steps: acknowledgements).
        let got = Cell::new(0u32);
        waiter.wait_until(
            "arbiter waiting for actions",
            t,
            || {
                while let Some(s) = actions
                    .receive()
                    .map_err(|err| format!("receive actions: {err:?}"))?
                {
                    let h = *s.user_header();
                    let agent = h.agent as usize;
                    if h.last != 0 && h.step == cfg.steps && agent < n {
                        acked.set(acked.get() | 1 << agent);
                        continue;
                    }
                    if h.step != t || agent >= n || s.payload().len() != e {
                        return Err(format!(
                            "action sample of agent {} for step {}, expected step {t}",
                            h.agent, h.step
                        ));
                    }
                    let mut inputs = inputs.borrow_mut();
                    for (env, r) in s.payload().iter().enumerate() {
                        if r.priority >= PRIORITY_LEVELS {
                            return Err(format!(
                                "agent {agent} sent priority {} (3 bits: 0..=7)",
                                r.priority
                            ));
                        }
                        inputs[env][agent] = RoundInput {
                            level: r.priority,
                            payload: r.payload,
                        };
                    }
                    got.set(got.get() | 1 << agent);
                }
                Ok(if last {
                    acked.get() == all_agents
                } else {
                    got.get() == all_agents
                })
            },
            || {
                let have = if last { acked.get() } else { got.get() };
                (0..n)
                    .filter(|i| have & (1 << i) == 0)
                    .map(Role::Agent)
                    .collect()
            },
            last,
        )?;
        if last {
            break;
        }
        // Episode ends at t, from Obs(t): published before any agent could act on step t,
        // so it is (all but always) already here. Nothing in flight may cross into a new
        // episode. (Delivery(t) is already out; the agents drop what it carried from before
        // an episode's start, see agent::input.)
        let have_obs = Cell::new(false);
        waiter.yield_until(
            "arbiter reading observations",
            t,
            || {
                // One sample at a time: the world may already have published Obs(t+1),
                // which stays queued for the next round.
                if let Some(s) = observations
                    .receive()
                    .map_err(|err| format!("receive observations: {err:?}"))?
                {
                    let h = *s.user_header();
                    if h.step != t || s.payload().len() != e * n {
                        return Err(format!(
                            "observation sample for step {} with {} records, expected step {t}",
                            h.step,
                            s.payload().len()
                        ));
                    }
                    for env in 0..e {
                        if s.payload()[env * n].episode_ended() {
                            model.reset(env);
                        }
                    }
                    tracing_episode &= !(t > 0 && s.payload()[0].episode_ended());
                    have_obs.set(true);
                }
                Ok(have_obs.get())
            },
            || vec![Role::World],
        )?;
        for (env, row) in inputs.borrow().iter().enumerate() {
            let report = model.transmit(t, env, &row[..n]);
            if env == 0 && tracing_episode {
                if let Some(w) = trace.as_mut() {
                    for (agent, input) in row[..n].iter().enumerate() {
                        w.row(&format!(
                            "{t},{agent},{},{},{}",
                            input.level,
                            (report.selected >> agent) & 1,
                            report.fallback as u8
                        ))?;
                    }
                }
            }
            window.add(&report);
        }
        if (t + 1) % cfg.output.stats_every == 0 || t + 1 == cfg.steps {
            csv.row(&window.csv_row(window_start, t + 1, e, full_bits))?;
            total.merge(&window);
            window = RadioStats::default();
            window_start = t + 1;
        }
    }
    csv.finish()?;
    if let Some(w) = trace {
        w.finish()?;
    }
    let summary = Summary {
        steps: cfg.steps,
        rounds: total.rounds,
        priority_sent: total.priority_sent,
        priority_lost: total.priority_lost,
        obs_sent: total.obs_sent,
        obs_lost: total.obs_lost,
        receptions: total.receptions,
        fallbacks: total.fallbacks,
        bytes_per_round: total.bytes_per_round(),
        full_bytes_per_round: full_bits as f64 / 8.0,
        saving_vs_full: total.saving_vs_full(full_bits),
    };
    atomic_write(
        &run.file("arbiter_summary.toml"),
        toml::to_string(&summary)
            .expect("summary serialises")
            .as_bytes(),
    )?;
    info!(
        bytes_per_round = format!("{:.3}", summary.bytes_per_round),
        saving_vs_full = format!("{:.4}", summary.saving_vs_full),
        fallbacks = summary.fallbacks,
        "arbiter done"
    );
    Ok(())
}

/// Publishes Delivery(`step`): for each instance, one record per sender.
fn publish_delivery(
    publisher: &iceoryx2::port::publisher::Publisher<
        protocol::services::Ipc,
        [protocol::messages::DeliveryRecord],
        StepHeader,
    >,
    model: &mut NetworkModel,
    step: u64,
    e: usize,
    n: usize,
) -> Result<(), ProcessError> {
    let mut sample = publisher
        .loan_slice(e * n)
        .map_err(|err| ServiceError::iox("loan delivery sample", err))?;
    *sample.user_header_mut() = StepHeader {
        step,
        n_envs: e as u32,
        n_agents: n as u32,
    };
    for (env, chunk) in sample.payload_mut().chunks_mut(n).enumerate() {
        model.deliver(step, env, chunk);
    }
    sample
        .send()
        .map_err(|err| ServiceError::iox("send delivery", err))?;
    Ok(())
}
