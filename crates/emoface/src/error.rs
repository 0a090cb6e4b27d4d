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
    Format(#[from] crate::output::formats::FormatError),
    #[error(transparent)]
    NonFinite(#[from] crate::animation::NonFiniteValue),
    #[error(transparent)]
    Output(#[from] crate::output::UnknownOutput),
    #[error(transparent)]
    LiveLink(#[from] crate::live::live_link::LiveLinkError),
    #[error(transparent)]
    Post(#[from] crate::post::PostError),
    #[cfg(feature = "preview")]
    #[error(transparent)]
    Preview(#[from] crate::preview::PreviewError),
}

/// Result with the library's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The message of a caught panic (`catch_unwind`'s payload), for the error that reports it.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> &str {
    payload
        .downcast_ref::<&str>()
        .copied()
        .or_else(|| payload.downcast_ref::<String>().map(String::as_str))
        .unwrap_or("no message")
}
