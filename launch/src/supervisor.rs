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

fn now_ms() -> u128 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis())
}

fn say(message: impl AsRef<str>) {
    eprintln!("deploy: {}", message.as_ref());
}

/// An error that ends `deployctl run` before or between deployments, with its exit code.
struct Exit(u8, String);

impl From<ProcessError> for Exit {
    fn from(e: ProcessError) -> Self {
        // A config or folder the deployment cannot start from is the caller's error.
        let code = match e.exit_code() {
            7 => 7,
            _ => 2,
        };
        Exit(code, e.to_string())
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
            return 1;
        }
    };
    match runtime.block_on(supervise(request)) {
        Ok(code) => code,
        Err(Exit(code, message)) => {
            say(message);
            code
        }
    }
}

/// Takes the run folder's exclusive lock (flock) before any file in it is touched.
fn lock_folder(out: &Path) -> Result<File, Exit> {
    // An I/O failure (7), as the README's exit codes say, not a bad argument.
    std::fs::create_dir_all(out)
        .map_err(|e| Exit(7, format!("cannot write run folder {}: {e}", out.display())))?;
    let path = out.join(LOCK_FILE);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| Exit(7, format!("{}: {e}", path.display())))?;
    // SAFETY: flock on a file descriptor this function owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let mut holder = String::new();
        let _ = file.read_to_string(&mut holder);
        let holder = holder.trim();
        return Err(Exit(
            2,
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

fn default_out(config: &Path) -> PathBuf {
    let root = std::env::var_os("PDC_ROOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    let stem = config
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy().into_owned());
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    root.join("runs").join(format!(
        "{stem}-{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    ))
}

/// Gregorian date of a day count since 1970-01-01 (Howard Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// One running child.
struct Child {
    name: String,
    pid: u32,
}

/// How one attempt (one start of every process) ended.
enum Outcome {
    Finished,
    Failed(Vec<String>),
    Interrupted,
}

struct Deployment {
    out: PathBuf,
    bin: PathBuf,
    /// The processes this supervisor starts: every role, or one host's share.
    roles: Vec<Role>,
    /// With `[hosts]`: this host's name; its gateway is started beside its roles.
    host: Option<String>,
    grace: Duration,
    lock_fd: i32,
}

impl Deployment {
    /// Appends a row to the CSV `file` of the run folder (its header first, if new).
    fn append_row(
        &self,
        file: &str,
        header: &[&str],
        row: &impl serde::Serialize,
    ) -> Result<(), Exit> {
        let path = self.out.join(file);
        protocol::tables::append_csv_row(&path, header, row).map_err(|e| Exit(7, e.to_string()))
    }

    fn append(&self, file: &str, line: &str) -> Result<(), Exit> {
        let path = self.out.join(file);
        OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .and_then(|mut f| writeln!(f, "{line}"))
            .map_err(|e| Exit(7, format!("{}: {e}", path.display())))
    }

    /// Starts every process (from `resume`'s step, if any); each log gets a marker line
    /// first, so that a restart reads only this attempt's exit records.
    fn start(
        &self,
        attempt: u32,
        resume: Option<u64>,
        reaped: &mut JoinSet<(u32, std::io::Result<std::process::ExitStatus>)>,
    ) -> Result<HashMap<u32, Child>, Exit> {
        let mut roles: Vec<(String, String, Vec<String>)> = self
            .roles
            .iter()
            .map(|role| match role {
                Role::World => ("world".into(), "world".into(), vec![]),
                Role::Arbiter => ("arbiter".into(), "arbiter".into(), vec![]),
                Role::Agent(i) => (
                    role.node_name(),
                    "agent".into(),
                    vec!["--id".into(), i.to_string()],
                ),
            })
            .collect();
        if let Some(host) = &self.host {
            roles.push((
                "gateway".into(),
                "gateway".into(),
                vec!["--host".into(), host.clone()],
            ));
        }
        let mut children = HashMap::new();
        for (name, binary, extra) in roles {
            let log_path = self.out.join("logs").join(format!("{name}.log"));
            let mut log = OpenOptions::new()
                .create(true)
                .append(true)
                .open(&log_path)
                .map_err(|e| Exit(7, format!("{}: {e}", log_path.display())))?;
            let _ = writeln!(log, "deploy: attempt {attempt} unix_ms={}", now_ms());
            let err = log
                .try_clone()
                .map_err(|e| Exit(7, format!("{}: {e}", log_path.display())))?;
            let mut cmd = tokio::process::Command::new(self.bin.join(&binary));
            cmd.arg("--run-dir").arg(&self.out).args(&extra);
            if let (Some(step), false) = (resume, binary == "gateway") {
                cmd.arg("--resume-step").arg(step.to_string());
            }
            cmd.stdin(std::process::Stdio::null())
                .stdout(log)
                .stderr(err)
                .kill_on_drop(false);
            let lock_fd = self.lock_fd;
            // SAFETY: only async-signal-safe calls between fork and exec.
            unsafe {
                cmd.pre_exec(move || {
                    // The supervisor's death stops the child (it exits 130 on SIGTERM).
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                    if libc::getppid() == 1 {
                        libc::raise(libc::SIGTERM); // the supervisor died during the fork
                    }
                    // Default dispositions, whatever the supervisor inherited.
                    libc::signal(libc::SIGINT, libc::SIG_DFL);
                    libc::signal(libc::SIGTERM, libc::SIG_DFL);
                    // Keep the folder's lock open in the child: the folder stays in use
                    // until the last process of the deployment is gone.
                    let flags = libc::fcntl(lock_fd, libc::F_GETFD);
                    libc::fcntl(lock_fd, libc::F_SETFD, flags & !libc::FD_CLOEXEC);
                    Ok(())
                });
            }
            let mut child = cmd.spawn().map_err(|e| {
                Exit(
                    1,
                    format!("cannot start {}: {e}", self.bin.join(&binary).display()),
                )
            })?;
            let pid = child.id().unwrap_or(0);
            self.append("pids", &format!("{name} {pid}"))?;
            reaped.spawn(async move { (pid, child.wait().await) });
            children.insert(pid, Child { name, pid });
        }
        say(format!(
            "{} processes started{}, outputs in {}",
            children.len(),
            self.host.as_ref().map_or(String::new(), |h| format!(
                " on host {h} (its share and its gateway)"
            )),
            self.out.display()
        ));
        Ok(children)
    }

    /// Waits for every child of one attempt; returns how the attempt ended.
    async fn watch(
        &self,
        mut children: HashMap<u32, Child>,
        reaped: &mut JoinSet<(u32, std::io::Result<std::process::ExitStatus>)>,
        sigint: &mut tokio::signal::unix::Signal,
        sigterm: &mut tokio::signal::unix::Signal,
    ) -> Result<Outcome, Exit> {
        let mut failed: Vec<String> = Vec::new();
        let mut interrupted = false;
        let mut progress = tokio::time::interval(Duration::from_secs(5));
        progress.tick().await;
        let mut last_progress = String::new();
        // After a failure: TERM the rest at `grace`, KILL 5 s later.
        let mut term_at: Option<tokio::time::Instant> = None;
        let mut kill_at: Option<tokio::time::Instant> = None;
        // Whether the KILL of whoever outlived its TERM by 5 s has gone out.
        let mut killed = false;
        let far = tokio::time::Instant::now() + Duration::from_secs(86_400 * 365);
        while !children.is_empty() {
            tokio::select! {
                Some(joined) = reaped.join_next() => {
                    let Ok((pid, status)) = joined else { continue };
                    let Some(child) = children.remove(&pid) else { continue };
                    let code = match status {
                        Ok(s) => exit_code_of(s),
                        Err(_) => 1,
                    };
                    self.append_row("processes.csv", &PROCESSES_HEADER, &(&child.name, child.pid, code, now_ms()))?;
                    if killed && code == 128 + libc::SIGKILL {
                        say(format!(
                            "{} (pid {}) did not stop within 5 s of SIGTERM: killed",
                            child.name, child.pid
                        ));
                    } else if code != 0 && !interrupted {
                        if code > 128 {
                            say(format!("{} (pid {}) was killed by signal {}", child.name, child.pid, code - 128));
                        } else {
                            say(format!(
                                "{} (pid {}) failed with exit code {code}: {}",
                                child.name, child.pid, last_line(&self.out.join("logs").join(format!("{}.log", child.name)))
                            ));
                        }
                        if failed.is_empty() && !children.is_empty() {
                            term_at = Some(tokio::time::Instant::now() + self.grace);
                        }
                        failed.push(child.name.clone());
                    }
                }
                _ = sigint.recv() => interrupted = self.interrupt(&children, interrupted, &mut kill_at),
                _ = sigterm.recv() => interrupted = self.interrupt(&children, interrupted, &mut kill_at),
                _ = tokio::time::sleep_until(term_at.unwrap_or(far)), if term_at.is_some() => {
                    term_at = None;
                    signal_all(&children, libc::SIGTERM);
                    kill_at = Some(tokio::time::Instant::now() + Duration::from_secs(5));
                }
                _ = tokio::time::sleep_until(kill_at.unwrap_or(far)), if kill_at.is_some() => {
                    kill_at = None;
                    killed = true;
                    signal_all(&children, libc::SIGKILL);
                }
                _ = progress.tick() => {
                    if let Some(line) = newest_progress(&self.out.join("logs/agent-0.log")) {
                        if line != last_progress {
                            say(&line);
                            last_progress = line;
                        }
                    }
                }
            }
        }
        Ok(if interrupted {
            Outcome::Interrupted
        } else if failed.is_empty() {
            Outcome::Finished
        } else {
            Outcome::Failed(failed)
        })
    }

    /// SIGINT/SIGTERM: TERM every child now, KILL whoever is left 5 s later.
    fn interrupt(
        &self,
        children: &HashMap<u32, Child>,
        already: bool,
        kill_at: &mut Option<tokio::time::Instant>,
    ) -> bool {
        if !already {
            say("interrupted, stopping all processes");
            signal_all(children, libc::SIGTERM);
            *kill_at = Some(tokio::time::Instant::now() + Duration::from_secs(5));
        }
        true
    }

    /// The largest "at step S" of this attempt's exit records (the step a failure came at).
    fn failed_at(&self) -> Option<u64> {
        self.roles
            .iter()
            .map(|r| r.node_name())
            .collect::<Vec<_>>()
            .iter()
            .filter_map(|name| {
                let text =
                    std::fs::read_to_string(self.out.join("logs").join(format!("{name}.log")))
                        .ok()?;
                let attempt = text.rsplit("deploy: attempt ").next()?;
                attempt
                    .lines()
                    .filter(|l| l.contains("ERROR"))
                    .filter_map(|l| {
                        let rest = &l[l.find("at step ")? + "at step ".len()..];
                        rest.split(|c: char| !c.is_ascii_digit())
                            .next()?
                            .parse()
                            .ok()
                    })
                    .next_back()
            })
            .max()
    }

    fn clean(&self) {
        match crate::clean::clean(&self.out, true) {
            Ok(r) if r.dead_nodes_cleaned > 0 || !r.leftovers_removed.is_empty() => eprintln!(
                "deployctl clean: {} dead node(s) cleaned, {} leftover file(s) removed",
                r.dead_nodes_cleaned,
                r.leftovers_removed.len()
            ),
            Ok(_) => {}
            Err(e) => say(format!("cleaning {}: {e}", self.out.display())),
        }
    }
}

fn exit_code_of(status: std::process::ExitStatus) -> i32 {
    use std::os::unix::process::ExitStatusExt;
    status
        .code()
        .or_else(|| status.signal().map(|s| 128 + s))
        .unwrap_or(1)
}

fn signal_all(children: &HashMap<u32, Child>, sig: i32) {
    for pid in children.keys() {
        // SAFETY: kill(2) on a child this supervisor has not reaped yet.
        unsafe {
            libc::kill(*pid as i32, sig);
        }
    }
}

fn last_line(path: &Path) -> String {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.lines().last().map(str::to_string))
        .unwrap_or_default()
}

/// Agent 0's newest progress line (one per update of a learning run).
fn newest_progress(log: &Path) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    let line = text.lines().rev().find(|l| l.contains("progress: "))?;
    Some(line[line.find("progress: ")?..].to_string())
}

async fn supervise(request: RunRequest) -> Result<u8, Exit> {
    // Signals first: an interrupt during the start-up is an interrupt too.
    let mut sigint = signal(SignalKind::interrupt())
        .map_err(|e| Exit(1, format!("cannot handle SIGINT: {e}")))?;
    let mut sigterm = signal(SignalKind::terminate())
        .map_err(|e| Exit(1, format!("cannot handle SIGTERM: {e}")))?;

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
        _ => return Err(Exit(2, "--resume needs the run folder".into())),
    };
    // Refused before the folder is read: whatever checkpoints it holds, a host cannot
    // resume on its own.
    if request.resume && request.host.is_some() {
        return Err(Exit(
            2,
            "--resume with --host: a deployment across hosts cannot resume yet (every host would have to agree on one checkpoint step); start it again".into(),
        ));
    }
    if request.resume && !request.overrides.is_empty() {
        return Err(Exit(
            2,
            "--resume takes no --set: the run continues with its own config".into(),
        ));
    }
    if let Some(config) = request.config.as_ref().filter(|_| !request.resume) {
        if !config.is_file() {
            return Err(Exit(
                2,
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
            2,
            format!(
                "the config places its processes on hosts {}: start each host's share with --host NAME",
                hosts()
            ),
        )),
        (Some(host), true) => Err(Exit(
            2,
            format!("--host {host}: the config has no [hosts] section (a deployment on one machine needs no --host)"),
        )),
        (Some(host), false) => config.roles_on(host).ok_or_else(|| {
            Exit(
                2,
                format!("--host {host}: no such host in [hosts] (hosts: {})", hosts()),
            )
        }),
    }
}

/// Cleans what a crashed earlier run in folder `out` left behind and lays out what
/// this one writes first: the iceoryx2 config for observers (its path returned), the
/// pid list, `processes.csv`'s header, `logs/`.
fn lay_out_folder(out: &Path) -> Result<PathBuf, Exit> {
    crate::clean::clean(out, false).map_err(|e| Exit(1, e.to_string()))?;
    let iox_config = protocol::services::write_iox_config_file(out)?;
    std::fs::write(out.join("pids"), "").map_err(|e| Exit(7, format!("pids: {e}")))?;
    let processes = out.join("processes.csv");
    let header = csv_bytes(&PROCESSES_HEADER, std::iter::empty::<()>())
        .map_err(|e| Exit(7, format!("processes.csv: {e}")))?;
    std::fs::write(&processes, header).map_err(|e| Exit(7, format!("processes.csv: {e}")))?;
    std::fs::create_dir_all(out.join("logs")).map_err(|e| Exit(7, format!("logs: {e}")))?;
    Ok(iox_config)
}

impl Deployment {
    /// Records supervised restart `attempt` of `restarts` after the roles `failed`
    /// (the first is the cause) in `restarts.csv` and says so; returns the step it
    /// resumes from (the last common checkpoint; none: from the start).
    fn record_restart(
        &self,
        attempt: u32,
        restarts: u32,
        failed: &[String],
    ) -> Result<Option<u64>, Exit> {
        let out = &self.out;
        let failed_at = self.failed_at();
        let step = crate::prepare::resume_step(out).ok();
        let from = step.unwrap_or(0);
        let lost = failed_at.map_or("?".to_string(), |at| at.saturating_sub(from).to_string());
        let code = protocol::tables::read_csv(&out.join("processes.csv"))
            .ok()
            .and_then(|(header, rows)| {
                let col = header.iter().position(|c| c == "exit_code")?;
                let row = rows
                    .iter()
                    .rev()
                    .find(|r| r.get(0) == Some(failed[0].as_str()))?;
                row.get(col).map(str::to_string)
            })
            .unwrap_or_else(|| "?".into());
        let cause = format!("{} exit code {code}", failed[0]);
        self.append_row(
            "restarts.csv",
            &[
                "restart",
                "cause",
                "failed_at_step",
                "resumed_from_step",
                "steps_lost",
                "unix_ms",
            ],
            &(attempt, &cause, failed_at, from, &lost, now_ms()),
        )?;
        say(format!(
            "restart {attempt}/{restarts} after {cause} (failed: {}): resuming from step {from}, {lost} step(s) lost",
            failed.join(" ")
        ));
        Ok(step)
    }

    /// Says how the deployment ended; its exit code (130, 1 or 0).
    fn report(&self, outcome: &Outcome) -> u8 {
        let out = &self.out;
        match outcome {
            Outcome::Interrupted => {
                say(format!("interrupted; outputs so far in {}", out.display()));
                130
            }
            Outcome::Failed(failed) => {
                say(format!(
                    "FAILED: {} (first: {}); logs in {}/logs",
                    failed.join(" "),
                    failed[0],
                    out.display()
                ));
                1
            }
            Outcome::Finished => {
                say(format!(
                    "all {} processes finished; outputs in {}",
                    self.roles.len() + self.host.is_some() as usize,
                    out.display()
                ));
                0
            }
        }
    }
}

#[cfg(test)]
mod tests;
