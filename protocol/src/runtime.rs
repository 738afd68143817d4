//! What every process of a deployment does the same way: read its run folder, log,
//! write result files atomically, and map failures to documented exit codes.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::config::{Config, ConfigError};
use crate::peers::PeerError;
use crate::services::{self, ServiceError};

/// The name of the config file inside a run folder.
pub const CONFIG_FILE: &str = "config.toml";
/// The folder of checkpoints inside a run folder.
pub const CHECKPOINT_DIR: &str = "checkpoints";

/// The checkpoint file of `role` (`world`, `arbiter`, `agent-3`) at step `step`.
pub fn checkpoint_path(run_dir: &Path, role: &str, step: u64) -> PathBuf {
    run_dir
        .join(CHECKPOINT_DIR)
        .join(format!("{role}-{step:012}.ckpt"))
}

/// Steps at which `role` has a checkpoint, ascending.
pub fn checkpoint_steps(run_dir: &Path, role: &str) -> Vec<u64> {
    let prefix = format!("{role}-");
    let mut steps: Vec<u64> = fs::read_dir(run_dir.join(CHECKPOINT_DIR))
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            name.strip_prefix(&prefix)?
                .strip_suffix(".ckpt")?
                .parse()
                .ok()
        })
        .collect();
    steps.sort_unstable();
    steps
}

/// Keeps the newest `keep` checkpoints of `role`, removing older ones.
pub fn prune_checkpoints(run_dir: &Path, role: &str, keep: usize) {
    let steps = checkpoint_steps(run_dir, role);
    for &s in steps.iter().take(steps.len().saturating_sub(keep)) {
        let _ = fs::remove_file(checkpoint_path(run_dir, role, s));
    }
}

/// The checkpoint of `role` at `step` that `--resume-step` names: a missing one is the
/// caller's error (exit 2), not a failure of the run.
pub fn resume_checkpoint(run_dir: &Path, role: &str, step: u64) -> Result<PathBuf, ProcessError> {
    let path = checkpoint_path(run_dir, role, step);
    if !path.exists() {
        return Err(ConfigError::Invalid(format!(
            "--resume-step {step}: {role} has no checkpoint {}",
            path.display()
        ))
        .into());
    }
    Ok(path)
}

/// Reads the postcard checkpoint of `role` at `step` written by [`write_checkpoint`].
pub fn read_checkpoint<T: serde::de::DeserializeOwned>(
    run_dir: &Path,
    role: &str,
    step: u64,
) -> Result<T, ProcessError> {
    let path = resume_checkpoint(run_dir, role, step)?;
    let bytes = fs::read(&path).map_err(|e| ProcessError::read(&path, e))?;
    postcard::from_bytes(&bytes).map_err(|e| ProcessError::undecodable(&path, e))
}

/// The `main` of every binary: logs the error and exits with its documented code.
pub fn exit_with(result: Result<(), ProcessError>) -> std::process::ExitCode {
    crate::services::clean_up_if_orphaned();
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The process's own exit record: when it gave up, not when a supervisor
            // reaped it (tests bound detection times with it).
            let unix_ms = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_millis() as u64);
            tracing::error!(exit_code = e.exit_code(), unix_ms, "{e}");
            std::process::ExitCode::from(e.exit_code())
        }
    }
}

/// Writes `state` (postcard) as `role`'s checkpoint at `step`, atomically, and prunes
/// old ones.
pub fn write_checkpoint(
    run_dir: &Path,
    role: &str,
    step: u64,
    state: &impl serde::Serialize,
) -> Result<(), ProcessError> {
    let dir = run_dir.join(CHECKPOINT_DIR);
    fs::create_dir_all(&dir).map_err(|e| ProcessError::write(&dir, e))?;
    let bytes = postcard::to_allocvec(state).expect("a checkpoint serialises");
    atomic_write(&checkpoint_path(run_dir, role, step), &bytes)?;
    prune_checkpoints(run_dir, role, 2);
    Ok(())
}

/// Writes `value` as TOML to `path` atomically (a process's summary).
pub fn write_toml(path: &Path, value: &impl serde::Serialize) -> Result<(), ProcessError> {
    let text = toml::to_string(value).expect("a summary serialises");
    atomic_write(path, text.as_bytes())
}

/// Any failure of a deployment process.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Peer(#[from] PeerError),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: String,
        source: std::io::Error,
    },
    #[error("protocol violation: {0}")]
    Protocol(String),
}

impl ProcessError {
    /// Exit codes: 2 config or arguments, 3 a peer died or left, 4 a peer went silent,
    /// 5 start-up incomplete, 6 iceoryx2 failure, 7 reading or writing a file,
    /// 8 protocol violation (a malformed sample), 130 terminated.
    pub fn exit_code(&self) -> u8 {
        match self {
            ProcessError::Config(_) => 2,
            ProcessError::Peer(p) => p.exit_code() as u8,
            ProcessError::Service(_) => 6,
            ProcessError::Read { .. } | ProcessError::Write { .. } => 7,
            ProcessError::Protocol(_) => 8,
        }
    }

    /// Reading `path` failed.
    pub fn read(path: &Path, source: std::io::Error) -> Self {
        ProcessError::Read {
            path: path.display().to_string(),
            source,
        }
    }

    /// `path` was read but does not decode (a checkpoint of another version, truncated).
    pub fn undecodable(path: &Path, what: impl std::fmt::Display) -> Self {
        Self::read(
            path,
            std::io::Error::new(std::io::ErrorKind::InvalidData, what.to_string()),
        )
    }

    /// Writing `path` failed.
    pub fn write(path: &Path, source: std::io::Error) -> Self {
        ProcessError::Write {
            path: path.display().to_string(),
            source,
        }
    }
}

/// Logs to stderr, filtered by `RUST_LOG` (default `info`).
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // Colours only on a terminal: the launcher's log files stay plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi)
        .with_writer(std::io::stderr)
        .try_init();
}

/// A deployment's run folder: its config and where its outputs go.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub path: PathBuf,
    pub config: Config,
    /// The iceoryx2 prefix of this deployment.
    pub prefix: String,
}

impl RunDir {
    /// Reads and validates `DIR/config.toml`.
    pub fn open(path: &Path) -> Result<Self, ProcessError> {
        let config = Config::load(&path.join(CONFIG_FILE), &[])?;
        Ok(Self {
            path: path.to_path_buf(),
            config,
            prefix: services::deployment_prefix(path),
        })
    }

    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    pub fn iox_config(&self) -> Result<iceoryx2::config::Config, ProcessError> {
        Ok(services::iox_config(&self.prefix)?)
    }
}

/// Writes `contents` to `path` atomically: a temporary file in the same folder, synced,
/// then renamed over the target.
pub fn atomic_write(path: &Path, contents: &[u8]) -> Result<(), ProcessError> {
    let tmp = tmp_path(path);
    let result = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    result.map_err(|e| ProcessError::write(path, e))
}

/// Where a file is written before it is renamed to `path`: `NAME.partial`.
pub(crate) fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_leaves_no_partial_file() {
        let dir = std::env::temp_dir().join(format!("pdc-rt-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let p = dir.join("x.toml");
        atomic_write(&p, b"a = 1\n").unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "a = 1\n");
        assert!(!tmp_path(&p).exists());
        fs::remove_dir_all(&dir).unwrap();
    }
}
