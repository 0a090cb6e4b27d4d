//! Manifests: tables with a row per clip, as CSV with a header row or as JSON Lines (one object a
//! line; blank lines and lines starting with `#` are skipped), read into rows that keep their line
//! numbers. Batch runs ([`crate::batch`]) and the trainer's datasets read theirs here, and each says
//! what its columns mean.

use std::path::{Path, PathBuf};

use serde_json::{Map, Value};
use thiserror::Error;

/// How a manifest is written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ManifestKind {
    /// CSV with a header row (`.csv`); cells are trimmed.
    Csv,
    /// JSON Lines (`.jsonl`, `.ndjson`).
    JsonLines,
}

impl ManifestKind {
    /// The kind a file's extension names.
    pub fn of(path: &Path) -> Option<ManifestKind> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("csv") => Some(ManifestKind::Csv),
            Some("jsonl" | "ndjson") => Some(ManifestKind::JsonLines),
            _ => None,
        }
    }
}

/// A manifest that cannot be read as a whole.
#[derive(Debug, Error)]
pub enum ManifestError {
    #[error("cannot read manifest {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The header row (line 1) cannot be used.
    #[error("{path}: line {line}: {problem}")]
    Line {
        path: PathBuf,
        line: usize,
        problem: String,
    },
}

/// One row of a manifest.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// Its line in the file (where it starts, for a CSV record whose quoted cells span lines).
    pub line: usize,
    /// Its fields by column name (a CSV cell is a string), or why the row cannot be read.
    pub fields: Result<Map<String, Value>, String>,
}

/// A manifest's rows, in order.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    /// The header row's names (CSV); empty for JSON Lines, whose rows name their own.
    pub columns: Vec<String>,
    /// The rows.
    pub rows: Vec<Row>,
}

/// Read a manifest of `kind`. A header that cannot be used is an error; a row that cannot be read
/// is an `Err` in its [`Row::fields`], so that a caller can report every bad row at once. A byte
/// order mark (which spreadsheets write) is skipped.
pub fn read(path: &Path, kind: ManifestKind) -> Result<Table, ManifestError> {
    let text = std::fs::read_to_string(path).map_err(|source| ManifestError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    match kind {
        ManifestKind::Csv => read_csv(path, text),
        ManifestKind::JsonLines => Ok(read_json_lines(text)),
    }
}

fn read_csv(path: &Path, text: &str) -> Result<Table, ManifestError> {
    let header_error = |problem: String| ManifestError::Line {
        path: path.to_path_buf(),
        line: 1,
        problem,
    };
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(false)
        .from_reader(text.as_bytes());
    let columns: Vec<String> = reader
        .headers()
        .map_err(|e| header_error(format!("not a CSV header: {e}")))?
        .iter()
        .map(str::to_string)
        .collect();
    for (i, name) in columns.iter().enumerate() {
        if columns[..i].contains(name) {
            return Err(header_error(format!("column {name:?} appears twice")));
        }
    }
    let rows = reader
        .records()
        .enumerate()
        .map(|(i, record)| {
            // Quoted fields may span lines, so the record's own position is the truth; the count
            // is a fallback for records too broken to have one.
            let line = match &record {
                Ok(r) => r.position().map(|p| p.line() as usize),
                Err(e) => e.position().map(|p| p.line() as usize),
            }
            .unwrap_or(i + 2);
            let fields = record.map_err(|e| csv_problem(&e)).map(|r| {
                columns
                    .iter()
                    .zip(r.iter())
                    .map(|(c, v)| (c.clone(), Value::String(v.to_string())))
                    .collect()
            });
            Row { line, fields }
        })
        .collect();
    Ok(Table { columns, rows })
}

fn read_json_lines(text: &str) -> Table {
    let rows = text
        .lines()
        .enumerate()
        .filter(|(_, l)| {
            let l = l.trim();
            !(l.is_empty() || l.starts_with('#'))
        })
        .map(|(i, l)| {
            let fields = match serde_json::from_str::<Value>(l) {
                Ok(Value::Object(map)) => Ok(map),
                Ok(_) => Err("not a JSON object".to_string()),
                Err(e) => Err(e.to_string()),
            };
            Row {
                line: i + 1,
                fields,
            }
        })
        .collect();
    Table {
        columns: Vec::new(),
        rows,
    }
}

/// A CSV error without the position csv puts in its message (the line is said once, up front).
pub fn csv_problem(e: &csv::Error) -> String {
    match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("{len} fields, but the header has {expected_len}"),
        csv::ErrorKind::Utf8 { .. } => "not UTF-8 text".into(),
        _ => e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_byte_order_mark_is_not_part_of_the_first_column() {
        let dir = tempfile::tempdir().unwrap();
        for (name, text, kind) in [
            (
                "m.csv",
                "\u{feff}audio,emotion\na.wav,sad\n",
                ManifestKind::Csv,
            ),
            (
                "m.jsonl",
                "\u{feff}{\"audio\":\"a.wav\",\"emotion\":\"sad\"}\n",
                ManifestKind::JsonLines,
            ),
        ] {
            let path = dir.path().join(name);
            std::fs::write(&path, text).unwrap();
            let table = read(&path, kind).unwrap();
            let fields = table.rows[0].fields.as_ref().unwrap();
            assert_eq!(fields["audio"], "a.wav", "{name}");
        }
    }
}
