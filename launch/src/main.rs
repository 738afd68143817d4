//! `deployctl`: the small Rust helper of the launcher scripts.
//!
//! - `deployctl prepare CONFIG --out DIR [--set k=v ...]`: validate and write DIR/config.toml;
//!   prints N (the number of agents) on stdout for the script.
//! - `deployctl resume-step --run-dir DIR`: the step `deploy.sh --resume` continues from.
//! - `deployctl clean --run-dir DIR [--force]`: clean what the deployment left behind.
//!
//! Exit codes: 0 ok, 2 invalid config, 7 I/O, 1 otherwise.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use protocol::runtime::init_tracing;

#[derive(Parser)]
#[command(about = "Launcher helper: prepare run folders, clean up deployments")]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate CONFIG (with overrides) and write the run folder.
    Prepare {
        config: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// key=value overrides, e.g. network.p_loss=0.5 (repeatable).
        #[arg(long = "set")]
        overrides: Vec<String>,
    },
    /// Print the latest step at which every process of the run in DIR has a checkpoint.
    ResumeStep {
        #[arg(long)]
        run_dir: PathBuf,
    },
    /// Remove the deployment's stale iceoryx2 resources.
    Clean {
        #[arg(long)]
        run_dir: PathBuf,
        /// Also delete any file still named with the deployment's prefix.
        #[arg(long)]
        force: bool,
    },
}

fn main() -> ExitCode {
    init_tracing();
    let result = match Args::parse().command {
        Command::Prepare {
            config,
            out,
            overrides,
        } => {
            launch::prepare::prepare(&config, &out, &overrides).map(|c| println!("{}", c.n_agents))
        }
        Command::ResumeStep { run_dir } => {
            launch::prepare::resume_step(&run_dir).map(|s| println!("{s}"))
        }
        Command::Clean { run_dir, force } => launch::clean::clean(&run_dir, force).map(|r| {
            if r.dead_nodes_cleaned > 0 || !r.leftovers_removed.is_empty() {
                eprintln!(
                    "deployctl clean: {} dead node(s) cleaned, {} leftover file(s) removed",
                    r.dead_nodes_cleaned,
                    r.leftovers_removed.len()
                );
                for path in &r.leftovers_removed {
                    tracing::debug!("removed {}", path.display());
                }
            }
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("deployctl: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
