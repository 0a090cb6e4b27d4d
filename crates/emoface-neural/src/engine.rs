//! [`NeuralEngine`]: the EmoFace network behind [`emoface::engine::Engine`], for clips of any length.
//!
//! - **Exact**: the whole clip in one pass, as the reference does (the reference cuts at 60 s;
//!   this path does not). wav2vec 2.0 attends over the whole clip, so its cost grows with the square
//!   of the length; attention runs in blocks of queries, so memory stays linear.
//! - **Windowed**: the conv features of the whole clip (local, so computed exactly in chunks, with
//!   layer 0's GroupNorm statistics of the whole clip) and their interpolation to 60 fps are those
//!   of the exact path; only the transformer layers run in overlapping windows (by default 20 s,
//!   2 s overlap), cross-faded with a raised cosine across the overlap. Memory is bounded by the
//!   window. Its distance from the exact path is measured in the README.
//! - **Streaming** ([`Engine::stream`]): a [`NeuralStream`] with the engine's [`StreamSettings`],
//!   which runs the whole network on short windows as the audio arrives.

use emoface::animation::{Animation, FPS, Frame};
use emoface::audio::Speech;
use emoface::emotion::{EmotionTrack, EmotionWeights};
use emoface::engine::{Engine, EngineError, EngineStream, Progress};

use crate::error::NeuralError;
use crate::model::EmoFace;
use crate::stream::{NeuralStream, StreamSettings};

/// Clips up to this long run exactly under [`LongAudio::Auto`]: the reference's own chunk length.
pub const AUTO_EXACT_MAX_S: f64 = 60.0;
pub const DEFAULT_WINDOW_S: f64 = 20.0;
pub const DEFAULT_OVERLAP_S: f64 = 2.0;

/// How to run long clips.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LongAudio {
    /// Exact up to [`AUTO_EXACT_MAX_S`], windowed with the default sizes beyond.
    Auto,
    /// Always the whole clip in one pass.
    Exact,
    /// Always windows of `window_s` seconds overlapping by `overlap_s`.
    Windowed { window_s: f64, overlap_s: f64 },
}

pub struct NeuralEngine {
    model: EmoFace,
    long: LongAudio,
    stream: StreamSettings,
}

impl NeuralEngine {
    pub fn new(model: EmoFace, long: LongAudio) -> Result<Self, NeuralError> {
        if let LongAudio::Windowed {
            window_s,
            overlap_s,
        } = long
        {
            let ok = window_s.is_finite()
                && overlap_s.is_finite()
                && overlap_s >= 0.0
                && window_s >= 1.0
                && overlap_s * 2.0 <= window_s;
            if !ok {
                return Err(NeuralError::Config(format!(
                    "bad window {window_s} s with overlap {overlap_s} s: the window must be at least \
                     1 s and at least twice the overlap"
                )));
            }
        }
        Ok(Self {
            stream: StreamSettings::for_precision(model.precision()),
            model,
            long,
        })
    }

    /// The same engine, streaming ([`Engine::stream`]) with `settings` (checked against the model).
    pub fn with_stream_settings(mut self, settings: StreamSettings) -> Result<Self, NeuralError> {
        settings.validate(&self.model)?;
        self.stream = settings;
        Ok(self)
    }

    pub fn stream_settings(&self) -> &StreamSettings {
        &self.stream
    }

    pub fn model(&self) -> &EmoFace {
        &self.model
    }

    /// `(T, 174)` rows before post-processing, from normalised samples and per-frame weights.
    pub fn run(
        &self,
        samples: &[f32],
        weights: &[EmotionWeights],
        progress: Progress<'_>,
    ) -> Result<Vec<Frame>, NeuralError> {
        let t = weights.len();
        let windowed = match self.long {
            LongAudio::Exact => None,
            LongAudio::Auto if samples.len() as f64 <= AUTO_EXACT_MAX_S * 16_000.0 => None,
            LongAudio::Auto => Some((DEFAULT_WINDOW_S, DEFAULT_OVERLAP_S)),
            LongAudio::Windowed {
                window_s,
                overlap_s,
            } => Some((window_s, overlap_s)),
        };
        let windows = match windowed {
            Some((w, o)) => plan_windows(t, seconds_to_frames(w), seconds_to_frames(o)),
            None => vec![(0, t)],
        };
        let features = self.model.features(samples, t)?;
        if windows.len() == 1 {
            let frames = self.frames(&features, 0, weights)?;
            progress(t, t);
            return Ok(frames);
        }
        let mut out = vec![[0f32; emoface::CONTROL_COUNT]; t];
        let mut sum = vec![0f32; t];
        for (k, &(start, end)) in windows.iter().enumerate() {
            let rows = features.narrow(0, start, end - start)?;
            let frames = self.frames(&rows, start, &weights[start..end])?;
            let fade_in = (k > 0).then(|| (start, windows[k - 1].1));
            let fade_out = windows.get(k + 1).map(|&(next, _)| (next, end));
            for (i, row) in frames.iter().enumerate() {
                let f = start + i;
                let mut w = 1.0;
                if let Some((a, b)) = fade_in
                    && f < b
                {
                    w *= raised_cosine(f, a, b);
                }
                if let Some((a, b)) = fade_out
                    && f >= a
                {
                    w *= 1.0 - raised_cosine(f, a, b);
                }
                for (o, &v) in out[f].iter_mut().zip(row) {
                    *o += w * v;
                }
                sum[f] += w;
            }
            progress(end, t);
        }
        for (row, &s) in out.iter_mut().zip(&sum) {
            for v in row.iter_mut() {
                *v /= s;
            }
        }
        Ok(out)
    }

    fn frames(
        &self,
        features: &candle_core::Tensor,
        first: usize,
        weights: &[EmotionWeights],
    ) -> Result<Vec<Frame>, NeuralError> {
        let y = self.model.decode(features, first, weights)?;
        let flat = y.flatten_all()?.to_vec1::<f32>()?;
        Ok(flat
            .chunks_exact(emoface::CONTROL_COUNT)
            .map(|c| {
                let mut f = [0f32; emoface::CONTROL_COUNT];
                f.copy_from_slice(c);
                f
            })
            .collect())
    }
}

/// Rising weight at frame `f` of the overlap `[a, b)`; the falling window takes `1 - w`.
fn raised_cosine(f: usize, a: usize, b: usize) -> f32 {
    let u = (f - a) as f64 + 0.5;
    (0.5 - 0.5 * (std::f64::consts::PI * u / (b - a) as f64).cos()) as f32
}

fn seconds_to_frames(s: f64) -> usize {
    (s * f64::from(FPS)).round() as usize
}

/// `[start, end)` frame ranges: `window` long, stepping by `window - overlap`; the last one ends at
/// `t` (and starts earlier if need be, overlapping more).
pub fn plan_windows(t: usize, window: usize, overlap: usize) -> Vec<(usize, usize)> {
    if t <= window || window == 0 {
        return vec![(0, t)];
    }
    let hop = window - overlap;
    let mut starts: Vec<usize> = (0..)
        .map(|k| k * hop)
        .take_while(|&s| s + window < t)
        .collect();
    let last = t - window;
    while starts.last().is_some_and(|&s| s >= last) {
        starts.pop();
    }
    starts.push(last);
    starts
        .iter()
        .map(|&s| (s, if s == last { t } else { s + window }))
        .collect()
}

/// Finite audio through a sound network gives finite frames; a checkpoint whose weights hold NaN or
/// inf does not, and says so here rather than at the writer.
pub(crate) fn check_output(frames: &[Frame], first: usize) -> Result<(), EngineError> {
    emoface::animation::check_finite(frames, first).map_err(|e| {
        EngineError::Run(format!(
            "the network computed {} for {} at frame {}: its weights are not all finite numbers \
             (a damaged checkpoint?)",
            e.value, e.control, e.frame
        ))
    })
}

impl Engine for NeuralEngine {
    fn name(&self) -> &str {
        "neural"
    }

    fn animate_with_progress(
        &self,
        speech: &Speech,
        emotion: &EmotionTrack,
        progress: Progress<'_>,
    ) -> Result<Animation, EngineError> {
        let weights = emotion.frame_weights(speech.frame_count(), FPS);
        let frames = self
            .run(&speech.normalised(), &weights, progress)
            .map_err(|e| EngineError::Run(e.to_string()))?;
        check_output(&frames, 0)?;
        Ok(Animation::new(FPS, frames))
    }

    /// A [`NeuralStream`] with this engine's [`StreamSettings`].
    fn stream(&self, emotion: EmotionTrack) -> Result<Box<dyn EngineStream + '_>, EngineError> {
        let stream = NeuralStream::new(&self.model, &self.stream, emotion)
            .map_err(crate::stream::engine_error)?;
        Ok(Box::new(stream))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_every_frame_and_end_at_the_clip_end() {
        for t in [1, 1199, 1200, 1201, 2281, 4500, 36_001] {
            let w = plan_windows(t, 1200, 120);
            assert_eq!(w[0].0, 0);
            assert_eq!(w.last().map(|x| x.1), Some(t));
            for pair in w.windows(2) {
                assert!(
                    pair[1].0 > pair[0].0 && pair[1].0 <= pair[0].1 - 120,
                    "{t}: {w:?}"
                );
            }
            assert!(w.iter().all(|&(s, e)| e - s <= 1200));
        }
    }

    #[test]
    fn cross_fade_weights_sum_to_one() {
        for f in 100..220 {
            let sum = raised_cosine(f, 100, 220) + (1.0 - raised_cosine(f, 100, 220));
            assert!((sum - 1.0).abs() < 1e-6);
        }
        assert!(raised_cosine(100, 100, 220) < 0.001 && raised_cosine(219, 100, 220) > 0.999);
    }
}
