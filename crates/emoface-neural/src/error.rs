//! The crate's one error type, [`NeuralError`].

use std::path::PathBuf;

use thiserror::Error;

/// Everything that can go wrong loading or running the network.
#[derive(Debug, Error)]
pub enum NeuralError {
    #[error("cannot read {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {}: {source}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {detail}", path.display())]
    Format { path: PathBuf, detail: String },
    #[error("checkpoint lacks tensor {0}")]
    Missing(String),
    #[error("checkpoint has tensors this model does not use: {}", .0.join(", "))]
    Extra(Vec<String>),
    #[error("tensor {name} has shape {found:?}, expected {expected}")]
    Shape {
        name: String,
        expected: String,
        found: Vec<usize>,
    },
    #[error("model config: {0}")]
    Config(String),
    #[error("invalid stream settings: {0}")]
    StreamSettings(String),
    #[error("clip of {samples} samples is shorter than the {min} (at 16 kHz) the network needs")]
    TooShort { samples: usize, min: usize },
    #[error("device {name:?}: {detail}")]
    Device { name: String, detail: String },
    #[error("tensor computation failed: {0}")]
    Candle(#[from] candle_core::Error),
}
