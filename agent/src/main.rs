//! `agent --run-dir DIR --id I`: agent I of the deployment in DIR. Each step it reads its
//! observations and what the network delivered, asks its policy for control and
//! priority, and publishes one action sample that world and arbiter both read.

use std::path::PathBuf;
use std::process::ExitCode;

use agent::process::Agent;
use clap::Parser;
use protocol::runtime::{exit_with, init_tracing, RunDir};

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

fn main() -> ExitCode {
    init_tracing();
    let args = Args::parse();
    exit_with(
        RunDir::open(&args.run_dir)
            .and_then(|run| Agent::open(run, args.id, args.resume_step)?.run())
            .map(|_| ()),
    )
}
