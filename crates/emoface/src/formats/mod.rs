//! Animation files: the reference text format, CSV and JSON, written atomically and read with validation.
//!
//! - **Reference** (`.txt`): no header, one line per frame, 174 comma-separated values with 6 decimals,
//!   as the reference dataset's `VALID_CTR` files and the reference Maya scripts use.
//! - **CSV** (`.csv`): a header `time,<control>,...` with the [`Rig::column_key`] of every column (the
//!   second column of a duplicated name carries the suffix `#2`), then one row per frame, time in seconds.
//!   Columns may come in any order when read; all 174 must be present, once.
//! - **JSON** (`.json`): `{"fps": 60, "controls": [...174 keys...], "frames": [[...174 values...], ...]}`.
//!
//! Readers reject wrong column counts, non-numbers, NaN/inf and frame rates above [`MAX_FPS`], naming
//! the line and column of the first problem (for JSON, the frame and value index when the text itself
//! is well-formed). Writers refuse an animation holding a NaN or infinite value.
//!
//! Every file is written through a [`TempOutput`] beside it and renamed over it when complete; the
//! first write into a folder removes the temporary files that killed writers left there.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::animation::{Animation, FPS, Frame, NonFiniteValue};
use crate::rig::{CONTROL_COUNT, Rig};

/// Highest frame rate a file may have: a CSV's time column written at a higher rate would round to
/// repeated times (it has 6 decimals), and nothing animates a face faster.
pub const MAX_FPS: u32 = 1000;

/// An animation file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// The reference text format (`.txt`).
    Reference,
    /// CSV with a header of control names and a time column (`.csv`).
    Csv,
    /// JSON with fps, control names and frames (`.json`).
    Json,
}

/// A problem reading or writing an animation file.
#[derive(Debug, Error)]
pub enum FormatError {
    #[error("{source_name}: line {line}, column {column}: {problem}")]
    Parse {
        source_name: String,
        line: usize,
        column: usize,
        problem: String,
    },
    #[error("{source_name}: frame {frame}: {problem}")]
    Frame {
        source_name: String,
        frame: usize,
        problem: String,
    },
    #[error("{source_name}: {problem}")]
    Invalid {
        source_name: String,
        problem: String,
    },
    #[error(
        "{0}: cannot tell the animation format from the file name; use .txt (reference), .csv or .json"
    )]
    UnknownFormat(PathBuf),
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    NonFinite(#[from] NonFiniteValue),
}

impl Format {
    /// Every format, for help texts.
    pub const ALL: [Format; 3] = [Format::Reference, Format::Csv, Format::Json];

    /// The format a file name's extension asks for.
    pub fn from_path(path: &Path) -> Result<Format, FormatError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("txt") => Ok(Format::Reference),
            Some("csv") => Ok(Format::Csv),
            Some("json") => Ok(Format::Json),
            _ => Err(FormatError::UnknownFormat(path.to_path_buf())),
        }
    }

    /// The usual file extension.
    pub fn extension(self) -> &'static str {
        match self {
            Format::Reference => "txt",
            Format::Csv => "csv",
            Format::Json => "json",
        }
    }
}

/// Render an animation in a format.
pub fn to_string(anim: &Animation, format: Format) -> String {
    match format {
        Format::Reference => reference_string(anim),
        Format::Csv => csv_string(anim),
        Format::Json => json_string(anim),
    }
}

fn push_values(out: &mut String, frame: &Frame) {
    for (i, v) in frame.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        // Writing to a String cannot fail.
        let _ = write!(out, "{v:.6}");
    }
    out.push('\n');
}

fn reference_string(anim: &Animation) -> String {
    let mut out = String::with_capacity(anim.len() * CONTROL_COUNT * 10);
    for frame in anim.frames() {
        push_values(&mut out, frame);
    }
    out
}

fn csv_string(anim: &Animation) -> String {
    let rig = Rig::metahuman();
    let mut out = String::with_capacity((anim.len() + 1) * CONTROL_COUNT * 10);
    out.push_str("time");
    for i in 0..rig.len() {
        out.push(',');
        out.push_str(&rig.column_key(i));
    }
    out.push('\n');
    for (t, frame) in anim.frames().iter().enumerate() {
        let _ = write!(out, "{:.6},", t as f64 / f64::from(anim.fps()));
        push_values(&mut out, frame);
    }
    out
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonAnimation {
    fps: u32,
    controls: Vec<String>,
    frames: Vec<Vec<f64>>,
}

fn json_string(anim: &Animation) -> String {
    let rig = Rig::metahuman();
    let doc = JsonAnimation {
        fps: anim.fps(),
        controls: (0..rig.len())
            .map(|i| rig.column_key(i).into_owned())
            .collect(),
        frames: anim
            .frames()
            .iter()
            .map(|f| f.iter().map(|&v| f64::from(v)).collect())
            .collect(),
    };
    // Serialising plain numbers and strings cannot fail.
    serde_json::to_string(&doc).unwrap_or_default()
}

/// Write an animation to `path` in `format`, atomically: the data goes to a temporary file in the same
/// directory, which is renamed over `path` only when complete, so a failure leaves no partial file.
/// A NaN or infinite value is refused, and nothing is written.
pub fn write_file(anim: &Animation, path: &Path, format: Format) -> Result<(), FormatError> {
    anim.check_finite()?;
    write_atomically(path, to_string(anim, format).as_bytes())
}

/// Name prefix of the temporary files of [`write_atomically`]; [`remove_stale_temp_files`] takes
/// the leftovers of every `<TEMP_PREFIX>*.tmp`.
pub const TEMP_PREFIX: &str = ".emoface-";

/// Write bytes to `path` through a temporary file in the same directory and a rename.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    write_atomically_with_prefix(path, bytes, TEMP_PREFIX)
}

/// [`write_atomically`] with a temporary file named `<temp_prefix>XXXXXX.tmp`; the prefix should
/// start with [`TEMP_PREFIX`], so that the file is cleaned up after a kill.
pub fn write_atomically_with_prefix(
    path: &Path,
    bytes: &[u8],
    temp_prefix: &str,
) -> Result<(), FormatError> {
    let err = |source: std::io::Error| FormatError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = TempOutput::beside(path, temp_prefix, ".tmp").map_err(err)?;
    tmp.file().write_all(bytes).map_err(err)?;
    tmp.persist(path).map_err(err)
}

/// A temporary file beside an output, renamed over it when complete.
///
/// It is made with the mode `open(2)` gives a new file (0666 less the umask), and this process
/// holds a lock on it while it is open: a writer that is killed leaves an unlocked file, which
/// [`remove_stale_temp_files`] tells from the file of a writer still at work.
pub struct TempOutput {
    file: tempfile::NamedTempFile,
}

impl TempOutput {
    /// A temporary file `<prefix>XXXXXX<suffix>` in the folder of `path`.
    pub fn beside(path: &Path, prefix: &str, suffix: &str) -> std::io::Result<Self> {
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        clean_once(dir);
        loop {
            let mut builder = tempfile::Builder::new();
            builder.prefix(prefix).suffix(suffix);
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
    pub fn file(&mut self) -> &mut std::fs::File {
        self.file.as_file_mut()
    }

    /// The mode it was made with (`None` off Unix), for a writer that replaces the file at
    /// [`TempOutput::path`] with its own.
    pub fn mode(&self) -> Option<u32> {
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

    /// Sync what was written and rename the file over `path`.
    pub fn persist(self, path: &Path) -> std::io::Result<()> {
        self.file.as_file().sync_all()?;
        self.file
            .persist(path)
            .map_err(|e| bare_os_error(e.error))?;
        Ok(())
    }
}

/// Whether `file` is the file at `path` (and not one deleted and replaced, or gone).
fn is_at_path(file: &std::fs::File, path: &Path) -> bool {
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
    static CLEANED: std::sync::LazyLock<std::sync::Mutex<std::collections::HashSet<PathBuf>>> =
        std::sync::LazyLock::new(Default::default);
    let key = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    // A poisoned lock only means a panic elsewhere while it was held; the list is still whole.
    let mut cleaned = CLEANED.lock().unwrap_or_else(|p| p.into_inner());
    if cleaned.insert(key) {
        remove_stale_temp_files(dir);
    }
}

/// Delete the temporary files (`<TEMP_PREFIX>*.tmp`) that writers killed while writing left in
/// `dir`, keeping those of writers still at work (they hold a lock on theirs); returns how many
/// went. Every write into a folder runs this once per process (a batch run on all its folders
/// first, to count them), so a killed run leaves nothing behind once the next one writes there.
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
        let Ok(file) = std::fs::File::open(&path) else {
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

/// A tempfile error without the temporary file's path, which tempfile appends to the OS message
/// (messages name the path the user gave instead).
fn bare_os_error(e: std::io::Error) -> std::io::Error {
    let message = e.to_string();
    match message.split_once(" at path ") {
        Some((os, _)) => std::io::Error::new(e.kind(), os.to_string()),
        None => e,
    }
}

/// Read an animation file, choosing the format by extension.
pub fn read_file(path: &Path) -> Result<Animation, FormatError> {
    let format = Format::from_path(path)?;
    let text = read_text(path)?;
    from_str(&text, format, &path.display().to_string())
}

/// A file's text, which must be UTF-8.
pub(crate) fn read_text(path: &Path) -> Result<String, FormatError> {
    let bytes = std::fs::read(path).map_err(|source| FormatError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    String::from_utf8(bytes).map_err(|e| FormatError::Invalid {
        source_name: path.display().to_string(),
        problem: format!("not UTF-8 text ({e})"),
    })
}

/// Parse an animation from text; `source_name` names it in errors.
pub fn from_str(text: &str, format: Format, source_name: &str) -> Result<Animation, FormatError> {
    let anim = match format {
        Format::Reference => parse_reference(text, source_name)?,
        Format::Csv => parse_csv(text, source_name)?,
        Format::Json => parse_json(text, source_name)?,
    };
    if anim.is_empty() {
        return Err(FormatError::Invalid {
            source_name: source_name.into(),
            problem: "no frames".into(),
        });
    }
    Ok(anim)
}

/// Lines numbered from 1; a final newline or trailing blank lines are not frames.
pub(crate) fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.trim_end().lines().enumerate().map(|(i, l)| (i + 1, l))
}

pub(crate) fn parse_error(
    source_name: &str,
    line: usize,
    column: usize,
    problem: String,
) -> FormatError {
    FormatError::Parse {
        source_name: source_name.into(),
        line,
        column,
        problem,
    }
}

pub(crate) fn parse_value(
    field: &str,
    source_name: &str,
    line: usize,
    column: usize,
) -> Result<f32, FormatError> {
    let field = field.trim();
    match field.parse::<f32>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(parse_error(
            source_name,
            line,
            column,
            format!("{field:?} is not a finite number"),
        )),
        Err(_) => Err(parse_error(
            source_name,
            line,
            column,
            format!("{field:?} is not a number"),
        )),
    }
}

/// Parse the value fields of one line into a frame, placing field `i` at column `columns[i]`.
fn parse_row(
    fields: &[&str],
    columns: &[usize],
    first_column: usize,
    source_name: &str,
    line: usize,
) -> Result<Frame, FormatError> {
    if fields.len() != columns.len() {
        let problem = format!("expected {} values, found {}", columns.len(), fields.len());
        return Err(parse_error(
            source_name,
            line,
            first_column + fields.len().min(columns.len()),
            problem,
        ));
    }
    let mut frame = [0.0; CONTROL_COUNT];
    for (i, field) in fields.iter().enumerate() {
        frame[columns[i]] = parse_value(field, source_name, line, first_column + i)?;
    }
    Ok(frame)
}

fn parse_reference(text: &str, source_name: &str) -> Result<Animation, FormatError> {
    let columns: Vec<usize> = (0..CONTROL_COUNT).collect();
    let frames = content_lines(text)
        .map(|(line, l)| {
            parse_row(
                &l.split(',').collect::<Vec<_>>(),
                &columns,
                1,
                source_name,
                line,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Animation::new(FPS, frames))
}

fn parse_csv(text: &str, source_name: &str) -> Result<Animation, FormatError> {
    let rig = Rig::metahuman();
    let mut lines = content_lines(text);
    let Some((_, header)) = lines.next() else {
        return Err(FormatError::Invalid {
            source_name: source_name.into(),
            problem: "empty file".into(),
        });
    };
    let mut names = header.split(',').map(str::trim);
    if names.next() != Some("time") {
        return Err(parse_error(
            source_name,
            1,
            1,
            "the header must start with a \"time\" column".into(),
        ));
    }
    let mut columns = Vec::with_capacity(CONTROL_COUNT);
    let mut seen = [false; CONTROL_COUNT];
    for (i, name) in names.enumerate() {
        let Some(c) = rig.column_of_key(name) else {
            return Err(parse_error(
                source_name,
                1,
                i + 2,
                format!("{name:?} is not a MetaHuman control"),
            ));
        };
        if std::mem::replace(&mut seen[c], true) {
            return Err(parse_error(
                source_name,
                1,
                i + 2,
                format!("{name:?} appears twice"),
            ));
        }
        columns.push(c);
    }
    if let Some(missing) = seen.iter().position(|s| !s) {
        let problem = format!(
            "the header has no column {:?} ({} of 174 present)",
            rig.column_key(missing),
            columns.len()
        );
        return Err(parse_error(source_name, 1, columns.len() + 2, problem));
    }
    let mut frames = Vec::new();
    let mut fps = FPS;
    for (line, l) in lines {
        let fields: Vec<&str> = l.split(',').collect();
        let time = parse_value(fields[0], source_name, line, 1)?;
        // The second frame's time tells the frame rate of files written at another rate.
        if frames.len() == 1 && time > 0.0 {
            let rate = (1.0 / time).round().max(1.0);
            if rate > MAX_FPS as f32 {
                return Err(parse_error(
                    source_name,
                    line,
                    1,
                    format!(
                        "a time of {time} s for the second frame is {rate} fps; at most {MAX_FPS} fps are read"
                    ),
                ));
            }
            fps = rate as u32;
        }
        frames.push(parse_row(&fields[1..], &columns, 2, source_name, line)?);
    }
    Ok(Animation::new(fps, frames))
}

fn parse_json(text: &str, source_name: &str) -> Result<Animation, FormatError> {
    let doc: JsonAnimation = serde_json::from_str(text).map_err(|e| {
        parse_error(
            source_name,
            e.line(),
            e.column(),
            format!("not an emoface JSON animation: {e}"),
        )
    })?;
    let invalid = |problem: String| FormatError::Invalid {
        source_name: source_name.into(),
        problem,
    };
    if !(1..=MAX_FPS).contains(&doc.fps) {
        return Err(invalid(format!(
            "fps must be from 1 to {MAX_FPS}, got {}",
            doc.fps
        )));
    }
    if doc.controls.len() != CONTROL_COUNT {
        return Err(invalid(format!(
            "\"controls\" has {} names, expected {CONTROL_COUNT}",
            doc.controls.len()
        )));
    }
    let rig = Rig::metahuman();
    let mut columns = Vec::with_capacity(CONTROL_COUNT);
    let mut seen = [false; CONTROL_COUNT];
    for (i, name) in doc.controls.iter().enumerate() {
        let c = rig
            .column_of_key(name)
            .ok_or_else(|| invalid(format!("controls[{i}] {name:?} is not a MetaHuman control")))?;
        if std::mem::replace(&mut seen[c], true) {
            return Err(invalid(format!("controls[{i}] {name:?} appears twice")));
        }
        columns.push(c);
    }
    let frames = doc
        .frames
        .iter()
        .enumerate()
        .map(|(t, values)| {
            let frame_error = |problem: String| FormatError::Frame {
                source_name: source_name.into(),
                frame: t,
                problem,
            };
            if values.len() != CONTROL_COUNT {
                return Err(frame_error(format!(
                    "{} values, expected {CONTROL_COUNT}",
                    values.len()
                )));
            }
            let mut frame = [0.0; CONTROL_COUNT];
            for (i, &v) in values.iter().enumerate() {
                let v = v as f32;
                if !v.is_finite() {
                    return Err(frame_error(format!(
                        "value {i} ({}) is not a finite f32",
                        values[i]
                    )));
                }
                frame[columns[i]] = v;
            }
            Ok(frame)
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Animation::new(doc.fps, frames))
}
