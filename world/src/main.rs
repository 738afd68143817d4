//! `world --run-dir DIR`: steps E instances of the configured environment for the
//! deployment in DIR, serving observations to the agents and the arbiter.

use std::cell::Cell;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use protocol::messages::{ActionRecord, ObsRecord, StepHeader};
use protocol::peers::{Role, Waiter, WAITING_DIR};
use protocol::runtime::{
    atomic_write, exit_with, init_tracing, read_checkpoint, write_checkpoint, CsvWriter,
    ProcessError, RunDir,
};
use protocol::services::{create_node, ServiceError, Services};
use tracing::info;
use world::VecEnv;

/// Evaluation: instance 0's traced episode is drawn every this many steps
/// (`frames/frame-STEP.svg`, for the animation `pdc-plots animation` makes).
const FRAME_EVERY: u64 = 2;

#[derive(Parser)]
#[command(about = "The world process of a deployment: environments and physics")]
struct Args {
    /// Run folder holding config.toml; outputs are written there.
    #[arg(long)]
    run_dir: PathBuf,
    /// Continue from the world's checkpoint at this step.
    #[arg(long)]
    resume_step: Option<u64>,
}

/// What the world checkpoints: its instances and its episode totals.
#[derive(serde::Serialize, serde::Deserialize)]
struct Checkpoint {
    envs: Vec<u8>,
    n_episodes: u64,
    return_sum: f64,
}

fn main() -> ExitCode {
    init_tracing();
    exit_with(run(Args::parse()))
}

/// Timing of the run, written to `world_summary.toml`.
#[derive(serde::Serialize)]
struct Summary {
    steps: u64,
    n_envs: usize,
    n_agents: usize,
    episodes: u64,
    mean_episode_return: f64,
    wall_s: f64,
    steps_per_s: f64,
    env_steps_per_s: f64,
    physics_s: f64,
    waiting_for_agents_s: f64,
}

fn run(args: Args) -> Result<(), ProcessError> {
    let run = RunDir::open(&args.run_dir)?;
    let cfg = &run.config;
    let (n, e) = (cfg.n_agents, cfg.n_envs);
    let (obs_dim, ctrl_dim) = (cfg.obs_dim(), cfg.control_dim());
    let iox = run.iox_config()?;
    let node = create_node(&iox, &Role::World.node_name())?;
    let services = Services::open(&node, cfg)?;
    let publisher = services.obs_publisher()?;
    let actions = services
        .actions
        .subscriber_builder()
        .create()
        .map_err(|err| ServiceError::iox("action subscriber", err))?;
    let listener = services
        .wake_world
        .listener_builder()
        .create()
        .map_err(|err| ServiceError::iox("world listener", err))?;
    let wake_agents = services
        .wake_agents
        .notifier_builder()
        .create()
        .map_err(|err| ServiceError::iox("agent notifier", err))?;
    let waiter = Waiter::new(&node, &listener, Role::World, cfg)
        .announcing_in(&run.path.join(WAITING_DIR), Role::World);
    waiter.wait_for_deployment("world starting", cfg, || services.all_ports_connected())?;
    info!(
        env = cfg.env.name(),
        n,
        e,
        steps = cfg.steps,
        "world running"
    );

    let mut envs = VecEnv::new(cfg);
    let (mut n_episodes, mut return_sum) = (0u64, 0.0f64);
    let first_step = args.resume_step.unwrap_or(0);
    if let Some(step) = args.resume_step {
        let ckpt: Checkpoint = read_checkpoint(&run.path, "world", step)?;
        envs.restore(&ckpt.envs).map_err(ProcessError::Protocol)?;
        (n_episodes, return_sum) = (ckpt.n_episodes, ckpt.return_sum);
        info!(step, "world resumed from its checkpoint");
    }
    let mut episodes = CsvWriter::resume(
        run.file("episodes.csv"),
        "env,episode,end_step,length,return,terminated,displacement,fallen",
        "end_step",
        |end| end <= first_step,
    )?;
    // Evaluation: instance 0's positions per step of its first episode.
    let mut trace = match cfg.evaluate {
        Some(_) => {
            let mut header = vec!["step".to_string()];
            header.extend(envs.instance(0).trace_columns());
            Some(CsvWriter::create(
                run.file("trace-world.csv"),
                &header.join(","),
            )?)
        }
        None => None,
    };
    let mut tracing_episode = true;
    let mut controls = vec![0.0f32; e * n * ctrl_dim];
    let all_agents = (1u32 << n) - 1;
    let started = Instant::now();
    let (mut physics, mut waiting) = (Duration::ZERO, Duration::ZERO);

    for t in first_step..=cfg.steps {
        if cfg.checkpoint_at(t) && args.resume_step != Some(t) {
            episodes.flush()?;
            let ckpt = Checkpoint {
                envs: envs.snapshot(),
                n_episodes,
                return_sum,
            };
            write_checkpoint(
                &run.path,
                "world",
                t,
                &postcard::to_allocvec(&ckpt).expect("checkpoint serialises"),
            )?;
        }
        if let Some(w) = trace.as_mut() {
            let r = envs.results()[0];
            tracing_episode &= !(t > 0 && (r.terminated || r.truncated));
            if tracing_episode && t < cfg.steps {
                let values: Vec<String> = envs
                    .instance(0)
                    .trace()
                    .iter()
                    .map(|v| format!("{v:.4}"))
                    .collect();
                let mut row = t.to_string();
                for v in values {
                    row.push(',');
                    row.push_str(&v);
                }
                w.row(&row)?;
                if t % FRAME_EVERY == 0 {
                    if let Some(svg) = envs.instance(0).frame_svg(&format!("step {t}")) {
                        let frames = run.path.join("frames");
                        std::fs::create_dir_all(&frames).map_err(|source| ProcessError::Io {
                            path: frames.display().to_string(),
                            source,
                        })?;
                        atomic_write(&frames.join(format!("frame-{t:04}.svg")), svg.as_bytes())?;
                    }
                }
            }
        }
        // Obs(t): local observations, r(t-1), episode ends, own payloads.
        let mut sample = publisher
            .loan_slice(e * n)
            .map_err(|err| ServiceError::iox("loan observation sample", err))?;
        *sample.user_header_mut() = StepHeader {
            step: t,
            n_envs: e as u32,
            n_agents: n as u32,
        };
        let records = sample.payload_mut();
        for (env, result) in envs.results().iter().enumerate() {
            let instance = envs.instance(env);
            for agent in 0..n {
                let r: &mut ObsRecord = &mut records[env * n + agent];
                instance.observe(agent, &mut r.obs[..obs_dim]);
                r.payload = instance.payload(agent);
                r.reward = result.reward;
                r.terminated = result.terminated as u8;
                r.truncated = result.truncated as u8;
            }
        }
        sample
            .send()
            .map_err(|err| ServiceError::iox("send observations", err))?;
        wake_agents
            .notify()
            .map_err(|err| ServiceError::iox("wake agents", err))?;

        // Action(t) of every agent (at t = steps: their acknowledgements).
        let got = Cell::new(0u32);
        let wait_start = Instant::now();
        let last = t == cfg.steps;
        waiter.wait_until(
            "world waiting for actions",
            t,
            || {
                while let Some(s) = actions.receive().map_err(|err| format!("receive actions: {err:?}"))? {
                    let h = *s.user_header();
                    let agent = h.agent as usize;
                    if h.step != t || agent >= n || s.payload().len() != e {
                        return Err(format!(
                            "action sample of agent {} for step {} with {} records, expected step {t} and {e} records",
                            h.agent,
                            h.step,
                            s.payload().len()
                        ));
                    }
                    if !last {
                        copy_controls(s.payload(), agent, n, ctrl_dim, &mut controls)?;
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
        envs.step(&controls, |ep| {
            n_episodes += 1;
            return_sum += ep.episode_return;
            let row = format!(
                "{},{},{},{},{:.6},{},{:.4},{}",
                ep.env,
                ep.episode,
                ep.end_step,
                ep.length,
                ep.episode_return,
                ep.terminated as u8,
                ep.facts.displacement,
                ep.facts.fallen
            );
            // A failed write is reported at finish(); the row is kept in the buffer.
            let _ = episodes.row(&row);
        });
        physics += physics_start.elapsed();
    }
    episodes.finish()?;
    if let Some(w) = trace {
        w.finish()?;
    }
    let wall = started.elapsed().as_secs_f64();
    let summary = Summary {
        steps: cfg.steps,
        n_envs: e,
        n_agents: n,
        episodes: n_episodes,
        mean_episode_return: if n_episodes > 0 {
            return_sum / n_episodes as f64
        } else {
            0.0
        },
        wall_s: wall,
        steps_per_s: (cfg.steps - first_step) as f64 / wall,
        env_steps_per_s: ((cfg.steps - first_step) * e as u64) as f64 / wall,
        physics_s: physics.as_secs_f64(),
        waiting_for_agents_s: waiting.as_secs_f64(),
    };
    atomic_write(
        &run.file("world_summary.toml"),
        toml::to_string(&summary)
            .expect("summary serialises")
            .as_bytes(),
    )?;
    info!(
        steps = cfg.steps,
        wall_s = format!("{wall:.3}"),
        steps_per_s = format!("{:.1}", summary.steps_per_s),
        episodes = n_episodes,
        mean_return = format!("{:.3}", summary.mean_episode_return),
        "world done"
    );
    Ok(())
}

/// Copies one agent's controls into the E × N × C buffer, rejecting non-finite values.
fn copy_controls(
    records: &[ActionRecord],
    agent: usize,
    n: usize,
    c: usize,
    out: &mut [f32],
) -> Result<(), String> {
    for (env, r) in records.iter().enumerate() {
        let dst = &mut out[(env * n + agent) * c..(env * n + agent + 1) * c];
        for (d, &u) in dst.iter_mut().zip(&r.control[..c]) {
            if !u.is_finite() {
                return Err(format!(
                    "agent {agent} sent a non-finite control {u} for instance {env}"
                ));
            }
            *d = u.clamp(-1.0, 1.0);
        }
    }
    Ok(())
}

fn missing(got: u32, n: usize) -> Vec<Role> {
    (0..n)
        .filter(|i| got & (1 << i) == 0)
        .map(Role::Agent)
        .collect()
}
