//! The blink-statistics error, a leaf: the folder's modules import it, and it imports none of them.

use std::path::PathBuf;

use thiserror::Error;

/// Anything that can go wrong reading tracks, training, fitting or writing results.
#[derive(Debug, Error)]
pub enum BlinkStatsError {
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A value or line that cannot be used; `column` is the 1-based field number where one is known.
    #[error("{}: line {line}{}: {problem}", path.display(), at_column(*column))]
    Parse {
        path: PathBuf,
        line: usize,
        column: Option<usize>,
        problem: String,
    },
    /// A file that is readable but unusable as a whole (not text, empty, a header without frames).
    #[error("{}: {problem}", path.display())]
    Invalid { path: PathBuf, problem: String },
    /// Arguments or data that cannot give a result (no rates left to fit, a bad C, ...).
    #[error("{0}")]
    Input(String),
    #[error("cannot draw the plot: {0}")]
    Plot(#[from] crate::plot::PlotError),
    #[error(transparent)]
    Write(#[from] crate::output::formats::FormatError),
    #[error(transparent)]
    Post(#[from] crate::post::PostError),
}

/// `", column N"`, or nothing for an error about a whole line.
fn at_column(column: Option<usize>) -> String {
    column.map(|c| format!(", column {c}")).unwrap_or_default()
}
