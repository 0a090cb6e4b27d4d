//! Engines turn speech and an emotion track into an [`Animation`]. Two implement [`Engine`]: the
//! weights-free [`acoustic`] engine (the default) and the neural EmoFace network.

pub mod acoustic;
mod error;

use crate::animation::{Animation, Frame};
use crate::audio::Speech;
use crate::emotion::EmotionTrack;

pub use acoustic::{AcousticEngine, AcousticSettings, AcousticStream};

pub use error::EngineError;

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

    /// Start a live stream. Engines that need the whole clip say so with [`EngineError::NoStreaming`].
    fn stream(&self, emotion: EmotionTrack) -> Result<Box<dyn EngineStream + '_>, EngineError> {
        let _ = emotion;
        Err(EngineError::NoStreaming(self.name().to_string()))
    }
}

/// A live stream: 16 kHz mono samples in, in chunks of any size; frames out as soon as they are final.
pub trait EngineStream: Send {
    /// Add samples; returns the frames that became final, in order.
    fn push(&mut self, samples: &[f32]) -> Result<Vec<Frame>, EngineError>;

    /// The audio has ended: the remaining frames, up to `T = floor(samples / 16000 * 60)` in all.
    fn finish(&mut self) -> Result<Vec<Frame>, EngineError>;

    /// Replace the emotion track from the next frame on (times stay those of the whole stream).
    fn set_emotion(&mut self, emotion: EmotionTrack);

    /// The emotion track in use.
    fn emotion(&self) -> &EmotionTrack;

    /// Frames emitted so far.
    fn frames_out(&self) -> usize;

    /// Algorithmic look-ahead in seconds: how much later audio a frame waits for.
    fn lookahead_s(&self) -> f64;
}
