//! The manifest: its rows read, checked and made items.

use std::path::{Component, Path, PathBuf};

use serde::Deserialize;
use serde_json::Value;

use super::{BatchError, EmotionSpec};
use crate::manifest::{self, ManifestKind};
use crate::output::Output;

/// One manifest row.
#[derive(Clone, Debug, PartialEq)]
pub struct Item {
    /// 0-based index in the manifest.
    pub index: usize,
    /// Line in the manifest file, for messages.
    pub line: usize,
    /// The speech clip.
    pub audio: PathBuf,
    /// The emotion.
    pub emotion: EmotionSpec,
    /// Output name, relative, without extension.
    pub output: String,
    /// Neural checkpoint, if any.
    pub model: Option<PathBuf>,
    /// Formats of this item; empty means the run's default.
    pub formats: Vec<Output>,
    /// Explicit seed.
    pub seed: Option<u64>,
}

/// A parsed manifest.
#[derive(Clone, Debug)]
pub struct Manifest {
    /// The manifest file.
    pub path: PathBuf,
    /// Its items, in order.
    pub items: Vec<Item>,
}

/// The raw fields of one row, as both manifest kinds give them.
#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Row {
    audio: Option<String>,
    emotion: Option<String>,
    timeline: Option<String>,
    output: Option<String>,
    model: Option<String>,
    formats: Option<Formats>,
    // Whatever the row holds (CSV cells arrive as numbers or text): checked in `into_item`.
    seed: Option<serde_json::Value>,
}

/// `formats` as a string (`"txt;anim"`) or, in JSON, a list.
#[derive(Deserialize)]
#[serde(untagged)]
enum Formats {
    Text(String),
    List(Vec<String>),
}

fn non_empty(s: Option<String>) -> Option<String> {
    s.map(|s| s.trim().to_string()).filter(|s| !s.is_empty())
}

/// Check an output name: relative, no `..`, not empty.
fn check_output_name(name: &str) -> Result<(), String> {
    let path = Path::new(name);
    if name.is_empty() || name.ends_with('/') {
        return Err("the output name is empty".into());
    }
    if path
        .components()
        .any(|c| !matches!(c, Component::Normal(_)))
    {
        return Err(format!(
            "output {name:?} must be a relative name inside the output folder (no leading /, no ..)"
        ));
    }
    Ok(())
}

impl Row {
    fn into_item(
        self,
        index: usize,
        line: usize,
        base: &Path,
        default_formats: &[Output],
    ) -> Result<Item, String> {
        let audio = non_empty(self.audio).ok_or("no audio")?;
        let audio = base.join(audio);
        let emotion = EmotionSpec::from_fields(
            non_empty(self.emotion).as_deref(),
            non_empty(self.timeline).as_deref(),
        )
        .map_err(|e| e.to_string())?;
        let output = match non_empty(self.output) {
            Some(o) => o,
            None => audio
                .file_stem()
                .and_then(|s| s.to_str())
                .map(str::to_string)
                .ok_or("no output name, and the audio file name has none to lend")?,
        };
        check_output_name(&output)?;
        let formats = match self.formats {
            None => Vec::new(),
            Some(Formats::Text(t)) => parse_formats(&t)?,
            Some(Formats::List(l)) => parse_formats(&l.join(";"))?,
        };
        let formats = if formats.is_empty() {
            default_formats.to_vec()
        } else {
            formats
        };
        let seed = match self.seed {
            None | Some(serde_json::Value::Null) => None,
            Some(serde_json::Value::String(t)) if t.trim().is_empty() => None,
            Some(v) => {
                let text = match &v {
                    serde_json::Value::String(t) => t.trim().to_string(),
                    other => other.to_string(),
                };
                Some(
                    text.parse::<u64>()
                        .map_err(|_| format!("seed {text:?} is not a whole number >= 0"))?,
                )
            }
        };
        Ok(Item {
            index,
            line,
            audio,
            emotion,
            output,
            model: non_empty(self.model).map(|m| base.join(m)),
            formats,
            seed,
        })
    }
}

/// Output kinds from a list of extensions (`txt;anim ue.csv,html`); duplicates are dropped.
pub fn parse_formats(list: &str) -> Result<Vec<Output>, String> {
    let mut out = Vec::new();
    for ext in list
        .split([';', ',', '|', ' '])
        .map(str::trim)
        .filter(|s| !s.is_empty())
    {
        let ext = ext.trim_start_matches('.');
        let kind = Output::from_path(Path::new(&format!("x.{ext}"))).map_err(|_| {
            format!(
                "unknown format {ext:?}; use {}",
                Output::extensions().join(", ")
            )
        })?;
        if !out.contains(&kind) {
            out.push(kind);
        }
    }
    Ok(out)
}

impl Manifest {
    /// Read a CSV or JSON Lines manifest ([`crate::manifest`]); items without formats get
    /// `default_formats`. The first bad row stops the reading.
    pub fn read(path: &Path, default_formats: &[Output]) -> Result<Manifest, BatchError> {
        let kind =
            ManifestKind::of(path).ok_or_else(|| BatchError::ManifestKind(path.to_path_buf()))?;
        let table = manifest::read(path, kind)?;
        let base = path.parent().unwrap_or(Path::new(""));
        let mut items = Vec::new();
        for row in table.rows {
            let line = row.line;
            let item = row.fields.and_then(|fields| {
                let row: Row = serde_json::from_value(Value::Object(fields)).map_err(|e| {
                    let text = e.to_string();
                    match kind {
                        ManifestKind::Csv => column_problem(&text),
                        ManifestKind::JsonLines => text,
                    }
                })?;
                row.into_item(items.len(), line, base, default_formats)
            });
            items.push(item.map_err(|problem| BatchError::Manifest {
                path: path.to_path_buf(),
                line,
                problem,
            })?);
        }
        if items.is_empty() {
            return Err(BatchError::NoItems(path.to_path_buf()));
        }
        Ok(Manifest {
            path: path.to_path_buf(),
            items,
        })
    }
}

/// serde names an unknown key a field; in a CSV it is a column, and the message lists them.
fn column_problem(text: &str) -> String {
    match text.split_once("unknown field") {
        Some((_, rest)) => format!(
            "unknown column{}; the columns are audio, emotion, timeline, output, model, formats, seed",
            rest.split(", expected").next().unwrap_or(rest)
        ),
        None => text.to_string(),
    }
}
