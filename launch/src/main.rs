//! `deployctl`: the small Rust helper of the launcher scripts.
//!
//! - `deployctl run CONFIG [--out DIR] [--set k=v ...] [--host NAME]` / `deployctl run --resume DIR`:
//!   supervise one deployment (with `--host`, one host's share and its gateway) (what `launch/deploy.sh` runs; see `launch::supervisor`).
//! - `deployctl prepare CONFIG --out DIR [--set k=v ...]`: validate and write DIR/config.toml;
//!   prints N (the number of agents) on stdout for the script.
//! - `deployctl resume-step --run-dir DIR`: the step `deploy.sh --resume` continues from.
//! - `deployctl clean --run-dir DIR [--force]`: clean what the deployment left behind.
//! - `deployctl iox-config --run-dir DIR`: write DIR/iceoryx2.toml, the deployment's
//!   iceoryx2 config for outside observers; prints its path.
//! - `deployctl prepare-eval RUN --episodes M [--checkpoint S] [--seed S] [--out DIR]`:
//!   write an evaluation folder for a trained run; prints its path.
//! - `deployctl eval-report DIR`: `eval.csv` and `trace.csv` of a finished evaluation.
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
    /// Start, watch and stop one deployment (launch/deploy.sh's arguments).
    Run {
        config: Option<PathBuf>,
        #[arg(long)]
        out: Option<PathBuf>,
        /// key=value overrides, e.g. network.p_loss=0.5 (repeatable).
        #[arg(long = "set")]
        overrides: Vec<String>,
        /// Continue the run in DIR from the last step every process checkpointed.
        #[arg(long, conflicts_with_all = ["config", "out"])]
        resume: Option<PathBuf>,
        /// With [hosts]: start this host's share of the deployment and its gateway.
        #[arg(long)]
        host: Option<String>,
    },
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
    /// Write the evaluation folder of a trained run; prints its path.
    PrepareEval {
        run_dir: PathBuf,
        #[arg(long, default_value_t = 10)]
        episodes: u64,
        /// Checkpoint step (default: the last one every process has).
        #[arg(long)]
        checkpoint: Option<u64>,
        /// Master seed of the evaluation (default: the trained run's).
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Write eval.csv and trace.csv of a finished evaluation folder.
    EvalReport { dir: PathBuf },
    /// Write DIR/iceoryx2.toml, the deployment's iceoryx2 config (its prefix) for outside
    /// observers; prints its path.
    IoxConfig {
        #[arg(long)]
        run_dir: PathBuf,
    },
    /// Print the run folder a deployment of CONFIG given no --out would use.
    DefaultOut { config: PathBuf },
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
        Command::Run {
            config,
            out,
            overrides,
            resume,
            host,
        } => {
            if config.is_none() && resume.is_none() {
                eprintln!("deploy: usage: launch/deploy.sh CONFIG [--out DIR] [--set key=value ...] | --resume DIR");
                return ExitCode::from(2);
            }
            return ExitCode::from(launch::supervisor::run(launch::supervisor::RunRequest {
                config,
                out: resume.clone().or(out),
                overrides,
                resume: resume.is_some(),
                host,
            }));
        }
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
        Command::PrepareEval {
            run_dir,
            episodes,
            checkpoint,
            seed,
            out,
        } => launch::evaluate::prepare(&run_dir, episodes, checkpoint, seed, out.as_deref())
            .map(|dir| println!("{}", dir.display())),
        Command::EvalReport { dir } => launch::evaluate::report(&dir).map(|(k, mean)| {
            eprintln!(
                "deployctl: {k} episodes, mean return {mean:.3}; {}",
                dir.join("eval.csv").display()
            )
        }),
        Command::IoxConfig { run_dir } => protocol::services::write_iox_config_file(&run_dir)
            .map(|path| println!("{}", path.display())),
        Command::DefaultOut { config } => {
            println!("{}", launch::supervisor::default_out(&config).display());
            Ok(())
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
