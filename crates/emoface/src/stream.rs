//! Live animation: the engine's stream and the post-processing stream joined, for the server, Live Link
//! output and any program that feeds audio as it arrives.

use crate::animation::{FPS, Frame};
use crate::emotion::{EmotionError, EmotionKey, EmotionLevel, EmotionTrack};
use crate::engine::{Engine, EngineStream};
use crate::error::Result;
use crate::post::{PostSettings, PostStream};

/// 16 kHz samples in, finished frames (smoothed, with blinks and gaze) out.
pub struct LiveStream<'a> {
    engine: Box<dyn EngineStream + 'a>,
    post: PostStream,
}

impl<'a> LiveStream<'a> {
    /// Start a stream on `engine` with an emotion track and post-processing settings.
    pub fn new(engine: &'a dyn Engine, emotion: EmotionTrack, post: &PostSettings) -> Result<Self> {
        Ok(Self {
            engine: engine.stream(emotion)?,
            post: PostStream::new(post, FPS)?,
        })
    }

    /// Add samples (16 kHz mono); returns the frames that became final.
    pub fn push(&mut self, samples: &[f32]) -> Result<Vec<Frame>> {
        let raw = self.engine.push(samples)?;
        Ok(self.post.push(&raw))
    }

    /// The audio has ended: the remaining frames.
    pub fn finish(&mut self) -> Result<Vec<Frame>> {
        let raw = self.engine.finish()?;
        let mut out = self.post.push(&raw);
        out.extend(self.post.finish());
        Ok(out)
    }

    /// Move to a new emotion level from the engine's next frame on, fading over the track's transition.
    pub fn change_emotion(&mut self, level: EmotionLevel) -> Result<(), EmotionError> {
        let time_s = self.engine.frames_out() as f64 / f64::from(FPS);
        let track = self
            .engine
            .emotion()
            .clone()
            .with_key(EmotionKey { time_s, level })?;
        self.engine.set_emotion(track);
        Ok(())
    }

    /// Algorithmic latency in seconds: the engine's look-ahead plus the frames smoothing holds back.
    pub fn latency_s(&self) -> f64 {
        self.engine.lookahead_s() + self.post.delay_frames() as f64 / f64::from(FPS)
    }
}
