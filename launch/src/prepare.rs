//! `deployctl prepare CONFIG --out DIR [--set k=v ...]`: validates the config and writes
//! `DIR/config.toml` with every default filled in: the config the run ran with.

use std::path::Path;

use protocol::peers::Role;
use protocol::runtime::{atomic_write, checkpoint_steps, ProcessError, RunDir, CONFIG_FILE};
use protocol::Config;

/// Validates `config_path` with `overrides` and writes the run folder. Returns the config.
pub fn prepare(
    config_path: &Path,
    out: &Path,
    overrides: &[String],
) -> Result<Config, ProcessError> {
    let config = Config::load(config_path, overrides)?;
    std::fs::create_dir_all(out.join("logs")).map_err(|e| ProcessError::write(out, e))?;
    atomic_write(&out.join(CONFIG_FILE), config.to_toml().as_bytes())?;
    Ok(config)
}

/// The latest step at which every process of the run in `run_dir` has a checkpoint.
pub fn resume_step(run_dir: &Path) -> Result<u64, ProcessError> {
    let run = RunDir::open(run_dir)?;
    let roles = Role::all(run.config.n_agents);
    let mut common: Option<Vec<u64>> = None;
    for role in &roles {
        let steps = checkpoint_steps(run_dir, &role.node_name());
        common = Some(match common {
            None => steps,
            Some(c) => c.into_iter().filter(|s| steps.contains(s)).collect(),
        });
    }
    common.and_then(|c| c.last().copied()).ok_or_else(|| {
        ProcessError::Protocol(format!(
            "{}: no step at which all {} processes have a checkpoint",
            run_dir.display(),
            roles.len()
        ))
    })
}
