//! `arbiter --run-dir DIR`: the wireless network of the deployment in DIR. Per step t it
//! hands out Delivery(t) (what round t-d carried), then runs round t on the agents'
//! outputs; Delivery(t+1) leaves at once, while the world steps the physics.

use std::path::PathBuf;
use std::process::ExitCode;

use arbiter::process::Arbiter;
use clap::Parser;
use protocol::runtime::{exit_with, init_tracing, RunDir};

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

fn main() -> ExitCode {
    init_tracing();
    let args = Args::parse();
    exit_with(
        RunDir::open(&args.run_dir)
            .and_then(|run| Arbiter::open(run, args.resume_step)?.run())
            .map(|_| ()),
    )
}
