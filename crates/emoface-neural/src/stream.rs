//! [`NeuralStream`]: the EmoFace network on a live stream, with a windowed audio encoder.
//!
//! # How it works
//! Frames are made `hop_frames` at a time. Hop `k` holds frames `f0 = k * hop .. f1 = f0 + hop`; it
//! runs once `lookahead_s` of audio beyond the end of frame `f1 - 1` has arrived (and at least the
//! conv frame that frame `f1 - 1` interpolates from). It then runs the network on a window of
//! `context_s` seconds of audio ending there: the window's conv frames, interpolated to 60 fps on
//! the clip's time grid, go through wav2vec 2.0's transformer ([`EmoFace::decode_rows`]), and the
//! hop's rows come out (in the reference form only those rows go through Audio2Rig).
//!
//! The conv stack is local (each conv frame reads 400 samples) but for two statistics that the
//! offline engine takes over the whole clip: the input normalisation's mean and variance and layer
//! 0's GroupNorm (each channel normalised over time). The stream takes both over all the audio
//! heard up to the hop, running sums in f64, and computes each conv frame once, when a window
//! first needs it, with the statistics heard by then (layer 0 on raw samples with its epsilon
//! scaled by the input's variance, which equals layer 0 on normalised samples:
//! [`crate::audio_encoder::FeatureExtractor::forward_with`]). Only the samples and conv frames later
//! windows need are kept. [`EngineStream::finish`] runs one last window ending at the clip's end
//! for the frames left, up to `T = frame_count(samples)`, exactly once, its new conv frames with
//! the whole clip's statistics.
//!
//! Every window is a fixed function of the samples (it starts and ends at sample indices fixed by
//! the hop index alone, and so do the statistics), so the output does not depend on how the audio
//! is chunked: it is bit for bit the same for 1-sample, 10 ms or 1 s chunks.
//!
//! # Distance from the offline engine
//! The stream differs from [`crate::NeuralEngine`]'s output in two parts, which
//! [`offline_on_stream_grid`] separates (the offline network on the whole clip, on the stream's
//! time grid):
//! - **the window**: wav2vec 2.0's transformer (and its positional conv, which spans about +-1 s)
//!   attends only within the window and sees only `lookahead_s` past a hop's last frame; and the
//!   statistics are the audio's so far, not the clip's (at a speech onset after silence they
//!   differ most).
//! - **the time grid**. Offline, frame `g` reads the conv features at position
//!   `g * (L - 1) / (T - 1)` (linear interpolation with `align_corners` over the whole clip, `L`
//!   conv frames, `T` video frames), which depends on the clip's length. A stream does not know the
//!   length, so it uses that mapping's limit for long clips, `g * 16000 / (60 * 320)` = `5 g / 6`:
//!   each frame reads the audio at its own time (clamped to the last conv frame at the clip's end,
//!   as offline). The two agree at frame 0; at frame `g` the offline position lags by
//!   `g / T * (0.42 - 0.83 a + b)` conv frames (`a`, `b` in `0..1`, the fractions the floors in `T`
//!   and `L` drop): between 0.42 ahead and 1.42 behind (8 to 28 ms) at the clip's last frame,
//!   proportionally less earlier.
//!
//! `benches/stream.rs` and the README give the measured distances; `tests/stream.rs` bounds them
//! on the test model.
//!
//! # Latency
//! [`EngineStream::lookahead_s`] is the worst-case algorithmic latency over all frames, measured
//! from a frame's start time `t / 60`: the first frame of a hop waits for the rest of the hop, for
//! the look-ahead, and for the end of the receptive field (25 ms) of the conv frame it reads, with
//! the window's end rounded up to the conv grid (up to 20 ms). Compute time comes on top.

use std::ops::Range;

use candle_core::Tensor;
use emoface::CONTROL_COUNT;
use emoface::animation::{FPS, Frame};
use emoface::audio::{NORMALISE_EPS, SAMPLE_RATE, frame_count, normalise};
use emoface::emotion::{EMOTION_COUNT, EmotionTrack};
use emoface::engine::{EngineError, EngineStream};
use serde::{Deserialize, Serialize};

use crate::audio_encoder::{GROUP_NORM_EPS, Layer0Moments};
use crate::error::NeuralError;
use crate::model::EmoFace;
use crate::nn::Precision;

/// Seconds of audio in each window, by default.
pub const DEFAULT_CONTEXT_S: f64 = 1.0;
/// Frames made per window by default in bf16 (6 = 100 ms): keeps up on 2 cores with AMX.
pub const DEFAULT_HOP_FRAMES_BF16: usize = 6;
/// Frames made per window by default in f32 (15 = 250 ms): f32 reads twice the weight bytes a hop.
pub const DEFAULT_HOP_FRAMES_F32: usize = 15;
/// Audio beyond a hop's last frame that its window waits for, by default.
pub const DEFAULT_LOOKAHEAD_S: f64 = 0.0;

/// Longest window and look-ahead a setting may ask for, in seconds.
const MAX_SECONDS: f64 = 60.0;
/// Most frames per hop (10 s).
const MAX_HOP_FRAMES: usize = 600;
/// Conv frames kept before a window's start, so that the last window (which may end earlier than
/// planned, at the clip's end) still has its samples.
const KEEP_MARGIN: usize = 2;

/// Settings of the neural engine's stream.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamSettings {
    /// Seconds of audio each window holds (the transformer's whole context).
    pub context_s: f64,
    /// Frames made per window (at 60 fps; 6 = 100 ms). The first frame of a hop waits for the rest.
    pub hop_frames: usize,
    /// Seconds of audio past a hop's last frame that its window includes.
    pub lookahead_s: f64,
}

/// The f32 defaults ([`StreamSettings::for_precision`]).
impl Default for StreamSettings {
    fn default() -> Self {
        Self::for_precision(Precision::F32)
    }
}

impl StreamSettings {
    /// Defaults that keep up in real time on the 2-core development machine with the base-size
    /// model (measured in the README), for a model loaded in `precision`.
    pub fn for_precision(precision: Precision) -> Self {
        Self {
            context_s: DEFAULT_CONTEXT_S,
            hop_frames: match precision {
                Precision::F32 => DEFAULT_HOP_FRAMES_F32,
                Precision::Bf16 => DEFAULT_HOP_FRAMES_BF16,
            },
            lookahead_s: DEFAULT_LOOKAHEAD_S,
        }
    }

    /// Check the settings against a model's conv stack; the error says what to change.
    pub fn validate(&self, model: &EmoFace) -> Result<(), NeuralError> {
        Plan::new(self, model).map(|_| ())
    }

    /// Worst-case algorithmic latency in seconds of these settings on `model` (see
    /// [`EngineStream::lookahead_s`]).
    pub fn latency_s(&self, model: &EmoFace) -> Result<f64, NeuralError> {
        Plan::new(self, model).map(|p| p.latency_s())
    }
}

/// The schedule of windows, in integers: samples, conv frames (`conv_hop` samples apart, each
/// reading `field` samples) and 60 fps frames.
#[derive(Clone, Debug)]
struct Plan {
    hop: usize,
    lookahead: usize,
    /// Conv frames in a full window.
    window: usize,
    conv_hop: usize,
    field: usize,
}

const SR: usize = SAMPLE_RATE as usize;
const RATE: usize = FPS as usize;

impl Plan {
    fn new(s: &StreamSettings, model: &EmoFace) -> Result<Self, NeuralError> {
        let bad = |m: String| Err(NeuralError::StreamSettings(m));
        if !(1..=MAX_HOP_FRAMES).contains(&s.hop_frames) {
            return bad(format!(
                "hop_frames {} must be within 1..={MAX_HOP_FRAMES}",
                s.hop_frames
            ));
        }
        if !(s.lookahead_s.is_finite() && (0.0..=MAX_SECONDS).contains(&s.lookahead_s)) {
            return bad(format!(
                "lookahead_s {} must be within 0..={MAX_SECONDS}",
                s.lookahead_s
            ));
        }
        if !(s.context_s.is_finite() && s.context_s > 0.0 && s.context_s <= MAX_SECONDS) {
            return bad(format!(
                "context_s {} must be above 0 and at most {MAX_SECONDS}",
                s.context_s
            ));
        }
        let audio = &model.config().audio;
        let (conv_hop, field) = (audio.hop(), audio.receptive_field());
        let context = (s.context_s * SR as f64).round() as usize;
        let plan = Self {
            hop: s.hop_frames,
            lookahead: (s.lookahead_s * SR as f64).round() as usize,
            window: if context >= field {
                (context - field) / conv_hop + 1
            } else {
                0
            },
            conv_hop,
            field,
        };
        // The window must reach back to the conv frame below every hop's first frame.
        let need = plan
            .period()
            .map(|k| plan.j_hi(k) + 1 - plan.conv_floor(k * plan.hop))
            .max()
            .unwrap_or(1);
        if plan.window < need {
            let min_s = ((need - 1) * conv_hop + field) as f64 / SR as f64;
            return bad(format!(
                "context_s {} is too short for hop_frames {} and lookahead_s {}: the window must \
                 reach from a hop's first frame to its look-ahead, at least {min_s:.3} s",
                s.context_s, s.hop_frames, s.lookahead_s
            ));
        }
        Ok(plan)
    }

    /// Hops after which the schedule repeats, shifted by whole conv frames.
    fn period(&self) -> std::ops::Range<usize> {
        let p = RATE * self.conv_hop / gcd(SR, RATE * self.conv_hop);
        let q = RATE / gcd(SR, RATE);
        0..p / gcd(p, q) * q
    }

    /// Conv position of frame `g` is `g * SR / (RATE * conv_hop)`; its floor and ceiling.
    fn conv_floor(&self, g: usize) -> usize {
        g * SR / (RATE * self.conv_hop)
    }

    fn conv_ceil(&self, g: usize) -> usize {
        (g * SR).div_ceil(RATE * self.conv_hop)
    }

    /// Last conv frame of hop `k`'s window.
    fn j_hi(&self, k: usize) -> usize {
        let f1 = (k + 1) * self.hop;
        let end = (f1 * SR).div_ceil(RATE) + self.lookahead;
        let by_lookahead = if end >= self.field {
            (end - self.field).div_ceil(self.conv_hop)
        } else {
            0
        };
        by_lookahead.max(self.conv_ceil(f1 - 1))
    }

    /// First conv frame of hop `k`'s window.
    fn j_lo(&self, k: usize) -> usize {
        (self.j_hi(k) + 1).saturating_sub(self.window)
    }

    /// Samples hop `k` waits for.
    fn threshold(&self, k: usize) -> usize {
        self.j_hi(k) * self.conv_hop + self.field
    }

    /// Worst wait over all frames: hop `k`'s first frame starts at `k * hop / 60` s.
    fn latency_s(&self) -> f64 {
        self.period()
            .map(|k| self.threshold(k) as f64 / SR as f64 - (k * self.hop) as f64 / f64::from(FPS))
            .fold(0.0, f64::max)
    }
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// The neural engine on a live stream: 16 kHz samples in, frames out once their hop's window has
/// been heard. See the [module documentation](self) for the algorithm, its latency and its distance
/// from the offline engine.
pub struct NeuralStream<'a> {
    model: &'a EmoFace,
    plan: Plan,
    emotion: EmotionTrack,
    /// Raw samples from absolute index `offset` on.
    buffer: Vec<f32>,
    offset: usize,
    received: usize,
    /// Moments of the raw samples before `heard` (the input normalisation's) and of layer 0's
    /// output on them (its GroupNorm's): the clip's statistics as far as it has been heard.
    input: Moments,
    layer0: Layer0Moments,
    heard: usize,
    /// Conv frames `conv_offset..conv_done`, each computed once, `channels` values a frame.
    conv: Vec<f32>,
    channels: usize,
    conv_offset: usize,
    conv_done: usize,
    hops: usize,
    emitted: usize,
    finished: bool,
}

impl<'a> NeuralStream<'a> {
    /// A stream over `model` with the given settings (checked) and emotion track.
    pub fn new(
        model: &'a EmoFace,
        settings: &StreamSettings,
        emotion: EmotionTrack,
    ) -> Result<Self, NeuralError> {
        let plan = Plan::new(settings, model)?;
        // A stream's first windows are short, and products of few rows run on packed weights,
        // which a model reading its weights in place packs on first use (`cpu::packed`): one tiny
        // forward here packs them now, not during the first hop (0.6 s for the base model).
        model.forward(&vec![0.0; model.min_samples()], &[[0.0; EMOTION_COUNT]])?;
        Ok(Self {
            model,
            plan,
            emotion,
            buffer: Vec::new(),
            offset: 0,
            received: 0,
            input: Moments::default(),
            layer0: model.feature_extractor().layer0_moments(),
            heard: 0,
            conv: Vec::new(),
            channels: conv_channels(model),
            conv_offset: 0,
            conv_done: 0,
            hops: 0,
            emitted: 0,
            finished: false,
        })
    }

    /// Samples held now (what the conv frames and statistics still need, plus what arrived since).
    pub fn buffered(&self) -> usize {
        self.buffer.len()
    }

    /// Raw samples `from..to` (absolute indices).
    fn samples(&self, from: usize, to: usize) -> &[f32] {
        &self.buffer[from - self.offset..to - self.offset]
    }

    /// Take the samples up to `end` into the statistics: the input's moments, and layer 0's
    /// output frames that end by then.
    fn hear(&mut self, end: usize) -> Result<(), NeuralError> {
        if end <= self.heard {
            return Ok(());
        }
        for &x in &self.buffer[self.heard - self.offset..end - self.offset] {
            self.input.add(x);
        }
        let extractor = self.model.feature_extractor();
        let (stride, kernel) = extractor.layer0_shape();
        let done = extractor.layer0_frames(self.heard);
        let to = extractor.layer0_frames(end);
        if to > done {
            let span =
                &self.buffer[done * stride - self.offset..(to - 1) * stride + kernel - self.offset];
            extractor.add_layer0_moments(span, &mut self.layer0)?;
        }
        self.heard = end;
        Ok(())
    }

    /// Compute conv frames up to `j_hi` (inclusive) that are not yet known, with the statistics
    /// heard so far.
    fn convolve(&mut self, j_hi: usize) -> Result<(), NeuralError> {
        if j_hi < self.conv_done {
            return Ok(());
        }
        let p = &self.plan;
        let (start, end) = (self.conv_done * p.conv_hop, j_hi * p.conv_hop + p.field);
        let (_, var) = self.input.mean_var();
        let eps = GROUP_NORM_EPS * (var + NORMALISE_EPS);
        let frames = self.model.feature_extractor().forward_with(
            self.samples(start, end),
            &self.layer0,
            eps,
        )?;
        self.conv.extend(frames.flatten_all()?.to_vec1::<f32>()?);
        self.conv_done = j_hi + 1;
        Ok(())
    }

    /// Run the window of conv frames `j_lo..=j_hi` (heard up to its end) and return its frames
    /// `from..to`.
    fn window(
        &mut self,
        j_lo: usize,
        j_hi: usize,
        rows_end: usize,
        emit: Range<usize>,
    ) -> Result<Vec<Frame>, NeuralError> {
        self.convolve(j_hi)?;
        let conv = &self.conv[(j_lo - self.conv_offset) * self.channels..];
        let rows = Rows {
            j_lo,
            j_hi,
            end: rows_end,
        };
        run_window(self.model, &self.emotion, conv, rows, emit)
    }

    /// Drop the samples and conv frames no later window needs.
    fn trim(&mut self) {
        let p = &self.plan;
        let extractor = self.model.feature_extractor();
        let next_layer0 = extractor.layer0_frames(self.heard) * extractor.layer0_shape().0;
        let keep = (self.conv_done * p.conv_hop).min(next_layer0);
        if keep > self.offset {
            let drop = (keep - self.offset).min(self.buffer.len());
            self.buffer.drain(..drop);
            self.offset += drop;
        }
        // The last window may end early, at the clip's end, and so start early too.
        let keep = p
            .j_lo(self.hops)
            .min(self.conv_done.saturating_sub(KEEP_MARGIN));
        if keep > self.conv_offset {
            self.conv.drain(..(keep - self.conv_offset) * self.channels);
            self.conv_offset = keep;
        }
    }

    fn push_inner(&mut self, samples: &[f32]) -> Result<Vec<Frame>, NeuralError> {
        self.buffer.extend_from_slice(samples);
        self.received += samples.len();
        let mut out = Vec::new();
        while self.plan.threshold(self.hops) <= self.received {
            let k = self.hops;
            let (j_lo, j_hi) = (self.plan.j_lo(k), self.plan.j_hi(k));
            self.hear(self.plan.threshold(k))?;
            let rows_end = j_hi * RATE * self.plan.conv_hop / SR + 1;
            let f0 = self.emitted;
            let f1 = f0 + self.plan.hop;
            out.extend(self.window(j_lo, j_hi, rows_end, f0..f1)?);
            self.emitted = f1;
            self.hops += 1;
            self.trim();
        }
        Ok(out)
    }

    fn finish_inner(&mut self) -> Result<Vec<Frame>, NeuralError> {
        if self.finished {
            return Ok(Vec::new());
        }
        let n = self.received;
        let field = self.plan.field;
        if n < field {
            return Err(NeuralError::TooShort {
                samples: n,
                min: field,
            });
        }
        let t = frame_count(n);
        let mut out = Vec::new();
        if self.emitted < t {
            // One window ending at the clip's end for every frame left (fewer than a hop plus
            // the look-ahead): it starts where hop `hops` would have started, and the frames it
            // computes use the whole clip's statistics, as offline.
            let last = (n - field) / self.plan.conv_hop;
            let j_hi = self.plan.j_hi(self.hops).min(last);
            let j_lo = self.plan.j_lo(self.hops).min(j_hi).max(self.conv_offset);
            self.hear(n)?;
            out = self.window(j_lo, j_hi, t, self.emitted..t)?;
            self.emitted = t;
        }
        self.finished = true;
        self.buffer = Vec::new();
        self.conv = Vec::new();
        Ok(out)
    }
}

/// Running mean and variance (Welford's, in f64: exact enough for hours of audio).
#[derive(Clone, Copy, Debug, Default)]
struct Moments {
    n: f64,
    mean: f64,
    m2: f64,
}

impl Moments {
    fn add(&mut self, x: f32) {
        let x = f64::from(x);
        self.n += 1.0;
        let d = x - self.mean;
        self.mean += d / self.n;
        self.m2 += d * (x - self.mean);
    }

    /// Mean and population variance.
    fn mean_var(&self) -> (f64, f64) {
        let var = if self.n > 0.0 { self.m2 / self.n } else { 0.0 };
        (self.mean, var)
    }
}

/// A window: conv frames `j_lo..=j_hi`, and 60 fps rows from the first whose position is inside
/// it to `end` (exclusive). Rows past `j_hi` (only at the clip's end) read conv frame `j_hi`, as
/// the offline interpolation clamps at the clip's last conv frame.
#[derive(Clone, Copy)]
struct Rows {
    j_lo: usize,
    j_hi: usize,
    end: usize,
}

/// The network on a window: `conv` holds its conv frames from `j_lo` on (at least to `j_hi`);
/// the frames `emit` of the clip come back.
fn run_window(
    model: &EmoFace,
    emotion: &EmotionTrack,
    conv: &[f32],
    rows: Rows,
    emit: Range<usize>,
) -> Result<Vec<Frame>, NeuralError> {
    let Rows { j_lo, j_hi, end } = rows;
    let channels = conv_channels(model);
    // Frame g reads conv position g * SR / (RATE * conv_hop), in exact integers.
    let den = RATE * model.config().audio.hop();
    let first = (j_lo * den).div_ceil(SR);
    let mut features = vec![0f32; (end - first) * channels];
    for (g, row) in (first..end).zip(features.chunks_exact_mut(channels)) {
        let num = g * SR;
        let i0 = num / den;
        if i0 >= j_hi {
            row.copy_from_slice(&conv[(j_hi - j_lo) * channels..][..channels]);
            continue;
        }
        let lambda1 = (num % den) as f32 / den as f32;
        let lambda0 = 1.0 - lambda1;
        let a = &conv[(i0 - j_lo) * channels..][..channels];
        let b = &conv[(i0 + 1 - j_lo) * channels..][..channels];
        for ((o, &a), &b) in row.iter_mut().zip(a).zip(b) {
            *o = lambda0 * a + lambda1 * b;
        }
    }
    let features = Tensor::from_vec(features, (end - first, channels), model.device())?;
    let weights: Vec<_> = (first..end)
        .map(|g| emotion.weights_at(g as f64 / f64::from(FPS)))
        .collect();
    let y = model.decode_rows(
        &features,
        first,
        &weights,
        emit.start - first..emit.end - first,
    )?;
    let flat = y.flatten_all()?.to_vec1::<f32>()?;
    Ok(flat
        .chunks_exact(CONTROL_COUNT)
        .map(|c| {
            let mut f = [0f32; CONTROL_COUNT];
            f.copy_from_slice(c);
            f
        })
        .collect())
}

/// Values per conv frame: the conv stack's last width.
fn conv_channels(model: &EmoFace) -> usize {
    model.config().audio.conv_dim.last().copied().unwrap_or(0)
}

/// The offline network on the whole clip (one pass, the clip's normalisation and GroupNorm
/// statistics) but on the stream's time grid: what a stream with an unbounded window would give.
/// A stream's distance from this is its windowing's; this one's distance from the offline engine
/// is the time mapping's (see the [module documentation](self)). `samples` are raw 16 kHz samples.
pub fn offline_on_stream_grid(
    model: &EmoFace,
    samples: &[f32],
    emotion: &EmotionTrack,
) -> Result<Vec<Frame>, NeuralError> {
    let conv = model.feature_extractor().forward(&normalise(samples))?;
    let rows = Rows {
        j_lo: 0,
        j_hi: conv.dim(0)? - 1,
        end: frame_count(samples.len()),
    };
    let conv = conv.flatten_all()?.to_vec1::<f32>()?;
    run_window(model, emotion, &conv, rows, 0..rows.end)
}

pub(crate) fn engine_error(e: NeuralError) -> EngineError {
    match e {
        NeuralError::StreamSettings(m) => EngineError::Settings(m),
        e => EngineError::Run(e.to_string()),
    }
}

impl EngineStream for NeuralStream<'_> {
    fn push(&mut self, samples: &[f32]) -> Result<Vec<Frame>, EngineError> {
        if self.finished {
            return Err(EngineError::Run(
                "the stream has finished; start a new one".into(),
            ));
        }
        let first = self.emitted;
        let frames = self.push_inner(samples).map_err(engine_error)?;
        crate::engine::check_output(&frames, first)?;
        Ok(frames)
    }

    fn finish(&mut self) -> Result<Vec<Frame>, EngineError> {
        let first = self.emitted;
        let frames = self.finish_inner().map_err(engine_error)?;
        crate::engine::check_output(&frames, first)?;
        Ok(frames)
    }

    fn set_emotion(&mut self, emotion: EmotionTrack) {
        self.emotion = emotion;
    }

    fn emotion(&self) -> &EmotionTrack {
        &self.emotion
    }

    fn frames_out(&self) -> usize {
        self.emitted
    }

    fn lookahead_s(&self) -> f64 {
        self.plan.latency_s()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(hop: usize, lookahead_s: f64, context_s: f64) -> Plan {
        let mut p = Plan {
            hop,
            lookahead: (lookahead_s * SR as f64).round() as usize,
            window: 0,
            conv_hop: 320,
            field: 400,
        };
        p.window = ((context_s * SR as f64) as usize - 400) / 320 + 1;
        p
    }

    #[test]
    fn schedule_repeats_and_covers_each_hop() {
        for hop in [1, 2, 3, 5, 6, 7, 12] {
            for la in [0.0, 0.013, 0.05, 0.2] {
                let p = plan(hop, la, 2.0);
                let period = p.period().end;
                for k in 0..200 {
                    let (f0, f1) = (k * hop, (k + 1) * hop);
                    // Every frame of the hop interpolates between conv frames inside the window.
                    assert!(p.j_lo(k) <= p.conv_floor(f0) && p.conv_ceil(f1 - 1) <= p.j_hi(k));
                    // The window has heard the look-ahead past the hop's last frame.
                    assert!(p.threshold(k) as f64 >= f1 as f64 * 800.0 / 3.0 + la * 16e3 - 0.5);
                    // Less than one conv hop more than that (or the interpolation's own need).
                    let need = (p.conv_ceil(f1 - 1) * 320 + 400) as f64;
                    let by_la = f1 as f64 * 800.0 / 3.0 + la * 16e3 + 322.0;
                    assert!((p.threshold(k) as f64) <= need.max(by_la));
                    let shifted = p.threshold(k + period) - p.threshold(k);
                    assert_eq!(shifted * 60, period * hop * 16_000);
                }
            }
        }
    }

    #[test]
    fn latency_of_the_defaults_and_of_100_ms_hops() {
        // Hop 3, no look-ahead: the worst first frame waits 1200 samples.
        assert!((plan(3, 0.0, 1.0).latency_s() - 0.075).abs() < 1e-9);
        // Hop 6: 2000 samples (100 ms of hop, 25 ms of receptive field).
        assert!((plan(6, 0.0, 1.0).latency_s() - 0.125).abs() < 1e-9);
    }
}
