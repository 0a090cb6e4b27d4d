//! Where every decode loop puts its samples: mixed to mono, checked, counted against the clip limit
//! and resampled to 16 kHz as they arrive.
//!
//! Whatever the container or codec, a decoder hands each packet's samples to [`MonoSink::push`] (or a
//! gap to [`MonoSink::push_silence`]) before it keeps any of them. The running count stops a stream
//! that decodes to more than [`DecodeLimits::max_s`] at the packet that crosses it, before that packet
//! reaches the resampler; and as only 16 kHz samples are kept, memory follows the clip's length at
//! 16 kHz, not its rate.

use super::mp4_edits::{Edit, Window};
use super::resample::{RATES, StreamResampler};
use super::{AudioError, DecodeLimits, SAMPLE_RATE, check_samples};

/// Frames of silence resampled at a time.
const SILENCE_BLOCK: u64 = 1 << 16;

/// What a sink gives back.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Output {
    /// Resampled to 16 kHz, for [`super::Speech`].
    Speech,
    /// At the stream's own rate.
    Native,
}

/// Mono samples out of a decoder, at 16 kHz or the stream's own rate.
pub(super) struct MonoSink<'a> {
    limits: &'a DecodeLimits,
    output: Output,
    /// The track's edit list, turned into its window once the rate is known.
    edit: Option<Edit>,
    window: Option<Window>,
    /// Frames the edit presented (all, without one).
    kept: u64,
    /// Set by the first packet (or the header) that tells the rate; the resampler only for
    /// [`Output::Speech`].
    stream: Option<(u32, Option<StreamResampler>)>,
    /// Most frames the limit lets through at the stream's rate.
    max_frames: u64,
    /// Frames at the stream's rate taken so far, gaps included.
    frames: u64,
    /// Silence of gaps met before the rate was known.
    leading_silence: u64,
    mono: Vec<f32>,
    out: Vec<f32>,
}

impl<'a> MonoSink<'a> {
    pub(super) fn new(limits: &'a DecodeLimits, output: Output, edit: Option<Edit>) -> Self {
        Self {
            limits,
            output,
            edit,
            window: None,
            kept: 0,
            stream: None,
            max_frames: 0,
            frames: 0,
            leading_silence: 0,
            mono: Vec::new(),
            out: Vec::new(),
        }
    }

    /// Fix the stream's sample rate (a header's or a packet's); a later, different rate is an error.
    pub(super) fn set_rate(&mut self, rate: u32) -> Result<(), AudioError> {
        check_rate(rate)?;
        match &self.stream {
            Some((r, _)) if *r == rate => return Ok(()),
            Some((r, _)) => {
                return Err(AudioError::Decode {
                    file: None,
                    detail: format!("the sample rate changes mid-stream from {r} Hz to {rate} Hz"),
                });
            }
            None => {}
        }
        let resampler = match self.output {
            Output::Speech => Some(super::resample::whole_clip(rate)?),
            Output::Native => None,
        };
        self.stream = Some((rate, resampler));
        self.window = self.edit.map(|edit| edit.window(rate));
        // `as` saturates: a limit of hours at any rate fits in u64 with room to spare.
        self.max_frames = (self.limits.max_s * f64::from(rate)).floor() as u64;
        let gap = std::mem::take(&mut self.leading_silence);
        self.push_silence(gap)
    }

    /// The rate, once known.
    pub(super) fn rate(&self) -> Option<u32> {
        self.stream.as_ref().map(|(r, _)| *r)
    }

    /// Frames taken so far at the stream's rate, gaps included.
    pub(super) fn frames(&self) -> u64 {
        self.frames + self.leading_silence
    }

    /// Count `n` more frames against the limit; also where a cancelled decode stops.
    fn spend(&mut self, n: u64) -> Result<(), AudioError> {
        if self.limits.cancelled() {
            return Err(AudioError::Cancelled { file: None });
        }
        let after = self.frames.saturating_add(n);
        if after > self.max_frames {
            return Err(AudioError::TooLong {
                file: None,
                limit_s: self.limits.max_s,
            });
        }
        self.frames = after;
        Ok(())
    }

    /// Add a packet of `interleaved` samples, `channels` per frame, at the rate set before.
    pub(super) fn push(&mut self, interleaved: &[f32], channels: usize) -> Result<(), AudioError> {
        let Some(rate) = self.rate() else {
            return Err(AudioError::CorruptHeader {
                file: None,
                detail: "the stream has no sample rate".into(),
            });
        };
        if channels == 0 {
            return Err(AudioError::CorruptHeader {
                file: None,
                detail: "the stream has 0 channels".into(),
            });
        }
        let n = interleaved.len() / channels;
        let first = self.frames as usize;
        self.spend(n as u64)?;
        let mut mono = std::mem::take(&mut self.mono);
        mono.clear();
        mix_into(&mut mono, interleaved, channels);
        // Checked before resampling: the sinc filter would smear one NaN over hundreds of samples.
        check_samples(&mono, rate, first)?;
        let presented = self.present(mono.len());
        self.resample(&mono[presented])?;
        self.mono = mono;
        Ok(())
    }

    /// Add `n` frames of silence (a packet that failed to decode keeps its place in time).
    pub(super) fn push_silence(&mut self, n: u64) -> Result<(), AudioError> {
        if self.stream.is_none() {
            self.leading_silence = self.leading_silence.saturating_add(n);
            return Ok(());
        }
        self.spend(n)?;
        // In blocks: a long gap is as long as the limit allows, and needs no buffer that long.
        let zeros = vec![0.0; n.min(SILENCE_BLOCK) as usize];
        let mut left = n;
        while left > 0 {
            let k = left.min(SILENCE_BLOCK) as usize;
            let presented = self.present(k);
            self.resample(&zeros[presented])?;
            left -= k as u64;
        }
        Ok(())
    }

    /// Of the next `n` frames, the ones the edit list presents (all of them without one).
    fn present(&mut self, n: usize) -> std::ops::Range<usize> {
        let range = match &mut self.window {
            Some(window) => window.take(n),
            None => 0..n,
        };
        self.kept += range.len() as u64;
        range
    }

    fn resample(&mut self, mono: &[f32]) -> Result<(), AudioError> {
        match &mut self.stream {
            Some((_, Some(resampler))) => {
                let y = resampler.push(mono)?;
                self.out.extend_from_slice(&y);
            }
            Some((_, None)) => self.out.extend_from_slice(mono),
            None => {}
        }
        Ok(())
    }

    /// The samples as asked for, and their rate. A stream that never told its rate must have been
    /// empty.
    pub(super) fn finish(mut self) -> Result<(Vec<f32>, u32), AudioError> {
        let (rate, resampler) = match &mut self.stream {
            Some((rate, resampler)) => (*rate, resampler),
            None if self.leading_silence == 0 => return Ok((Vec::new(), SAMPLE_RATE)),
            None => {
                return Err(AudioError::CorruptHeader {
                    file: None,
                    detail: "the stream has no sample rate".into(),
                });
            }
        };
        let out_rate = match resampler {
            Some(resampler) => {
                let tail = resampler.finish()?;
                self.out.extend_from_slice(&tail);
                SAMPLE_RATE
            }
            None => rate,
        };
        // The edit's leading silence, at the output's rate (silence resamples to silence).
        if let Some(window) = &self.window {
            let delay = window.delay(self.kept);
            let delay = (u128::from(delay) * u128::from(out_rate) / u128::from(rate)) as usize;
            self.out.splice(0..0, std::iter::repeat_n(0.0, delay));
        }
        Ok((self.out, out_rate))
    }
}

/// A sample rate from a header, refused as corrupt when no real recording could have it.
pub(super) fn check_rate(rate: u32) -> Result<(), AudioError> {
    if RATES.contains(&rate) {
        return Ok(());
    }
    Err(AudioError::CorruptHeader {
        file: None,
        detail: format!(
            "the header claims a sample rate of {rate} Hz (supported: {} to {} Hz)",
            RATES.start(),
            RATES.end()
        ),
    })
}

/// Append the average of each frame of `interleaved` (`channels` samples per frame) to `mono`.
fn mix_into(mono: &mut Vec<f32>, interleaved: &[f32], channels: usize) {
    if channels == 1 {
        mono.extend_from_slice(interleaved);
        return;
    }
    let scale = 1.0 / channels as f32;
    mono.extend(
        interleaved
            .chunks_exact(channels)
            .map(|frame| frame.iter().sum::<f32>() * scale),
    );
}
