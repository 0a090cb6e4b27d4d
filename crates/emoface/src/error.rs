//! The library's error type: one variant per stage of the pipeline.

use thiserror::Error;

/// Anything that can go wrong between an audio file and a written animation.
#[derive(Debug, Error)]
pub enum Error {
    #[error(transparent)]
    Audio(#[from] crate::audio::AudioError),
    #[error(transparent)]
    Emotion(#[from] crate::emotion::EmotionError),
    #[error(transparent)]
    Engine(#[from] crate::engine::EngineError),
    #[error(transparent)]
    Format(#[from] crate::formats::FormatError),
    #[error(transparent)]
    Post(#[from] crate::post::PostError),
}

/// Result with the library's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
