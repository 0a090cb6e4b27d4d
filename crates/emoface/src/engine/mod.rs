//! Engines turn speech and an emotion track into an [`Animation`]. Two implement [`Engine`]: the
//! weights-free [`acoustic`] engine (the default) and the neural EmoFace network.

pub mod acoustic;

use thiserror::Error;

use crate::animation::Animation;
use crate::audio::Speech;
use crate::emotion::EmotionTrack;

pub use acoustic::{AcousticEngine, AcousticSettings};

/// A problem inside an engine.
#[derive(Debug, Error)]
pub enum EngineError {
    #[error("invalid engine settings: {0}")]
    Settings(String),
}

/// Called with (frames done, frames in all) while an engine works; for progress bars.
pub type Progress<'a> = &'a mut dyn FnMut(usize, usize);

/// Speech plus emotion in, `T x 174` animation at 60 fps out, `T = floor(samples / 16000 * 60)`.
pub trait Engine {
    /// A short name for reports (`acoustic`, `neural`).
    fn name(&self) -> &str;

    /// Animate a clip, reporting progress.
    fn animate_with_progress(
        &self,
        speech: &Speech,
        emotion: &EmotionTrack,
        progress: Progress<'_>,
    ) -> Result<Animation, EngineError>;

    /// Animate a clip.
    fn animate(&self, speech: &Speech, emotion: &EmotionTrack) -> Result<Animation, EngineError> {
        self.animate_with_progress(speech, emotion, &mut |_, _| {})
    }
}
