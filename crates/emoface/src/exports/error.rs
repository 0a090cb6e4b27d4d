//! The export error, a leaf: the folder's modules import it, and it imports none of them.

use std::path::PathBuf;

use thiserror::Error;

use crate::output::formats::FormatError;

/// A problem exporting an animation.
#[derive(Debug, Error)]
pub enum ExportError {
    #[error(
        "unknown export format {0:?}; use maya-anim, maya-atom, maya-py, unreal, arkit-csv or arkit-json (or their extensions .anim, .atom, .py, .ue.csv, .arkit.csv, .arkit.json)"
    )]
    UnknownName(String),
    #[error(
        "{0}: cannot tell the export format from the file name; use .anim, .atom, .py, .ue.csv, .arkit.csv or .arkit.json"
    )]
    UnknownExtension(PathBuf),
    #[error("the animation has no frames; there is nothing to export")]
    Empty,
    #[error(transparent)]
    Write(#[from] FormatError),
}
