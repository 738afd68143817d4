//! `deployctl prepare CONFIG --out DIR [--set k=v ...]`: validates the config and writes
//! `DIR/config.toml` with every default filled in: the config the run ran with.

use std::path::Path;

use protocol::runtime::{atomic_write, ProcessError, CONFIG_FILE};
use protocol::Config;

/// Validates `config_path` with `overrides` and writes the run folder. Returns the config.
pub fn prepare(
    config_path: &Path,
    out: &Path,
    overrides: &[String],
) -> Result<Config, ProcessError> {
    let config = Config::load(config_path, overrides)?;
    std::fs::create_dir_all(out.join("logs")).map_err(|e| ProcessError::io(out, e))?;
    atomic_write(&out.join(CONFIG_FILE), config.to_toml().as_bytes())?;
    Ok(config)
}
