//! `gateway --run-dir DIR --host NAME`: the gateway of host NAME of the deployment in
//! DIR (its `[hosts]` section), started by `launch/deploy.sh CONFIG --host NAME` beside
//! that host's processes. `gateway stand-in --run-dir DIR --role ROLE` is its own child:
//! the node of a remote role on this host (see the `stand_in` module).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(about = "Mirrors a deployment's services between this host and the others over Zenoh")]
struct Args {
    /// Run folder of this host's share of the deployment (config.toml with [hosts]).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// This host's name in [hosts].
    #[arg(long)]
    host: Option<String>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// The node of remote role ROLE on this host (started by the gateway).
    StandIn {
        #[arg(long)]
        run_dir: PathBuf,
        #[arg(long)]
        role: String,
    },
}

fn main() -> ExitCode {
    protocol::runtime::init_tracing();
    let args = Args::parse();
    if let Some(Command::StandIn { run_dir, role }) = args.command {
        return match gateway::stand_in::run(&run_dir, &role) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("gateway stand-in {role}: {e}");
                ExitCode::from(6)
            }
        };
    }
    let (Some(run_dir), Some(host)) = (args.run_dir, args.host) else {
        eprintln!("gateway: usage: gateway --run-dir DIR --host NAME");
        return ExitCode::from(2);
    };
    match gateway::outbound::run(&run_dir, &host) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            tracing::error!("gateway of host {host}: {}", f.message);
            ExitCode::from(f.code())
        }
    }
}
