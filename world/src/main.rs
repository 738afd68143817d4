//! `world --run-dir DIR`: steps E instances of the configured environment for the
//! deployment in DIR, serving observations to the agents and the arbiter.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use protocol::runtime::{exit_with, init_tracing, RunDir};
use world::process::World;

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

fn main() -> ExitCode {
    init_tracing();
    let args = Args::parse();
    exit_with(
        RunDir::open(&args.run_dir)
            .and_then(|run| World::open(run, args.resume_step)?.run())
            .map(|_| ()),
    )
}
