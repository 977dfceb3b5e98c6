//! One trainer per run folder: an exclusive POSIX record lock on `RUN/train.lock`, held for the
//! life of the process. The kernel drops it when the process ends, however it ends (a `kill -9`
//! leaves no stale lock), and a second trainer learns the holder's PID from the lock itself.
use anyhow::{bail, Context, Result};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

/// The lock file inside a run folder.
pub const LOCK_FILE: &str = "train.lock";

/// Held while a process trains into a run folder; dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
    pub path: PathBuf,
    /// The folder was made for this lock: a run refused before writing anything leaves no folder.
    created: Option<PathBuf>,
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let Some(dir) = &self.created else { return };
        let only_lock =
            std::fs::read_dir(dir).map(|e| e.flatten().all(|e| e.file_name() == LOCK_FILE)).unwrap_or(false);
        if only_lock {
            let _ = std::fs::remove_file(&self.path);
            let _ = std::fs::remove_dir(dir);
        }
    }
}

/// A whole-file write lock request (`F_WRLCK` over all bytes).
fn whole_file_lock() -> libc::flock {
    // SAFETY: `flock` is a plain C struct; all-zero is a valid value that the fields below complete.
    let mut lock: libc::flock = unsafe { std::mem::zeroed() };
    lock.l_type = libc::F_WRLCK as libc::c_short;
    lock.l_whence = libc::SEEK_SET as libc::c_short;
    lock
}

/// Takes the run folder's lock, creating the folder if needed, or fails naming the folder and
/// the PID of the process that holds it.
pub fn lock_run_dir(run_dir: &Path) -> Result<RunLock> {
    let created = (!run_dir.exists()).then(|| run_dir.to_path_buf());
    std::fs::create_dir_all(run_dir).with_context(|| format!("cannot create run folder {}", run_dir.display()))?;
    let path = run_dir.join(LOCK_FILE);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("cannot open the run's lock file {}", path.display()))?;
    let mut lock = whole_file_lock();
    // SAFETY: a valid open descriptor and a pointer to a live `flock`.
    if unsafe { libc::fcntl(file.as_raw_fd(), libc::F_SETLK, &lock) } != 0 {
        let err = std::io::Error::last_os_error();
        if !matches!(err.raw_os_error(), Some(libc::EAGAIN) | Some(libc::EACCES)) {
            return Err(err).with_context(|| format!("cannot lock {}", path.display()));
        }
        // SAFETY: as above; F_GETLK fills `lock` with the conflicting lock's holder.
        let holder = if unsafe { libc::fcntl(file.as_raw_fd(), libc::F_GETLK, &mut lock) } == 0
            && lock.l_type != libc::F_UNLCK as libc::c_short
        {
            format!("PID {}", lock.l_pid)
        } else {
            "a process that has since exited".into()
        };
        bail!("run folder {} is in use: another `hnet train` ({holder}) is training into it; wait for it to end or stop it first", run_dir.display());
    }
    // For people reading the folder: the holder's PID (the lock, not this text, is what counts).
    file.set_len(0)
        .and_then(|_| writeln!(file, "{}", std::process::id()))
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(RunLock { _file: file, path, created })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lock_is_released_when_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let first = lock_run_dir(dir.path()).unwrap();
        let text = std::fs::read_to_string(&first.path).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
        drop(first);
        lock_run_dir(dir.path()).expect("a dropped lock is free again");
        // A folder made for the lock and left empty goes with it.
        let fresh = dir.path().join("fresh");
        drop(lock_run_dir(&fresh).unwrap());
        assert!(!fresh.exists());
    }
}
