//! Cleaning a deployment's iceoryx2 resources: dead nodes' resources via iceoryx2's own
//! cleanup, then a check that nothing with the deployment's prefix is left.

use std::path::{Path, PathBuf};

use protocol::peers::clean_dead_nodes;
use protocol::runtime::ProcessError;
use protocol::services::{deployment_prefix, iox_config};

/// What a cleanup did.
#[derive(Debug, Default)]
pub struct CleanReport {
    pub dead_nodes_cleaned: u64,
    /// Files with the prefix that were still there after the cleanup and were removed.
    pub leftovers_removed: Vec<PathBuf>,
}

/// Cleans the deployment of `run_dir`. With `force`, also removes any file still named
/// with its prefix (only safe when none of its processes runs).
pub fn clean(run_dir: &Path, force: bool) -> Result<CleanReport, ProcessError> {
    let prefix = deployment_prefix(run_dir);
    let config = iox_config(&prefix)?;
    let dead_nodes_cleaned = clean_dead_nodes(&config)?;
    let mut report = CleanReport {
        dead_nodes_cleaned,
        ..Default::default()
    };
    if force {
        let root = PathBuf::from(config.global.root_path().to_string());
        for dir in [
            PathBuf::from("/dev/shm"),
            root.clone(),
            root.join("nodes"),
            root.join("services"),
        ] {
            for path in files_with_prefix(&dir, &prefix) {
                let removed = if path.is_dir() {
                    std::fs::remove_dir_all(&path)
                } else {
                    std::fs::remove_file(&path)
                };
                if removed.is_ok() {
                    report.leftovers_removed.push(path);
                }
            }
        }
    }
    Ok(report)
}

/// Entries of `dir` (not recursive) whose name starts with `prefix`.
pub fn files_with_prefix(dir: &Path, prefix: &str) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| e.path())
        .collect()
}
