//! Files written whole or not at all, run folders kept to one run, and what killed writers left
//! cleaned up.
//!
//! Every file emoface writes goes through a [`TempOutput`] beside it, renamed over it when complete,
//! so a file that exists is whole. A writer holds a lock on its temporary file while it writes: one
//! that is killed leaves an unlocked file, which [`remove_stale_temp_files`] tells from the file of
//! a writer still at work. The first write into a folder runs it there once per process, so a
//! killed run leaves nothing behind once the next one writes there. [`RunLock`] keeps a second
//! run out of a folder that a run is using.
//!
//! Errors are plain [`io::Error`]s that leave the temporary file's name out: callers name the path
//! the user gave.

use std::collections::HashSet;
use std::fs::File;
use std::io::{self, Write as _};
use std::path::{Path, PathBuf};
use std::sync::{LazyLock, Mutex};

/// Name prefix of every temporary file; [`remove_stale_temp_files`] takes the leftovers of every
/// `<TEMP_PREFIX>*.tmp`.
pub const TEMP_PREFIX: &str = ".emoface-";

/// Write `bytes` to `path` through a temporary file in the same folder and a rename.
pub fn write(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut tmp = TempOutput::beside(path, ".tmp")?;
    tmp.file().write_all(bytes)?;
    tmp.persist(path)
}

/// A temporary file beside an output, renamed over it when complete.
///
/// It is made with the mode `open(2)` gives a new file (0666 less the umask), and this process
/// holds a lock on it while it is open.
pub struct TempOutput {
    file: tempfile::NamedTempFile,
}

impl TempOutput {
    /// A temporary file `<TEMP_PREFIX>XXXXXX<suffix>` in the folder of `path`; `suffix` should
    /// end in `.tmp`, so that the file is cleaned up after a kill.
    pub fn beside(path: &Path, suffix: &str) -> io::Result<Self> {
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        clean_once(dir);
        loop {
            let mut builder = tempfile::Builder::new();
            builder.prefix(TEMP_PREFIX).suffix(suffix);
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                builder.permissions(std::fs::Permissions::from_mode(0o666));
            }
            let file = builder.tempfile_in(dir).map_err(bare_os_error)?;
            // A file system without locks still gets the file written; cleaners then leave it be
            // (they take only files they could lock).
            let locked = fs4::FileExt::lock(file.as_file()).is_ok();
            // A cleaner may have found the file unlocked and deleted it before the lock was taken.
            if !locked || is_at_path(file.as_file(), file.path()) {
                return Ok(Self { file });
            }
        }
    }

    /// Where it is.
    pub fn path(&self) -> &Path {
        self.file.path()
    }

    /// The open file, to write to.
    pub fn file(&mut self) -> &mut File {
        self.file.as_file_mut()
    }

    /// The mode it was made with (`None` off Unix).
    fn mode(&self) -> Option<u32> {
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            self.file
                .as_file()
                .metadata()
                .ok()
                .map(|m| m.permissions().mode() & 0o7777)
        }
        #[cfg(not(unix))]
        None
    }

    /// For a writer that replaced the file at [`TempOutput::path`] with its own (safetensors
    /// writes by path): sync that file, give it the mode this one was made with (0666 less the
    /// umask), and rename it over `path`.
    pub fn persist_replaced(self, path: &Path) -> io::Result<()> {
        let mode = self.mode();
        File::open(self.path())?.sync_all()?;
        #[cfg(unix)]
        if let Some(mode) = mode {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(self.path(), std::fs::Permissions::from_mode(mode))?;
        }
        self.persist(path)
    }

    /// Sync what was written and rename the file over `path`.
    pub fn persist(self, path: &Path) -> io::Result<()> {
        self.file.as_file().sync_all()?;
        self.file
            .persist(path)
            .map_err(|e| bare_os_error(e.error))?;
        Ok(())
    }
}

/// Whether `file` is the file at `path` (and not one deleted and replaced, or gone).
fn is_at_path(file: &File, path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (file.metadata(), std::fs::symlink_metadata(path)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = file;
        path.exists()
    }
}

/// [`remove_stale_temp_files`] on `dir`, the first time this process writes there: every command
/// that writes a file cleans its folder of killed runs' leftovers, at the cost of one listing.
fn clean_once(dir: &Path) {
    static CLEANED: LazyLock<Mutex<HashSet<PathBuf>>> = LazyLock::new(Default::default);
    let key = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    // A poisoned lock only means a panic elsewhere while it was held; the list is still whole.
    let mut cleaned = CLEANED.lock().unwrap_or_else(|p| p.into_inner());
    if cleaned.insert(key) {
        remove_stale_temp_files(dir);
    }
}

/// Delete the temporary files (`<TEMP_PREFIX>*.tmp`) that writers killed while writing left in
/// `dir`, keeping those of writers still at work (they hold a lock on theirs); returns how many
/// went. Every write into a folder runs this once per process; a batch or training run runs it on
/// its folders first.
pub fn remove_stale_temp_files(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(TEMP_PREFIX) && name.ends_with(".tmp")) {
            continue;
        }
        let path = entry.path();
        // Only plain files: a link or a folder of that name is not ours to touch.
        if !std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_file()) {
            continue;
        }
        let Ok(file) = File::open(&path) else {
            continue;
        };
        if fs4::FileExt::try_lock(&file).is_ok()
            && is_at_path(&file, &path)
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// A folder held by one run: a lock on a file in it, released when this is dropped or the process
/// dies.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
}

impl RunLock {
    /// Lock `dir` through its file `name`. A folder another process holds is an error of kind
    /// [`io::ErrorKind::WouldBlock`].
    pub fn acquire(dir: &Path, name: &str) -> io::Result<RunLock> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(dir.join(name))?;
        fs4::FileExt::try_lock(&file)
            .map_err(|_| io::Error::new(io::ErrorKind::WouldBlock, "held by another process"))?;
        Ok(RunLock { _file: file })
    }
}

/// A tempfile error without the temporary file's path, which tempfile appends to the OS message.
fn bare_os_error(e: io::Error) -> io::Error {
    let message = e.to_string();
    match message.split_once(" at path ") {
        Some((os, _)) => io::Error::new(e.kind(), os.to_string()),
        None => e,
    }
}
