//! `deployctl run`: the supervisor of one deployment (what `launch/deploy.sh` runs).
//!
//! It validates the config, takes the run folder's lock, starts `world`, `arbiter` and
//! `agent --id i` for i in 0..N, reaps them, and owns every exit path:
//!
//! - a process fails: the others get `PDC_GRACE_S` (3 s) to notice and exit naming it,
//!   then are stopped (TERM, KILL 5 s later); with `supervise.restarts = K` the
//!   deployment is started again from the last common checkpoint, up to K times;
//! - SIGINT or SIGTERM: everything is stopped and cleaned, exit 130 (its own handlers,
//!   so this holds even when it was started with SIGINT ignored, as `&` in a script does);
//! - the supervisor itself dies (kill -9): every child gets SIGTERM from the kernel
//!   (`PR_SET_PDEATHSIG`) and exits on its own within a liveness poll, its iceoryx2
//!   resources released; the folder's lock is inherited by the children, so a new
//!   deployment into it waits until they are gone.
//!
//! Tokio drives the child processes, the two signals and the timers in one `select!`.
//! Exit codes: 0 all processes succeeded, 1 a process failed (named), 2 bad arguments or
//! config, a folder in use, 7 I/O, 130 interrupted.

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::signal::unix::{signal, SignalKind};
use tokio::task::JoinSet;

use protocol::error::ExitKind;
use protocol::peers::Role;
use protocol::runtime::{ProcessError, RunDir};
use protocol::tables::csv_bytes;

/// What `deployctl run` was asked to do (the arguments of `deploy.sh`).
#[derive(Debug, Clone)]
pub struct RunRequest {
    /// A config to start from, or `None` with `resume`.
    pub config: Option<PathBuf>,
    pub out: Option<PathBuf>,
    pub overrides: Vec<String>,
    /// Continue the run in `out` from its last common checkpoint.
    pub resume: bool,
    /// The host of `[hosts]` whose share (and gateway) to start; None: one host, all.
    pub host: Option<String>,
}

/// The lock file in every run folder (holds the supervisor's pid).
pub const LOCK_FILE: &str = ".deploy.lock";
/// Columns of `processes.csv`: a row per process that ended.
const PROCESSES_HEADER: [&str; 4] = ["name", "pid", "exit_code", "ended_unix_ms"];
/// Columns of `starts.csv`: a row per start of the deployment (fresh or `--resume`).
const STARTS_HEADER: [&str; 9] = [
    "unix_ms",
    "from_step",
    "host",
    "cpu_model",
    "simd",
    "cpus",
    "kernel",
    "float_env",
    "deployctl_version",
];
/// The environment variables that choose libtorch's float code paths (MKL's branch,
/// ATen's vector kernels): `starts.csv` records those set, since they change a run's
/// numbers as a CPU does (`results/cross-machine/REPORT.md`).
const FLOAT_ENV: [&str; 2] = ["MKL_CBWR", "ATEN_CPU_CAPABILITY"];

fn now_ms() -> u128 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis())
}

fn say(message: impl AsRef<str>) {
    eprintln!("deploy: {}", message.as_ref());
}

/// An error that ends `deployctl run` before or between deployments: its kind (the exit
/// code) and what happened.
struct Exit(ExitKind, String);

impl From<ProcessError> for Exit {
    fn from(e: ProcessError) -> Self {
        // A config or folder the deployment cannot start from is the caller's error.
        let kind = match e.kind() {
            ExitKind::File => ExitKind::File,
            _ => ExitKind::Config,
        };
        Exit(kind, e.to_string())
    }
}

/// Runs one deployment to its end; returns the process exit code.
pub fn run(request: RunRequest) -> u8 {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            say(format!("cannot start the supervisor's runtime: {e}"));
            return ExitKind::Failed.code();
        }
    };
    match runtime.block_on(supervise(request)) {
        Ok(code) => code,
        Err(Exit(kind, message)) => {
            say(message);
            kind.code()
        }
    }
}

/// Takes the run folder's exclusive lock (flock) before any file in it is touched.
fn lock_folder(out: &Path) -> Result<File, Exit> {
    // An I/O failure (7), as the README's exit codes say, not a bad argument.
    std::fs::create_dir_all(out).map_err(|e| {
        Exit(
            ExitKind::File,
            format!("cannot write run folder {}: {e}", out.display()),
        )
    })?;
    let path = out.join(LOCK_FILE);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| Exit(ExitKind::File, format!("{}: {e}", path.display())))?;
    // SAFETY: flock on a file descriptor this function owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let mut holder = String::new();
        let _ = file.read_to_string(&mut holder);
        let holder = holder.trim();
        return Err(Exit(
            ExitKind::Config,
            format!(
                "run folder {} in use by pid {}",
                out.display(),
                if holder.is_empty() { "?" } else { holder }
            ),
        ));
    }
    let _ = file.set_len(0);
    let _ = file.rewind();
    let _ = writeln!(file, "{}", std::process::id());
    Ok(file)
}

/// Where `world`, `arbiter` and `agent` are: `PDC_BIN_DIR`, else beside this binary.
fn bin_dir() -> PathBuf {
    std::env::var_os("PDC_BIN_DIR")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::current_exe()
                .ok()?
                .parent()
                .map(Path::to_path_buf)
        })
        .unwrap_or_else(|| PathBuf::from("."))
}

/// The run folder of a deployment of `config` given no `--out`:
/// `$PDC_ROOT/runs/STEM-YYYYMMDD-HHMMSS` (UTC, now).
pub fn default_out(config: &Path) -> PathBuf {
    let root = std::env::var_os("PDC_ROOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    let stem = config
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy().into_owned());
    let now = chrono::Utc::now().format("%Y%m%d-%H%M%S");
    root.join("runs").join(format!("{stem}-{now}"))
}

async fn supervise(request: RunRequest) -> Result<u8, Exit> {
    // Signals first: an interrupt during the start-up is an interrupt too.
    let mut sigint = signal(SignalKind::interrupt())
        .map_err(|e| Exit(ExitKind::Failed, format!("cannot handle SIGINT: {e}")))?;
    let mut sigterm = signal(SignalKind::terminate())
        .map_err(|e| Exit(ExitKind::Failed, format!("cannot handle SIGTERM: {e}")))?;

    let out = run_folder(&request)?;
    let lock = lock_folder(&out)?;
    let mut resume = None;
    let config = if request.resume {
        let step = crate::prepare::resume_step(&out)?;
        say(format!("resuming {} from step {step}", out.display()));
        resume = Some(step);
        RunDir::open(&out)?.config
    } else {
        crate::prepare::prepare(request.config.as_ref().unwrap(), &out, &request.overrides)?
    };
    let roles = roles_here(&config, request.host.as_deref())?;
    let out = std::fs::canonicalize(&out).unwrap_or(out);
    let deployment = Deployment {
        bin: bin_dir(),
        roles,
        host: request.host.clone(),
        grace: Duration::from_secs_f64(
            std::env::var("PDC_GRACE_S")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(3.0),
        ),
        lock_fd: lock.as_raw_fd(),
        out,
    };
    let out = &deployment.out;
    let iox_config = lay_out_folder(out)?;
    deployment.record_start(resume)?;

    let restarts = config.supervise.restarts;
    let mut reaped = JoinSet::new();
    let mut attempt = 1;
    let mut children = deployment.start(attempt, resume, &mut reaped)?;
    say(format!(
        "observers attach with the iceoryx2 config {} (launch/observe.py {})",
        iox_config.display(),
        out.display()
    ));
    let outcome = loop {
        let outcome = deployment
            .watch(children, &mut reaped, &mut sigint, &mut sigterm)
            .await?;
        let Outcome::Failed(failed) = &outcome else {
            break outcome;
        };
        if attempt > restarts {
            break outcome;
        }
        // Supervised restart: everything has stopped; clean and start again from the
        // last common checkpoint (a resume is bit-identical to an uninterrupted run).
        deployment.clean();
        let step = deployment.record_restart(attempt, restarts, failed)?;
        attempt += 1;
        children = deployment.start(attempt, step, &mut reaped)?;
    };
    deployment.clean();
    drop(lock);
    Ok(deployment.report(&outcome))
}

/// The run folder a request names, after the refusals that need no folder (exit 2).
fn run_folder(request: &RunRequest) -> Result<PathBuf, Exit> {
    let out = match (&request.config, &request.out, request.resume) {
        (_, Some(out), _) => out.clone(),
        (Some(config), None, false) => default_out(config),
        _ => {
            return Err(Exit(
                ExitKind::Config,
                "--resume needs the run folder".into(),
            ))
        }
    };
    // Refused before the folder is read: whatever checkpoints it holds, a host cannot
    // resume on its own.
    if request.resume && request.host.is_some() {
        return Err(Exit(
            ExitKind::Config,
            "--resume with --host: a deployment across hosts cannot resume yet (every host would have to agree on one checkpoint step); start it again".into(),
        ));
    }
    if request.resume && !request.overrides.is_empty() {
        return Err(Exit(
            ExitKind::Config,
            "--resume takes no --set: the run continues with its own config".into(),
        ));
    }
    if let Some(config) = request.config.as_ref().filter(|_| !request.resume) {
        if !config.is_file() {
            return Err(Exit(
                ExitKind::Config,
                format!("config file not found: {}", config.display()),
            ));
        }
    }
    Ok(out)
}

/// The roles this supervisor starts: every role on one machine, or host `host`'s share
/// of a config with `[hosts]` (exit 2 where config and `--host` disagree).
fn roles_here(config: &protocol::Config, host: Option<&str>) -> Result<Vec<Role>, Exit> {
    let hosts = || config.hosts.keys().cloned().collect::<Vec<_>>().join(", ");
    match (host, config.hosts.is_empty()) {
        (None, true) => Ok(Role::all(config.n_agents)),
        (None, false) => Err(Exit(
            ExitKind::Config,
            format!(
                "the config places its processes on hosts {}: start each host's share with --host NAME",
                hosts()
            ),
        )),
        (Some(host), true) => Err(Exit(
            ExitKind::Config,
            format!("--host {host}: the config has no [hosts] section (a deployment on one machine needs no --host)"),
        )),
        (Some(host), false) => config.roles_on(host).ok_or_else(|| {
            Exit(
                ExitKind::Config,
                format!("--host {host}: no such host in [hosts] (hosts: {})", hosts()),
            )
        }),
    }
}

/// Cleans what a crashed earlier run in folder `out` left behind and lays out what
/// this one writes first: the iceoryx2 config for observers (its path returned), the
/// pid list, `processes.csv`'s header, `logs/`.
fn lay_out_folder(out: &Path) -> Result<PathBuf, Exit> {
    crate::clean::clean(out, false).map_err(|e| Exit(ExitKind::Failed, e.to_string()))?;
    let iox_config = protocol::services::write_iox_config_file(out)?;
    std::fs::write(out.join("pids"), "").map_err(|e| Exit(ExitKind::File, format!("pids: {e}")))?;
    let processes = out.join("processes.csv");
    let header = csv_bytes(&PROCESSES_HEADER, std::iter::empty::<()>())
        .map_err(|e| Exit(ExitKind::File, format!("processes.csv: {e}")))?;
    std::fs::write(&processes, header)
        .map_err(|e| Exit(ExitKind::File, format!("processes.csv: {e}")))?;
    std::fs::create_dir_all(out.join("logs"))
        .map_err(|e| Exit(ExitKind::File, format!("logs: {e}")))?;
    Ok(iox_config)
}

mod deployment;
use deployment::{Deployment, Outcome};

#[cfg(test)]
mod tests;
