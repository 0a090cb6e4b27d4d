//! Animation files: the reference text format, CSV and JSON, written atomically and read with validation.
//!
//! - **Reference** (`.txt`): no header, one line per frame, 174 comma-separated values with 6 decimals,
//!   as the reference dataset's `VALID_CTR` files and the reference Maya scripts use.
//! - **CSV** (`.csv`): a header `time,<control>,...` with the [`Rig::column_key`] of every column (the
//!   second column of a duplicated name carries the suffix `#2`), then one row per frame, time in seconds.
//!   Columns may come in any order when read; all 174 must be present, once.
//! - **JSON** (`.json`): `{"fps": 60, "controls": [...174 keys...], "frames": [[...174 values...], ...]}`.
//!
//! Readers reject wrong column counts, non-numbers and NaN/inf, naming the line and column of the first
//! problem (for JSON, the frame and value index when the text itself is well-formed).

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::animation::{Animation, FPS, Frame};
use crate::rig::{CONTROL_COUNT, Rig};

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
pub fn write_file(anim: &Animation, path: &Path, format: Format) -> Result<(), FormatError> {
    write_atomically(path, to_string(anim, format).as_bytes())
}

/// Name prefix of the temporary files of [`write_atomically`].
pub const TEMP_PREFIX: &str = ".emoface-";

/// Write bytes to `path` through a temporary file in the same directory and a rename.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    write_atomically_with_prefix(path, bytes, TEMP_PREFIX)
}

/// [`write_atomically`] with a temporary file named `<temp_prefix>XXXXXX.tmp`, so that a caller can
/// tell its own leftovers (after a kill) from other processes' files.
pub fn write_atomically_with_prefix(
    path: &Path,
    bytes: &[u8],
    temp_prefix: &str,
) -> Result<(), FormatError> {
    // tempfile's errors repeat the temporary file's path; report the bare OS error against the path the
    // user named.
    let err = |e: std::io::Error| FormatError::Write {
        path: path.to_path_buf(),
        source: bare_os_error(e),
    };
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(temp_prefix)
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(err)?;
    tmp.write_all(bytes).map_err(err)?;
    // Temporary files are private (0600); an output file is an ordinary one.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .map_err(err)?;
    }
    tmp.as_file().sync_all().map_err(err)?;
    tmp.persist(path).map_err(|e| err(e.error))?;
    Ok(())
}

/// A tempfile error without the temporary file's path, which tempfile appends to the OS message.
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
            fps = (1.0 / time).round().max(1.0) as u32;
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
    if doc.fps == 0 {
        return Err(invalid("fps must be positive".into()));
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
