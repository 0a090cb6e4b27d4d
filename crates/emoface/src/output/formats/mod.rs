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
//! Every file is written whole or not at all, through [`crate::output::atomic`].
//!
//! One file a format: `reference.rs`, `csv.rs` and `json.rs` each write and read theirs; this module
//! chooses between them and holds what they share (the number parsing and its error positions).

mod csv;
mod error;
mod json;
mod reference;

use std::fmt::Write as _;
use std::path::Path;

use crate::animation::{Animation, Frame};
use crate::output::atomic;
use crate::rig::CONTROL_COUNT;

pub use error::FormatError;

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
        Format::Reference => reference::to_string(anim),
        Format::Csv => csv::to_string(anim),
        Format::Json => json::to_string(anim),
    }
}

pub(crate) fn push_values(out: &mut String, frame: &Frame) {
    for (i, v) in frame.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        // Writing to a String cannot fail.
        let _ = write!(out, "{v:.6}");
    }
    out.push('\n');
}

/// Write an animation to `path` in `format`, atomically ([`crate::output::atomic`]): a failure
/// leaves no partial file. A NaN or infinite value is refused, and nothing is written.
pub fn write_file(anim: &Animation, path: &Path, format: Format) -> Result<(), FormatError> {
    anim.check_finite()?;
    write_atomically(path, to_string(anim, format).as_bytes())
}

/// Write bytes to `path` atomically ([`atomic::write`]), the error naming `path`.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    atomic::write(path, bytes).map_err(|source| FormatError::Write {
        path: path.to_path_buf(),
        source,
    })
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
        Format::Reference => reference::parse(text, source_name)?,
        Format::Csv => csv::parse(text, source_name)?,
        Format::Json => json::parse(text, source_name)?,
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
pub(crate) fn parse_row(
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
