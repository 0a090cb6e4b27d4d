//! The run folder's files written atomically, and its lock.

use std::path::Path;

use crate::error::{Error, Result};

/// Temporary files of this module start with this; a run removes those a killed run left.
pub(super) const TEMP_PREFIX: &str = ".emoface-train-";

/// Write `path` through a temporary file in its folder, synced, then renamed over it. `write` may
/// replace the temporary file with its own (safetensors does): the file renamed over `path` gets
/// the mode the temporary file was made with (0666 less the umask).
pub(super) fn atomically(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let err = |source| Error::Write {
        path: path.to_path_buf(),
        source,
    };
    let tmp = emoface::formats::TempOutput::beside(path, TEMP_PREFIX, ".tmp").map_err(err)?;
    let mode = tmp.mode();
    write(tmp.path())?;
    std::fs::File::open(tmp.path())
        .and_then(|f| f.sync_all())
        .map_err(err)?;
    #[cfg(unix)]
    if let Some(mode) = mode {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(mode)).map_err(err)?;
    }
    tmp.persist(path).map_err(err)
}

/// The lock file a live run holds in its folder.
const LOCK_FILE: &str = ".emoface-train.lock";

/// Lock the run folder `dir` for this process (released when the file is dropped, or the process
/// dies), so that two runs never write one folder.
pub(super) fn lock(dir: &Path) -> Result<std::fs::File> {
    let path = dir.join(LOCK_FILE);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|source| Error::Write {
            path: path.clone(),
            source,
        })?;
    fs4::FileExt::try_lock(&file).map_err(|_| {
        Error::Options(format!(
            "{}: another `emoface train` is running in this folder",
            dir.display()
        ))
    })?;
    Ok(file)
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
