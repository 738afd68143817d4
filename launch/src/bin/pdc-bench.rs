//! `pdc-bench [--steps S]`: throughput of whole deployments, and the per-step cost of the
//! IPC round, measured in one run.
//!
//! For each case it runs (1) the same per-step work in one process with no IPC (E
//! instances stepped, N random policies, inputs assembled, the network model's rounds)
//! and (2) a real deployment through `launch/deploy.sh` (N + 2 processes), and reports
//! both rates and the difference per step: the cost of the IPC round (publish, wake-ups,
//! waits, and the scheduling of N + 2 processes on this machine's cores).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use agent::input::assemble;
use agent::policy::{Layout, Policy, RandomPolicy};
use arbiter::{NetworkModel, RoundInput};
use clap::Parser;
use protocol::config::Config;
use protocol::limits::MAX_AGENTS;
use protocol::messages::DeliveryRecord;
use protocol::priority::quantise3;
use world::VecEnv;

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

/// Steps per second of the deployment's per-step work done in one process.
fn in_process_rate(config: &Config) -> f64 {
    let (n, e) = (config.n_agents, config.n_envs);
    let layout = Layout::of(config);
    let (obs_dim, ctrl, in_dim) = (layout.obs_dim, layout.control_dim, layout.input_dim());
    let mut envs = VecEnv::new(config);
    let mut policies: Vec<RandomPolicy> = (0..n)
        .map(|i| RandomPolicy::new(layout, i as u64))
        .collect();
    let mut model = NetworkModel::new(
        n,
        e,
        config.method,
        config.slots,
        config.network_schedule(),
        7,
    );
    let mut delivered = vec![DeliveryRecord::default(); e * n];
    let mut inputs = vec![0.0f32; e * in_dim];
    let mut obs = vec![0.0f32; obs_dim];
    let mut controls_one = vec![0.0f32; e * ctrl];
    let mut priorities = vec![0.0f32; e];
    let mut controls = vec![0.0f32; e * n * ctrl];
    let mut rounds = vec![[RoundInput::default(); MAX_AGENTS]; e];
    let start = Instant::now();
    for t in 0..config.steps {
        for (env, chunk) in delivered.chunks_mut(n).enumerate() {
            if envs.results()[env].terminated || envs.results()[env].truncated {
                model.reset(env);
            }
            model.deliver(t, env, chunk);
        }
        for (i, policy) in policies.iter_mut().enumerate() {
            for env in 0..e {
                let instance = envs.instance(env);
                instance.observe(i, &mut obs);
                assemble(
                    i,
                    &obs,
                    &instance.payload(i),
                    &delivered[env * n..(env + 1) * n],
                    &mut inputs[env * in_dim..(env + 1) * in_dim],
                );
            }
            policy.act(&inputs, &mut controls_one, &mut priorities);
            for env in 0..e {
                controls[(env * n + i) * ctrl..(env * n + i + 1) * ctrl]
                    .copy_from_slice(&controls_one[env * ctrl..(env + 1) * ctrl]);
                rounds[env][i] = RoundInput {
                    level: quantise3(priorities[env]),
                    payload: envs.instance(env).payload(i),
                };
            }
        }
        for (env, r) in rounds.iter().enumerate() {
            model.transmit(t, env, &r[..n]);
        }
        envs.step(&controls, |_| {});
    }
    config.steps as f64 / start.elapsed().as_secs_f64()
}
