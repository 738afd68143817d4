//! One deployment's processes: starting them (each with its log, its exit record and
//! the parent's death signal), watching them with the signals and timers, stopping
//! them in order, and reporting how an attempt ended.

use super::*;

/// One running child.
pub(super) struct Child {
    name: String,
    pid: u32,
}

/// How one attempt (one start of every process) ended.
pub(super) enum Outcome {
    Finished,
    Failed(Vec<String>),
    Interrupted,
}

pub(super) struct Deployment {
    pub(super) out: PathBuf,
    pub(super) bin: PathBuf,
    /// The processes this supervisor starts: every role, or one host's share.
    pub(super) roles: Vec<Role>,
    /// With `[hosts]`: this host's name; its gateway is started beside its roles.
    pub(super) host: Option<String>,
    pub(super) grace: Duration,
    pub(super) lock_fd: i32,
}

impl Deployment {
    /// Appends a row to the CSV `file` of the run folder (its header first, if new).
    pub(super) fn append_row(
        &self,
        file: &str,
        header: &[&str],
        row: &impl serde::Serialize,
    ) -> Result<(), Exit> {
        let path = self.out.join(file);
        protocol::tables::append_csv_row(&path, header, row)
            .map_err(|e| Exit(ExitKind::File, e.to_string()))
    }

    pub(super) fn append(&self, file: &str, line: &str) -> Result<(), Exit> {
        let path = self.out.join(file);
        OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .and_then(|mut f| writeln!(f, "{line}"))
            .map_err(|e| Exit(ExitKind::File, format!("{}: {e}", path.display())))
    }

    /// Starts every process (from `resume`'s step, if any); each log gets a marker line
    /// first, so that a restart reads only this attempt's exit records.
    pub(super) fn start(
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
                .map_err(|e| Exit(ExitKind::File, format!("{}: {e}", log_path.display())))?;
            let _ = writeln!(log, "deploy: attempt {attempt} unix_ms={}", now_ms());
            let err = log
                .try_clone()
                .map_err(|e| Exit(ExitKind::File, format!("{}: {e}", log_path.display())))?;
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
                    ExitKind::Failed,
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
    pub(super) async fn watch(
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
    pub(super) fn interrupt(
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
    pub(super) fn failed_at(&self) -> Option<u64> {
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

    pub(super) fn clean(&self) {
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

pub(super) fn exit_code_of(status: std::process::ExitStatus) -> i32 {
    use std::os::unix::process::ExitStatusExt;
    status
        .code()
        .or_else(|| status.signal().map(|s| 128 + s))
        .unwrap_or(1)
}

pub(super) fn signal_all(children: &HashMap<u32, Child>, sig: i32) {
    for pid in children.keys() {
        // SAFETY: kill(2) on a child this supervisor has not reaped yet.
        unsafe {
            libc::kill(*pid as i32, sig);
        }
    }
}

pub(super) fn last_line(path: &Path) -> String {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.lines().last().map(str::to_string))
        .unwrap_or_default()
}

/// Agent 0's newest progress line (one per update of a learning run).
pub(super) fn newest_progress(log: &Path) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    let line = text.lines().rev().find(|l| l.contains("progress: "))?;
    Some(line[line.find("progress: ")?..].to_string())
}

/// The machine this process runs on, as `starts.csv` records it: host name; CPU model
/// with family, model and stepping (a VM's model name alone may say only "AMD EPYC");
/// the vector extensions libtorch picks its float kernels by (AVX2, AVX-512, FMA);
/// CPUs this process may use; kernel release. "unknown" for what `/proc` does not say.
struct Machine {
    host: String,
    cpu_model: String,
    simd: String,
    cpus: usize,
    kernel: String,
}

/// Reads [`Machine`] from `/proc` (and the CPUs this process may use).
fn this_machine() -> Machine {
    let proc_line = |path: &str| {
        std::fs::read_to_string(path)
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "unknown".into())
    };
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    // The first processor's fields (every core of one machine reports the same).
    let field = |name: &str| {
        cpuinfo
            .lines()
            .take_while(|l| !l.trim().is_empty())
            .filter_map(|l| l.split_once(':'))
            .find(|(key, _)| key.trim() == name)
            .map(|(_, value)| value.trim().to_string())
    };
    let cpu_model = match field("model name") {
        Some(name) => format!(
            "{name} (family {}, model {}, stepping {})",
            field("cpu family").unwrap_or_else(|| "?".into()),
            field("model").unwrap_or_else(|| "?".into()),
            field("stepping").unwrap_or_else(|| "?".into()),
        ),
        None => "unknown".into(),
    };
    let flags = field("flags").unwrap_or_default();
    let simd = ["avx2", "fma", "avx512f", "avx512_bf16"]
        .into_iter()
        .filter(|f| flags.split_whitespace().any(|g| g == *f))
        .collect::<Vec<_>>()
        .join(" ");
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    Machine {
        host: proc_line("/proc/sys/kernel/hostname"),
        cpu_model,
        simd,
        cpus,
        kernel: proc_line("/proc/sys/kernel/osrelease"),
    }
}

impl Deployment {
    /// Records this start in `starts.csv`: when, from which step (0: the beginning), on
    /// what machine and with which float code paths asked for. A resume is bit-identical
    /// only on the same machine (another CPU's float kernels may round differently), so
    /// a reader of a run that went on across machines needs to know which stretch ran
    /// where.
    pub(super) fn record_start(&self, resume: Option<u64>) -> Result<(), Exit> {
        let Machine {
            host,
            cpu_model,
            simd,
            cpus,
            kernel,
        } = this_machine();
        let float_env = FLOAT_ENV
            .iter()
            .filter_map(|name| Some(format!("{name}={}", std::env::var(name).ok()?)))
            .collect::<Vec<_>>()
            .join(" ");
        self.append_row(
            "starts.csv",
            &STARTS_HEADER,
            &(
                now_ms(),
                resume.unwrap_or(0),
                host,
                cpu_model,
                simd,
                cpus,
                kernel,
                float_env,
                env!("CARGO_PKG_VERSION"),
            ),
        )
    }

    /// Records supervised restart `attempt` of `restarts` after the roles `failed`
    /// (the first is the cause) in `restarts.csv` and says so; returns the step it
    /// resumes from (the last common checkpoint; none: from the start).
    pub(super) fn record_restart(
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
    pub(super) fn report(&self, outcome: &Outcome) -> u8 {
        let out = &self.out;
        match outcome {
            Outcome::Interrupted => {
                say(format!("interrupted; outputs so far in {}", out.display()));
                ExitKind::Terminated.code()
            }
            Outcome::Failed(failed) => {
                say(format!(
                    "FAILED: {} (first: {}); logs in {}/logs",
                    failed.join(" "),
                    failed[0],
                    out.display()
                ));
                ExitKind::Failed.code()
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
