//! `pdc-bench [--steps S]`: throughput of whole deployments, and the per-step cost of the
//! IPC round, measured in one run.
//!
//! For each case it runs (1) the same per-step work in one process with no IPC (the
//! processes' own step code: E instances stepped, N random policies acting on their
//! assembled inputs, the network model's deliveries and rounds)
//! and (2) a real deployment through `launch/deploy.sh` (N + 2 processes), and reports
//! both rates and the difference per step: the cost of the IPC round (publish, wake-ups,
//! waits, and the scheduling of N + 2 processes on this machine's cores).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use agent::policy::make_policy;
use agent::process::AgentStep;
use arbiter::process::RadioStep;
use clap::Parser;
use protocol::config::Config;
use protocol::messages::{ActionRecord, DeliveryRecord, ObsRecord};
use world::process::WorldStep;

#[derive(Parser)]
struct Args {
    /// Steps per measurement.
    #[arg(long, default_value_t = 20_000)]
    steps: u64,
    /// Folder for the deployments' run folders.
    #[arg(long, default_value = "runs/bench")]
    out: PathBuf,
}

struct Case {
    name: &'static str,
    config: &'static str,
    n_envs: usize,
}

fn main() {
    let args = Args::parse();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf();
    let cases = [
        Case {
            name: "coverage N=3 E=1",
            config: "coverage-3-priority.toml",
            n_envs: 1,
        },
        Case {
            name: "coverage N=3 E=14",
            config: "coverage-3-priority.toml",
            n_envs: 14,
        },
        Case {
            name: "formation N=8 E=14",
            config: "formation-8-priority.toml",
            n_envs: 14,
        },
    ];
    println!(
        "pdc-bench: random policy, priority method, {} steps per measurement",
        args.steps
    );
    println!(
        "{:<20} {:>14} {:>14} {:>16} {:>14} {:>16}",
        "case", "in-proc st/s", "deploy st/s", "deploy env-st/s", "IPC us/step", "us/step deploy"
    );
    for case in cases {
        let path = root.join("launch/configs").join(case.config);
        let sets = [
            format!("n_envs={}", case.n_envs),
            format!("steps={}", args.steps),
            "policy.kind=\"random\"".to_string(),
        ];
        let config = Config::load(&path, &sets).expect("bench config is valid");
        let in_process = in_process_rate(&config);
        let out = root
            .join(&args.out)
            .join(case.name.replace([' ', '='], "_"));
        let _ = std::fs::remove_dir_all(&out);
        let mut cmd = Command::new(root.join("launch/deploy.sh"));
        cmd.arg(&path).arg("--out").arg(&out);
        for s in &sets {
            cmd.arg("--set").arg(s);
        }
        let status = cmd
            .env("PDC_BIN_DIR", root.join("target/release"))
            .status()
            .expect("deploy.sh runs");
        assert!(status.success(), "deployment {} failed", case.name);
        let summary: toml::Table = std::fs::read_to_string(out.join("world_summary.toml"))
            .unwrap()
            .parse()
            .unwrap();
        let deployed = summary["steps_per_s"].as_float().unwrap();
        let per_step_deploy = 1e6 / deployed;
        let ipc = per_step_deploy - 1e6 / in_process;
        println!(
            "{:<20} {:>14.0} {:>14.0} {:>16.0} {:>14.1} {:>16.1}",
            case.name,
            in_process,
            deployed,
            deployed * case.n_envs as f64,
            ipc,
            per_step_deploy
        );
    }
}

/// Steps per second of the deployment's per-step work done in one process: the real
/// step code of world, arbiter and agents (`process::WorldStep`, `RadioStep`,
/// `AgentStep`), in the order of the step protocol, with the samples in plain buffers.
fn in_process_rate(config: &Config) -> f64 {
    let (n, e) = (config.n_agents, config.n_envs);
    let mut world = WorldStep::new(config);
    let mut radio = RadioStep::new(config);
    let mut agents: Vec<AgentStep> = (0..n)
        .map(|i| AgentStep::new(config, i, make_policy(config, i).expect("scripted policy")))
        .collect();
    let mut obs = vec![ObsRecord::default(); e * n];
    let mut delivery = vec![DeliveryRecord::default(); e * n];
    let mut actions = vec![ActionRecord::default(); e];
    let start = Instant::now();
    for t in 0..config.steps {
        world.observe(&mut obs);
        radio.deliver(t, &mut delivery);
        for (i, agent) in agents.iter_mut().enumerate() {
            agent.take_observation(&obs);
            agent.take_delivery(&delivery);
            if agent.begin_step(t, false) {
                agent.observe();
            }
            agent.act(&mut actions);
            world.take_controls(i, &actions);
            radio.take_action(i, &actions);
        }
        radio.end_episodes(&obs);
        radio
            .round(t, |_, _, _| Ok(()))
            .expect("no report to write");
        world.step(|_| {});
    }
    config.steps as f64 / start.elapsed().as_secs_f64()
}
