//! The animation file error, a leaf: the folder's modules import it, and it imports none of them.

use std::path::PathBuf;

use thiserror::Error;

use crate::animation::NonFiniteValue;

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
