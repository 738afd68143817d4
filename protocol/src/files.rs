//! Whole files written atomically: under a temporary name beside the target, synced,
//! then renamed, so that a file under its final name is always complete.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::ProcessError;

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
