//! Helpers of the integration tests: run `launch/deploy.sh` on real processes and read
//! what a run wrote. The binaries must be built in release first (`launch/test.sh`
//! does: `cargo build --release --bins`).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// The repository root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// Where the release binaries are: `PDC_BIN_DIR`, or `target/release`.
pub fn bin_dir() -> PathBuf {
    let dir = std::env::var_os("PDC_BIN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target/release"));
    for bin in ["world", "arbiter", "agent", "deployctl"] {
        assert!(
            dir.join(bin).exists(),
            "{} missing: build the binaries first (cargo build --release --bins), or set PDC_BIN_DIR",
            dir.join(bin).display()
        );
    }
    dir
}

/// A fresh, empty run folder for one test under `target/test-runs/`.
pub fn run_dir(name: &str) -> PathBuf {
    let dir = root().join("target/test-runs").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.parent().unwrap()).unwrap();
    dir
}

/// The deploy command for `config` into `out` with `--set` overrides.
pub fn deploy_command(config: &Path, out: &Path, sets: &[&str]) -> Command {
    let mut cmd = Command::new(root().join("launch/deploy.sh"));
    cmd.arg(config).arg("--out").arg(out);
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    cmd.env("PDC_BIN_DIR", bin_dir());
    // No signal set-up: the supervisor installs its own SIGINT/SIGTERM handlers, so a
    // harness started in the background (SIGINT ignored) can still interrupt it.
    cmd
}

/// Runs a deployment to its end (bounded by `timeout`).
pub fn deploy(config: &Path, out: &Path, sets: &[&str], timeout: Duration) -> Output {
    let child = deploy_command(config, out, sets)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("launch/deploy.sh starts");
    wait_for_end(child, out, timeout)
}

/// Waits for a started deployment to end and returns its output; past `timeout` stops
/// it whole and fails the test.
pub fn wait_for_end(mut child: std::process::Child, out: &Path, timeout: Duration) -> Output {
    let start = Instant::now();
    while child.try_wait().expect("wait on deploy.sh").is_none() {
        if start.elapsed() > timeout {
            stop_deployment(&mut child, out);
            panic!(
                "deployment into {} did not finish within {timeout:?}",
                out.display()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("deploy output")
}

/// Asserts that two runs of `n_agents` agents wrote the same episodes, radio statistics
/// and (learning runs) metrics, timings aside: bit for bit.
pub fn assert_same_outputs(a: &Path, b: &Path, n_agents: usize) {
    for file in ["episodes.csv", "arbiter.csv"] {
        assert_eq!(read_csv(&a.join(file)), read_csv(&b.join(file)), "{file}");
    }
    for agent in 0..n_agents {
        let file = a.join(format!("metrics-agent-{agent}.csv"));
        if file.exists() {
            let (ha, ra) = read_csv(&file);
            let (hb, rb) = read_csv(&b.join(format!("metrics-agent-{agent}.csv")));
            assert_eq!(ha, hb);
            assert_eq!(without_timing(ra), without_timing(rb), "agent {agent}");
        }
    }
}

/// Ends a deployment a test gave up on, so that nothing outlives the test: SIGTERM to
/// `deploy.sh` (it stops its processes and cleans up), then after 5 s SIGKILL to it and
/// to every process in `OUT/pids`.
pub fn stop_deployment(child: &mut std::process::Child, out: &Path) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(5) {
        if child.try_wait().ok().flatten().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
    for (_, pid) in pids(out) {
        if alive(pid) {
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
        }
    }
}

/// Waits until the deployment into `out` steps (its arbiter has written statistics
/// rows); past `timeout` stops it whole and fails the test.
pub fn wait_until_stepping(child: &mut std::process::Child, out: &Path, timeout: Duration) {
    let start = Instant::now();
    while !std::fs::read_to_string(out.join("arbiter.csv.partial"))
        .is_ok_and(|s| s.lines().count() > 2)
    {
        if start.elapsed() > timeout {
            stop_deployment(child, out);
            panic!(
                "the deployment into {} did not start stepping",
                out.display()
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The small scripted config the tests start from.
pub fn smoke_config() -> PathBuf {
    root().join("launch/configs/smoke.toml")
}

/// Parses a TOML output file of a run.
pub fn read_toml(path: &Path) -> toml::Table {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A CSV output: its header and its rows (read with the `csv` crate).
pub fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let (header, rows) =
        protocol::tables::read_csv(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let strings = |r: &protocol::tables::CsvRecord| r.iter().map(str::to_string).collect();
    (strings(&header), rows.iter().map(strings).collect())
}

/// Column `name` of CSV rows as f64.
pub fn column(header: &[String], rows: &[Vec<String>], name: &str) -> Vec<f64> {
    let i = header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"));
    rows.iter()
        .map(|r| r[i].parse().expect("a number"))
        .collect()
}

/// Files iceoryx2 left in shared memory or its root folder for the deployment of `out`.
pub fn leftovers(out: &Path) -> Vec<PathBuf> {
    let prefix = protocol::services::deployment_prefix(out);
    let mut found = Vec::new();
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/nodes",
        "/tmp/iceoryx2/services",
    ] {
        if let Ok(entries) = std::fs::read_dir(dir) {
            found.extend(
                entries
                    .filter_map(|e| e.ok())
                    .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                    .map(|e| e.path()),
            );
        }
    }
    found
}

/// `(name, pid)` of every process a deployment started (from `OUT/pids`).
pub fn pids(out: &Path) -> Vec<(String, u32)> {
    std::fs::read_to_string(out.join("pids"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| {
            let (name, pid) = l.split_once(' ')?;
            Some((name.to_string(), pid.parse().ok()?))
        })
        .collect()
}

/// Whether a process with this pid is still running (not a zombie).
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !stat.split(") ").nth(1).is_some_and(|s| s.starts_with('Z')),
        Err(_) => false,
    }
}

/// Metrics rows without their last two columns, the timings (the only values that
/// differ between a run and its exact replay).
pub fn without_timing(rows: Vec<Vec<String>>) -> Vec<Vec<String>> {
    rows.into_iter()
        .map(|r| r[..r.len() - 2].to_vec())
        .collect()
}

/// How long any one command of a test may take before it is killed and the test fails
/// naming it (the slowest, a tiny experiment with its evaluations, takes about 30 s).
pub const COMMAND_LIMIT: Duration = Duration::from_secs(300);

/// `Command::output` with a bound: the tests never wait on a command without one.
pub trait OutputWithin {
    /// Runs the command to its end, its stdout and stderr captured (drained as they
    /// come, so a chatty command cannot block on a full pipe). Past `timeout` it is
    /// killed and the test fails naming the command.
    fn output_within(&mut self, timeout: Duration) -> Output;
}

impl OutputWithin for Command {
    fn output_within(&mut self, timeout: Duration) -> Output {
        use std::io::Read;
        let what = format!("{self:?}");
        // As `output` does: no stdin.
        let mut child = self
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
        let drain = |mut pipe: Box<dyn Read + Send>| {
            let (tx, rx) = std::sync::mpsc::channel();
            std::thread::spawn(move || {
                let mut bytes = Vec::new();
                let _ = pipe.read_to_end(&mut bytes);
                let _ = tx.send(bytes);
            });
            rx
        };
        let stdout = drain(Box::new(child.stdout.take().expect("piped stdout")));
        let stderr = drain(Box::new(child.stderr.take().expect("piped stderr")));
        let start = Instant::now();
        let status = loop {
            if let Some(status) = child.try_wait().expect("wait on a command") {
                break status;
            }
            if start.elapsed() > timeout {
                let _ = child.kill();
                let _ = child.wait();
                panic!("{what} did not end within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        // A process it left behind may still hold the pipes: bounded too.
        let left = timeout.saturating_sub(start.elapsed()) + Duration::from_secs(5);
        let collect = |rx: std::sync::mpsc::Receiver<Vec<u8>>, name: &str| {
            rx.recv_timeout(left).unwrap_or_else(|_| {
                panic!("{what} ended, but something it started still holds its {name}")
            })
        };
        Output {
            status,
            stdout: collect(stdout, "stdout"),
            stderr: collect(stderr, "stderr"),
        }
    }
}

/// The newest step every process of a three-agent run in `dir` (world, arbiter,
/// agents 0–2) has a checkpoint of.
pub fn newest_common_checkpoint(dir: &Path) -> Option<u64> {
    let steps: Vec<Vec<u64>> = ["world", "arbiter", "agent-0", "agent-1", "agent-2"]
        .iter()
        .map(|r| protocol::runtime::checkpoint_steps(dir, r))
        .collect();
    steps[0]
        .iter()
        .copied()
        .filter(|s| steps.iter().all(|v| v.contains(s)))
        .max()
}
