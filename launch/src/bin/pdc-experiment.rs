//! `pdc-experiment EXPERIMENT.toml [--jobs J] [--set key=value ...]`: runs an
//! experiment's grid, J deployments at a time (`launch/experiment.sh` is its entry
//! point). Finished runs are skipped, interrupted ones resume from their last common
//! checkpoint, so killing the runner (Ctrl-C, or kill -9) and starting it again loses
//! at most one checkpoint interval per run.
//!
//! `--slurm` writes job-array scripts instead (one task per run, `--task I` runs one);
//! `--list` prints each run's state. Exit codes: 0 every run finished, 1 a run failed,
//! 2 bad experiment or arguments (or another runner holds it), 130 interrupted.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::os::unix::io::AsRawFd;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Parser;
use launch::experiment::{self, Experiment, RunSpec, RunState};

#[derive(Parser)]
#[command(about = "Run an experiment: configs x seeds, a few deployments at a time")]
struct Args {
    /// The experiment file (launch/experiments/*.toml).
    experiment: PathBuf,
    /// Deployments at a time; default: the machine's cores / 2, at least 1.
    #[arg(long)]
    jobs: Option<usize>,
    /// key=value override for every run, after the experiment's own (repeatable).
    #[arg(long = "set")]
    overrides: Vec<String>,
    /// Where experiment folders go (runs/NAME/...).
    #[arg(long, default_value = "runs")]
    runs_root: PathBuf,
    /// Only run the run with this index (a Slurm array task).
    #[arg(long)]
    task: Option<usize>,
    /// Write Slurm job-array scripts and a `submit.sh` that submits them into the
    /// experiment folder; run nothing.
    #[arg(long)]
    slurm: bool,
    /// With --slurm: a shell command `submit.sh` submits as one more job, once every
    /// array task finished (e.g. the evaluation and figures).
    #[arg(long, requires = "slurm")]
    then: Option<String>,
    /// Print every run's state and progress; run nothing.
    #[arg(long)]
    list: bool,
    /// Print the folder of every finished run in the experiment's folder, one per line
    /// (its own and those of experiment files of the same name); run nothing.
    #[arg(long)]
    finished: bool,
    /// The deployment script.
    #[arg(long, default_value = "launch/deploy.sh")]
    deploy: PathBuf,
    /// Seconds between progress lines.
    #[arg(long, default_value_t = 10.0)]
    progress_every: f64,
}

fn main() -> ExitCode {
    protocol::runtime::init_tracing();
    let args = Args::parse();
    match run(&args) {
        Ok(code) => ExitCode::from(code),
        Err(message) => {
            eprintln!("experiment: {message}");
            ExitCode::from(2)
        }
    }
}

fn run(args: &Args) -> Result<u8, String> {
    let exp = experiment::load(&args.experiment, &args.runs_root, &args.overrides)
        .map_err(|e| e.to_string())?;
    std::fs::create_dir_all(exp.dir.join("logs"))
        .map_err(|e| format!("cannot create {}: {e}", exp.dir.display()))?;
    if args.slurm {
        return write_slurm(args, &exp);
    }
    if args.finished {
        for dir in experiment::finished_runs(&exp).map_err(|e| e.to_string())? {
            println!("{}", dir.display());
        }
        return Ok(0);
    }
    let states: Vec<RunState> = exp
        .runs
        .iter()
        .map(experiment::state)
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    if args.list {
        for (run, state) in exp.runs.iter().zip(&states) {
            println!(
                "{}: {state:?}, {}/{} env steps",
                run.name,
                experiment::env_steps_done(run, state),
                run.env_steps()
            );
        }
        return Ok(0);
    }
    let selected: Vec<usize> = match args.task {
        Some(i) if i >= exp.runs.len() => {
            return Err(format!(
                "--task {i}: the experiment has runs 0..{}",
                exp.runs.len()
            ))
        }
        Some(i) => vec![i],
        None => (0..exp.runs.len()).collect(),
    };
    // One runner per experiment (per run for a Slurm task): a second one would start a
    // second deployment into a folder in use.
    let lock_name = match args.task {
        Some(i) => format!("{}.lock", exp.runs[i].name),
        None => ".runner.lock".to_string(),
    };
    let _lock = lock(&exp.dir.join(lock_name))?;
    let jobs = args.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, |n| (n.get() / 2).max(1))
    });
    if jobs == 0 {
        return Err("--jobs 0: at least one deployment at a time".into());
    }
    Runner::new(args, &exp, jobs).run(&selected, &states)
}

fn write_slurm(args: &Args, exp: &Experiment) -> Result<u8, String> {
    // The repository the tasks run in: the one whose deploy.sh this runner uses.
    let canonical =
        |p: &Path| std::fs::canonicalize(p).map_err(|e| format!("{}: {e}", p.display()));
    let deploy = canonical(&args.deploy)?;
    let root = deploy
        .parent()
        .and_then(Path::parent)
        .ok_or_else(|| format!("{}: not inside a repository's launch/", deploy.display()))?;
    let file = canonical(&args.experiment)?;
    let runs_root = canonical(&args.runs_root)?;
    let write = |path: &Path, body: &str| {
        protocol::runtime::atomic_write(path, body.as_bytes()).map_err(|e| e.to_string())
    };
    let mut scripts = Vec::new();
    for (name, body) in experiment::slurm_scripts(exp, &file, root, &runs_root, &args.overrides) {
        let path = exp.dir.join(&name);
        write(&path, &body)?;
        println!("{}", path.display());
        scripts.push(path);
    }
    let submit = exp.dir.join("submit.sh");
    write(
        &submit,
        &experiment::submit_script(exp, &scripts, args.then.as_deref()),
    )?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&submit, std::fs::Permissions::from_mode(0o755))
        .map_err(|e| format!("{}: {e}", submit.display()))?;
    println!("{}", submit.display());
    Ok(0)
}

/// An exclusive `flock` on `path`, held while the returned file lives; names the holder
/// when another process has it.
fn lock(path: &Path) -> Result<File, String> {
    use std::io::{Read, Seek, Write};
    let mut file = OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(path)
        .map_err(|e| format!("cannot open {}: {e}", path.display()))?;
    // SAFETY: flock on a file descriptor this function owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let mut holder = String::new();
        let _ = file.read_to_string(&mut holder);
        return Err(format!(
            "{} is in use by another runner (pid {})",
            path.parent().unwrap_or(path).display(),
            holder.trim()
        ));
    }
    let _ = file.set_len(0);
    let _ = file.rewind();
    let _ = write!(file, "{}", std::process::id());
    Ok(file)
}

struct Runner<'a> {
    args: &'a Args,
    exp: &'a Experiment,
    jobs: usize,
    interrupted: Arc<AtomicBool>,
}

struct Running {
    index: usize,
    child: Child,
}

impl<'a> Runner<'a> {
    fn new(args: &'a Args, exp: &'a Experiment, jobs: usize) -> Self {
        let interrupted = Arc::new(AtomicBool::new(false));
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(signal, Arc::clone(&interrupted))
                .expect("signal handlers install");
        }
        Self {
            args,
            exp,
            jobs,
            interrupted,
        }
    }

    fn run(&self, selected: &[usize], states: &[RunState]) -> Result<u8, String> {
        let runs = &self.exp.runs;
        let mut pending: VecDeque<usize> = selected
            .iter()
            .copied()
            .filter(|&i| states[i] != RunState::Finished)
            .collect();
        let skipped = selected.len() - pending.len();
        if skipped > 0 {
            eprintln!(
                "experiment {}: {skipped} run(s) already finished, skipped",
                self.exp.name
            );
        }
        let total: u64 = selected.iter().map(|&i| runs[i].env_steps()).sum();
        let done_now = |i: usize| {
            let s = experiment::state(&runs[i]).unwrap_or(RunState::Fresh);
            experiment::env_steps_done(&runs[i], &s)
        };
        let started_at_steps: u64 = selected.iter().map(|&i| done_now(i)).sum();
        let started = Instant::now();
        let mut running: Vec<Running> = Vec::new();
        let (mut finished, mut failed) = (skipped, Vec::<String>::new());
        let mut last_progress = Instant::now();
        loop {
            if self.interrupted.load(Ordering::Relaxed) {
                eprintln!(
                    "experiment {}: interrupted, stopping {} deployment(s); start it again to resume",
                    self.exp.name,
                    running.len()
                );
                stop_all(&mut running);
                return Ok(130);
            }
            while running.len() < self.jobs {
                let Some(i) = pending.pop_front() else { break };
                match self.start(&runs[i]) {
                    Ok(child) => running.push(Running { index: i, child }),
                    Err(e) => {
                        eprintln!("experiment: {}: {e}", runs[i].name);
                        failed.push(runs[i].name.clone());
                    }
                }
            }
            self.reap(&mut running, &mut finished, &mut failed)?;
            if running.is_empty() && pending.is_empty() {
                break;
            }
            if last_progress.elapsed().as_secs_f64() >= self.args.progress_every {
                last_progress = Instant::now();
                let steps: u64 = selected.iter().map(|&i| done_now(i)).sum();
                let rate = (steps.saturating_sub(started_at_steps)) as f64
                    / started.elapsed().as_secs_f64().max(1e-9);
                eprintln!(
                    "{}",
                    experiment::progress_line(
                        &self.exp.name,
                        finished,
                        running.len(),
                        selected.len(),
                        steps,
                        total,
                        rate
                    )
                );
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        eprintln!(
            "experiment {}: {finished}/{} runs finished in {}, outputs in {}",
            self.exp.name,
            selected.len(),
            experiment::human_duration(started.elapsed().as_secs_f64()),
            self.exp.dir.display()
        );
        if failed.is_empty() {
            Ok(0)
        } else {
            eprintln!(
                "experiment {}: FAILED: {}",
                self.exp.name,
                failed.join(", ")
            );
            Ok(1)
        }
    }

    /// Collects the deployments that ended: a finished run counts, an ended one that
    /// did not finish is a failure (unless the runner's own interrupt stopped it).
    fn reap(
        &self,
        running: &mut Vec<Running>,
        finished: &mut usize,
        failed: &mut Vec<String>,
    ) -> Result<(), String> {
        let runs = &self.exp.runs;
        let mut k = 0;
        while k < running.len() {
            match running[k].child.try_wait() {
                Ok(Some(status)) => {
                    let r = running.swap_remove(k);
                    let run = &runs[r.index];
                    let state = experiment::state(run).unwrap_or(RunState::Fresh);
                    if status.success() && state == RunState::Finished {
                        *finished += 1;
                        eprintln!("experiment: {} finished", run.name);
                    } else if self.interrupted.load(Ordering::Relaxed) {
                        // Stopped by the same Ctrl-C: not a failure.
                    } else {
                        eprintln!(
                            "experiment: {} FAILED ({status}); see {}",
                            run.name,
                            self.log_path(run).display()
                        );
                        failed.push(run.name.clone());
                    }
                }
                Ok(None) => k += 1,
                Err(e) => return Err(format!("waiting for a deployment: {e}")),
            }
        }
        Ok(())
    }

    fn log_path(&self, run: &RunSpec) -> PathBuf {
        self.exp.dir.join("logs").join(format!("{}.log", run.name))
    }

    /// Starts (or resumes) one run's deployment; it stops itself when the runner dies.
    fn start(&self, run: &RunSpec) -> Result<Child, String> {
        wait_until_free(&run.dir)?;
        let state = experiment::state(run).map_err(|e| e.to_string())?;
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.log_path(run))
            .map_err(|e| format!("cannot open its log: {e}"))?;
        let err = log.try_clone().map_err(|e| e.to_string())?;
        let mut cmd = Command::new("bash");
        cmd.arg(&self.args.deploy)
            .args(experiment::deploy_args(run, &state))
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err);
        // SAFETY: prctl is async-signal-safe; it only sets this child's death signal.
        unsafe {
            cmd.pre_exec(|| {
                // If the runner dies (even by kill -9), deploy.sh gets SIGTERM and stops
                // its deployment cleanly; the next runner resumes from the checkpoint.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", self.args.deploy.display()))?;
        let how = match state {
            // The checkpoint's step counts each of the E instances' steps once.
            RunState::Resumable(step) => format!(
                "resumed from step {step} of each of its {} instances ({:.2}M env steps)",
                run.config.n_envs,
                (step * run.config.n_envs as u64) as f64 / 1e6
            ),
            _ => "started".to_string(),
        };
        eprintln!("experiment: {} {how} (pid {})", run.name, child.id());
        Ok(child)
    }
}

/// SIGTERM to every deployment script (each stops its processes), then wait for them;
/// SIGKILL after 30 s.
fn stop_all(running: &mut [Running]) {
    for r in running.iter() {
        // SAFETY: kill on a child this process started and has not reaped.
        unsafe {
            libc::kill(r.child.id() as i32, libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    for r in running.iter_mut() {
        while Instant::now() < deadline {
            if let Ok(Some(_)) = r.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = r.child.kill();
        let _ = r.child.wait();
    }
}

/// A run folder whose deployment (from an earlier, killed runner) is still stopping is
/// waited for, up to 30 s: its processes, and its `deploy.sh`, which holds the folder's
/// lock until it has cleaned up.
fn wait_until_free(dir: &Path) -> Result<(), String> {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let alive = live_processes(dir);
        if alive.is_empty() && deploy_lock_is_free(dir) {
            return Ok(());
        }
        if Instant::now() > deadline {
            return Err(format!(
                "{} is still in use by an earlier deployment (processes {alive:?})",
                dir.display()
            ));
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// Whether no `deploy.sh` holds the folder's lock (`deploy.sh` takes it with flock).
fn deploy_lock_is_free(dir: &Path) -> bool {
    let Ok(file) = File::open(dir.join(".deploy.lock")) else {
        return true; // never deployed
    };
    // SAFETY: flock on a file descriptor this function owns; released at once.
    unsafe {
        if libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) != 0 {
            return false;
        }
        libc::flock(file.as_raw_fd(), libc::LOCK_UN);
    }
    true
}

/// Processes listed in the folder's `pids` file that are alive and still name the
/// folder on their command line (a reused pid does not).
fn live_processes(dir: &Path) -> Vec<u32> {
    let Ok(text) = std::fs::read_to_string(dir.join("pids")) else {
        return Vec::new();
    };
    let canonical = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    let needle = canonical.to_string_lossy().to_string();
    text.lines()
        .filter_map(|l| l.split_whitespace().nth(1)?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|c| String::from_utf8_lossy(&c).contains(&needle))
                .unwrap_or(false)
        })
        .collect()
}
