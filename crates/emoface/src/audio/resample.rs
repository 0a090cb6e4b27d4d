//! Sample-rate conversion to 16 kHz.
//!
//! rubato's synchronous `Fft` resampler: a windowed-sinc (Blackman-Harris) low-pass applied by FFT
//! convolution, of the same quality as its asynchronous sinc resampler. It is used rather than the
//! asynchronous one because its delay is exactly half an FFT block, a whole number of output samples
//! that `process_all` removes; the asynchronous sinc resampler's reported delay is rounded to whole
//! samples and left the output shifted by up to half a sample (0.33 samples at 48 kHz, 0.56 at
//! 44.1 kHz, measured), a 6-10 % error on a 440 Hz tone. It is also several times faster.

use rubato::audioadapter_buffers::direct::InterleavedSlice;
use rubato::{Fft, FixedSync, Resampler, WindowFunction};

use super::{AudioError, SAMPLE_RATE};

/// Sample rates accepted, from telephone-band lows to the highest studio rate. Outside this range a
/// rate is a damaged header, and an FFT block built from it could need gigabytes.
pub(super) const RATES: std::ops::RangeInclusive<u32> = 1_000..=768_000;

/// Smallest FFT block, in output samples. The anti-aliasing filter is one block long, so this sets
/// its transition width: 1024 output samples put the cutoff within 1 % of 8 kHz.
const MIN_BLOCK_OUT: usize = 1024;

/// Resample mono `samples` at `rate` Hz to 16 kHz.
///
/// The output has `round(n * 16000 / rate)` samples and is aligned in time with the input (the
/// filter's delay is removed). 16 kHz input is returned unchanged, bit for bit.
pub fn resample_to_16k(samples: &[f32], rate: u32) -> Result<Vec<f32>, AudioError> {
    if rate == SAMPLE_RATE {
        return Ok(samples.to_vec());
    }
    let fail = |detail: String| AudioError::Resample { rate, detail };
    if !RATES.contains(&rate) {
        return Err(fail(format!(
            "sample rates from {} to {} Hz are supported",
            RATES.start(),
            RATES.end()
        )));
    }
    let out_len = output_len(samples.len(), rate);
    if samples.is_empty() {
        return Ok(Vec::new());
    }

    let (rate_in, rate_out) = (rate as usize, SAMPLE_RATE as usize);
    let gcd = gcd(rate_in, rate_out);
    // Blocks must hold whole periods of the rate ratio (rate/gcd samples in, 16000/gcd out); a
    // power-of-two count of them keeps the FFT sizes as smooth as the rates allow (3072 -> 1024 for
    // 48 kHz, 3528 -> 1280 for 44.1 kHz).
    let periods = MIN_BLOCK_OUT.div_ceil(rate_out / gcd).next_power_of_two();
    let block_in = periods * (rate_in / gcd);
    // With FixedSync::Both and one sub-chunk, a chunk of `block_in` frames is exactly one FFT block.
    let mut resampler = Fft::<f32>::new_custom(
        rate_in,
        rate_out,
        block_in,
        1,
        1,
        WindowFunction::BlackmanHarris2,
        FixedSync::Both,
    )
    .map_err(|e| fail(e.to_string()))?;
    let input =
        InterleavedSlice::new(samples, 1, samples.len()).map_err(|e| fail(e.to_string()))?;
    // process_all removes the delay and returns ceil(n * 16000 / rate) samples.
    let mut out = resampler
        .process_all(&input, samples.len(), None)
        .map_err(|e| fail(e.to_string()))?
        .take_data();
    if out.len() < out_len {
        return Err(fail(format!(
            "the resampler returned {} samples, expected {out_len}",
            out.len()
        )));
    }
    out.truncate(out_len);
    Ok(out)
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
