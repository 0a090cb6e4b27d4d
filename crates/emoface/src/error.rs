//! The library's error type: one variant per stage of the pipeline.

use std::path::PathBuf;

use thiserror::Error;

/// Anything that can go wrong between an audio file and a written animation.
#[derive(Debug, Error)]
pub enum Error {
    #[error(transparent)]
    Audio(#[from] crate::audio::AudioError),
    #[error(transparent)]
    Emotion(#[from] crate::emotion::EmotionError),
    #[error(transparent)]
    Format(#[from] crate::formats::FormatError),
    #[error(transparent)]
    Post(#[from] crate::post::PostError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Result with the library's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
