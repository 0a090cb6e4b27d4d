//! Sample-rate conversion to 16 kHz.
//!
//! rubato's synchronous `Fft` resampler: a windowed-sinc (Blackman-Harris) low-pass applied by FFT
//! convolution, of the same quality as its asynchronous sinc resampler. It is used rather than the
//! asynchronous one because its delay is exactly half an FFT block, a whole number of output samples
//! that [`StreamResampler`] removes; the asynchronous sinc resampler's reported delay is rounded to whole
//! samples and left the output shifted by up to half a sample (0.33 samples at 48 kHz, 0.56 at
//! 44.1 kHz, measured), a 6-10 % error on a 440 Hz tone. It is also several times faster.

use rubato::audioadapter_buffers::direct::InterleavedSlice;
use rubato::{Fft, FixedSync, Indexing, Resampler, WindowFunction};

use super::{AudioError, SAMPLE_RATE};

/// Sample rates accepted, from telephone-band lows to the highest studio rate. Outside this range a
/// rate is a damaged header, and an FFT block built from it could need gigabytes.
pub(super) const RATES: std::ops::RangeInclusive<u32> = 1_000..=768_000;

/// Smallest FFT block, in output samples, of whole-clip resampling. The anti-aliasing filter is one
/// block long, so this sets its transition width: 1024 output samples put the cutoff within 1 % of
/// 8 kHz.
const MIN_BLOCK_OUT: usize = 1024;

/// Smallest FFT block of a live stream: a sample waits for its block to fill and then for the
/// filter's delay of half a block, so 256 output samples (16 ms) cost 24 ms of latency; the cutoff
/// moves to within about 4 % of 8 kHz, above the band that carries speech.
pub const LIVE_BLOCK_OUT: usize = 256;

/// Resample mono `samples` at `rate` Hz to 16 kHz.
///
/// The output has `round(n * 16000 / rate)` samples and is aligned in time with the input (the
/// filter's delay is removed). 16 kHz input is returned unchanged, bit for bit.
pub fn resample_to_16k(samples: &[f32], rate: u32) -> Result<Vec<f32>, AudioError> {
    if rate == SAMPLE_RATE {
        return Ok(samples.to_vec());
    }
    let mut resampler = whole_clip(rate)?;
    let mut out = resampler.push(samples)?;
    out.extend(resampler.finish()?);
    Ok(out)
}

/// The stream [`resample_to_16k`] runs, for decoders that resample packet by packet.
pub(super) fn whole_clip(rate: u32) -> Result<StreamResampler, AudioError> {
    StreamResampler::with_block(rate, MIN_BLOCK_OUT)
}

/// Resampling to 16 kHz as the audio arrives: chunks of any size in, 16 kHz samples out once
/// their FFT block has been heard. Pushing a clip and finishing gives what [`resample_to_16k`]
/// gives with the same block (the same blocks, the same delay removed, the same length), however
/// the clip is chunked.
pub struct StreamResampler {
    rate: u32,
    /// `None` at 16 kHz: samples pass through unchanged.
    fft: Option<Fft<f32>>,
    block_in: usize,
    pending: Vec<f32>,
    /// Output samples still to drop: the filter's delay.
    to_trim: usize,
    received: usize,
    produced: usize,
    finished: bool,
}

impl StreamResampler {
    /// A stream from `rate` Hz with the live block ([`LIVE_BLOCK_OUT`]).
    pub fn new(rate: u32) -> Result<Self, AudioError> {
        Self::with_block(rate, LIVE_BLOCK_OUT)
    }

    /// A stream from `rate` Hz whose FFT blocks hold at least `min_block_out` output samples.
    pub fn with_block(rate: u32, min_block_out: usize) -> Result<Self, AudioError> {
        let fail = |detail: String| AudioError::Resample { rate, detail };
        if !RATES.contains(&rate) {
            return Err(fail(format!(
                "sample rates from {} to {} Hz are supported",
                RATES.start(),
                RATES.end()
            )));
        }
        let mut stream = Self {
            rate,
            fft: None,
            block_in: 1,
            pending: Vec::new(),
            to_trim: 0,
            received: 0,
            produced: 0,
            finished: false,
        };
        if rate == SAMPLE_RATE {
            return Ok(stream);
        }
        let (rate_in, rate_out) = (rate as usize, SAMPLE_RATE as usize);
        let gcd = gcd(rate_in, rate_out);
        // Blocks must hold whole periods of the rate ratio (rate/gcd samples in, 16000/gcd out); a
        // power-of-two count of them keeps the FFT sizes as smooth as the rates allow (3072 -> 1024
        // for 48 kHz, 3528 -> 1280 for 44.1 kHz).
        let periods = min_block_out
            .max(1)
            .div_ceil(rate_out / gcd)
            .next_power_of_two();
        stream.block_in = periods * (rate_in / gcd);
        // With FixedSync::Both and one sub-chunk, a chunk of `block_in` frames is exactly one FFT
        // block, and its delay is exactly half a block of output samples.
        let fft = Fft::<f32>::new_custom(
            rate_in,
            rate_out,
            stream.block_in,
            1,
            1,
            WindowFunction::BlackmanHarris2,
            FixedSync::Both,
        )
        .map_err(|e| fail(e.to_string()))?;
        stream.to_trim = fft.output_delay();
        stream.fft = Some(fft);
        Ok(stream)
    }

    /// The input's sample rate.
    pub fn rate(&self) -> u32 {
        self.rate
    }

    /// Worst-case delay in seconds from a sample's arrival to its 16 kHz output: a whole block
    /// to fill, then the filter's delay. 0 at 16 kHz.
    pub fn latency_s(&self) -> f64 {
        match &self.fft {
            None => 0.0,
            Some(fft) => {
                self.block_in as f64 / f64::from(self.rate)
                    + fft.output_delay() as f64 / f64::from(SAMPLE_RATE)
            }
        }
    }

    /// Add samples at the input rate; returns the 16 kHz samples that became final.
    pub fn push(&mut self, samples: &[f32]) -> Result<Vec<f32>, AudioError> {
        if self.finished {
            return Err(self.fail("the stream has finished".into()));
        }
        self.received += samples.len();
        if self.fft.is_none() {
            self.produced += samples.len();
            return Ok(samples.to_vec());
        }
        self.pending.extend_from_slice(samples);
        let mut out = Vec::new();
        let blocks = self.pending.len() / self.block_in;
        for b in 0..blocks {
            let start = b * self.block_in;
            self.block(start, None, &mut out)?;
        }
        self.pending.drain(..blocks * self.block_in);
        Ok(out)
    }

    /// The input has ended: the last samples, up to `round(n * 16000 / rate)` in all.
    pub fn finish(&mut self) -> Result<Vec<f32>, AudioError> {
        if self.finished {
            return Ok(Vec::new());
        }
        self.finished = true;
        let total = output_len(self.received, self.rate);
        let mut out = Vec::new();
        if self.fft.is_none() || self.received == 0 {
            return Ok(out);
        }
        // The partial block padded with silence, then silence until the delayed tail is out.
        let mut partial = Some(self.pending.len());
        self.pending.resize(self.block_in, 0.0);
        while self.produced < total {
            self.block(0, partial, &mut out)?;
            partial = Some(0);
        }
        let surplus = self.produced - total;
        out.truncate(out.len() - surplus);
        self.produced = total;
        self.pending = Vec::new();
        Ok(out)
    }

    /// Resample the block of `pending` at `start` (or its first `partial` samples, the rest
    /// silence), appending the output past the delay to `out`.
    fn block(
        &mut self,
        start: usize,
        partial: Option<usize>,
        out: &mut Vec<f32>,
    ) -> Result<(), AudioError> {
        let (rate, block_in) = (self.rate, self.block_in);
        let fail = |detail: String| AudioError::Resample { rate, detail };
        let Some(fft) = self.fft.as_mut() else {
            return Ok(());
        };
        let chunk = &self.pending[start..start + block_in];
        let input = InterleavedSlice::new(chunk, 1, block_in).map_err(|e| fail(e.to_string()))?;
        let indexing = Indexing {
            input_offset: 0,
            output_offset: 0,
            partial_len: partial,
            active_channels_mask: None,
        };
        let y = fft
            .process(&input, Some(&indexing))
            .map_err(|e| fail(e.to_string()))?
            .take_data();
        let skip = self.to_trim.min(y.len());
        self.to_trim -= skip;
        self.produced += y.len() - skip;
        out.extend_from_slice(&y[skip..]);
        Ok(())
    }

    fn fail(&self, detail: String) -> AudioError {
        AudioError::Resample {
            rate: self.rate,
            detail,
        }
    }
}

/// `round(n * 16000 / rate)` in integers, halves rounding up.
fn output_len(n: usize, rate: u32) -> usize {
    let rate = u128::from(rate);
    ((n as u128 * u128::from(SAMPLE_RATE) * 2 + rate) / (2 * rate)) as usize
}

fn gcd(mut a: usize, mut b: usize) -> usize {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}
