//! The engine error, a leaf: the folder's modules import it, and it imports none of them.

use thiserror::Error;

/// A problem inside an engine.
#[derive(Debug, Error)]
pub enum EngineError {
    #[error("invalid engine settings: {0}")]
    Settings(String),
    /// The engine could not run (a model it cannot use, an input it cannot take).
    #[error("{0}")]
    Run(String),
    #[error("the {0} engine cannot stream")]
    NoStreaming(String),
}
