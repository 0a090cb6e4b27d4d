//! The run folder's files written atomically, and its lock, through emoface's shared
//! [`emoface::output::atomic`].

use std::path::Path;

use emoface::output::atomic::{RunLock, TempOutput};

use crate::error::{Error, Result};

/// Write `path` through a temporary file in its folder, synced, then renamed over it. `write` may
/// replace the temporary file with its own (safetensors does): the file renamed over `path` gets
/// the mode the temporary file was made with (0666 less the umask).
pub(super) fn atomically(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let err = |source| Error::Write {
        path: path.to_path_buf(),
        source,
    };
    let tmp = TempOutput::beside(path, ".tmp").map_err(err)?;
    write(tmp.path())?;
    tmp.persist_replaced(path).map_err(err)
}

/// The lock file a live run holds in its folder.
const LOCK_FILE: &str = ".emoface-train.lock";

/// Lock the run folder `dir` for this process (released when the lock is dropped, or the process
/// dies), so that two runs never write one folder.
pub(super) fn lock(dir: &Path) -> Result<RunLock> {
    RunLock::acquire(dir, LOCK_FILE).map_err(|source| match source.kind() {
        std::io::ErrorKind::WouldBlock => Error::Options(format!(
            "{}: another `emoface train` is running in this folder",
            dir.display()
        )),
        _ => Error::Write {
            path: dir.join(LOCK_FILE),
            source,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_locked_run_folder_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let held = lock(dir.path()).unwrap();
        let e = lock(dir.path()).unwrap_err().to_string();
        assert!(e.contains("another `emoface train`"), "{e}");
        drop(held);
        lock(dir.path()).unwrap();
    }
}
