//! Live animation: the engine's stream and the post-processing stream joined, for the server, Live Link
//! output and any program that feeds audio as it arrives.

use crate::animation::{FPS, Frame};
use crate::audio::{SAMPLE_RATE, StreamResampler, check_samples};
use crate::emotion::{EmotionError, EmotionKey, EmotionLevel, EmotionTrack};
use crate::engine::{Engine, EngineStream};
use crate::error::Result;
use crate::post::{PostSettings, PostStream};

/// Samples in (16 kHz, or any rate with [`LiveStream::with_input_rate`]), finished frames
/// (smoothed, with blinks and gaze) out.
pub struct LiveStream<'a> {
    resampler: StreamResampler,
    /// Samples pushed so far at the input rate, to place a bad sample in the stream.
    received: usize,
    engine: Box<dyn EngineStream + 'a>,
    post: PostStream,
}

impl<'a> LiveStream<'a> {
    /// Start a stream on `engine` with an emotion track and post-processing settings.
    pub fn new(engine: &'a dyn Engine, emotion: EmotionTrack, post: &PostSettings) -> Result<Self> {
        Ok(Self {
            resampler: StreamResampler::new(SAMPLE_RATE)?,
            received: 0,
            engine: engine.stream(emotion)?,
            post: PostStream::new(post, FPS)?,
        })
    }

    /// The same stream taking mono samples at `rate` Hz, resampled to 16 kHz as they arrive
    /// ([`StreamResampler`] with the live block; 16 kHz passes through unchanged).
    pub fn with_input_rate(self, rate: u32) -> Result<Self> {
        Ok(self.with_resampler(StreamResampler::new(rate)?))
    }

    /// [`LiveStream::with_input_rate`] with a resampler already made (a server checks the rate
    /// with it before it accepts the connection).
    pub fn with_resampler(mut self, resampler: StreamResampler) -> Self {
        self.resampler = resampler;
        self
    }

    /// The sample rate [`LiveStream::push`] takes.
    pub fn input_rate(&self) -> u32 {
        self.resampler.rate()
    }

    /// Add mono samples at the input rate; returns the frames that became final. A NaN, infinite
    /// or out-of-range sample ([`crate::audio::MAX_SAMPLE`]) is an error, and nothing of the chunk
    /// is taken.
    pub fn push(&mut self, samples: &[f32]) -> Result<Vec<Frame>> {
        check_samples(samples, self.resampler.rate(), self.received)?;
        self.received += samples.len();
        let samples = self.resampler.push(samples)?;
        let raw = self.engine.push(&samples)?;
        Ok(self.post.push(&raw))
    }

    /// The audio has ended: the remaining frames.
    pub fn finish(&mut self) -> Result<Vec<Frame>> {
        let tail = self.resampler.finish()?;
        let mut raw = self.engine.push(&tail)?;
        raw.extend(self.engine.finish()?);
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

    /// Algorithmic latency in seconds: the resampler's, the engine's look-ahead and the frames
    /// smoothing holds back.
    pub fn latency_s(&self) -> f64 {
        self.resampler.latency_s()
            + self.engine.lookahead_s()
            + self.post.delay_frames() as f64 / f64::from(FPS)
    }
}
