//! Atomic writes (temporary file + rename + sync) so an interrupted run never leaves a torn
//! output, and input checks that name the file.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// A sibling temporary path in the same folder, so `rename` is atomic.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Flushes a file, or a folder's entries (after a rename), to the disk.
pub fn sync_path(path: &Path) -> Result<()> {
    std::fs::File::open(path)
        .and_then(|f| f.sync_all())
        .with_context(|| format!("cannot sync {} to disk", path.display()))
}

/// The folder holding `path` ("." for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// Writes with `write` into a temporary file, syncs it, renames it over `path` and syncs the
/// folder, so that after a crash `path` holds either the old or the whole new content.
pub fn write_atomic(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let dir = parent_dir(path);
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create folder {}", dir.display()))?;
    let tmp = temp_path(path);
    let result = write(&tmp).and_then(|_| sync_path(&tmp)).and_then(|_| {
        std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))?;
        sync_path(dir)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.with_context(|| format!("cannot write {}", path.display()))
}

/// Writes `bytes` (e.g. a JSON text) to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: impl AsRef<[u8]>) -> Result<()> {
    write_atomic(path, |tmp| Ok(std::fs::write(tmp, bytes.as_ref())?))
}

/// Checks that a file exists and is readable, naming it otherwise.
pub fn require_file(path: &Path, what: &str) -> Result<()> {
    if !path.is_file() {
        bail!("{what} {} does not exist or is not a file", path.display());
    }
    Ok(())
}
