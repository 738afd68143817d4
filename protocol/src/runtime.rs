//! What every process of a deployment does the same way: read its run folder, log,
//! write result files atomically, and map failures to documented exit codes.

use std::fs;
use std::path::{Path, PathBuf};

use crate::config::{Config, ConfigError};
pub use crate::error::ProcessError;
pub use crate::files::atomic_write;
pub(crate) use crate::files::tmp_path;
use crate::services;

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
