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
    Export(#[from] crate::exports::ExportError),
    #[error(transparent)]
    Format(#[from] crate::formats::FormatError),
    #[error(transparent)]
    NonFinite(#[from] crate::animation::NonFiniteValue),
    #[error(transparent)]
    Output(#[from] crate::output::UnknownOutput),
    #[error(transparent)]
    LiveLink(#[from] crate::live_link::LiveLinkError),
    #[error(transparent)]
    Post(#[from] crate::post::PostError),
    #[error(transparent)]
    Preview(#[from] crate::preview::PreviewError),
}

/// Result with the library's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
