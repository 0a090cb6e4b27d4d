//! Degraded copies of speech, for fitting a readout that holds in other recording conditions and
//! for measuring it there: white noise under the speech, a reverberant room around it, a telephone
//! line. Every copy keeps the samples' times, so the performance's curves stay true for it.

use std::fmt;

use rand::Rng;
use rand_distr::StandardNormal;
use realfft::RealFftPlanner;
use realfft::num_complex::Complex;
use sci_rs::signal::filter::design::{DigitalFilter, FilterBandType, FilterOutputType, butter_dyn};
use sci_rs::signal::filter::sosfilt_dyn;

/// The sample rate of every copy: the engine's.
const RATE: f64 = emoface::audio::SAMPLE_RATE as f64;
/// A room's tail starts this long after the direct sound: the first reflections of a small room.
const ROOM_ONSET_S: f64 = 0.005;
/// A telephone line's band, in Hz, and its filter's order.
pub const TELEPHONE_BAND_HZ: [f64; 2] = [300.0, 3400.0];
const TELEPHONE_ORDER: usize = 4;

/// One way of degrading speech.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Degradation {
    /// White noise this many dB below the speech level ([`speech_level`]).
    Noise { db_below: f64 },
    /// A room whose sound decays 60 dB in this many seconds ([`room_response`]).
    Room { rt60_s: f64 },
    /// A telephone line: the 300-3400 Hz band (4th-order Butterworth, as a line's filters are causal).
    Telephone,
}

impl fmt::Display for Degradation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Degradation::Noise { db_below } => write!(f, "noise {db_below} dB down"),
            Degradation::Room { rt60_s } => write!(f, "room {rt60_s} s"),
            Degradation::Telephone => write!(f, "telephone"),
        }
    }
}

impl Degradation {
    /// `samples` (16 kHz) degraded; `rng` draws the noise or the room.
    pub fn apply(&self, samples: &[f32], rng: &mut impl Rng) -> Vec<f32> {
        match *self {
            Degradation::Noise { db_below } => with_noise(samples, db_below, rng),
            Degradation::Room { rt60_s } => in_room(samples, rt60_s, rng),
            Degradation::Telephone => telephone(samples),
        }
    }
}

/// The speech level of `samples`: the RMS of the louder half of them (those whose magnitude is
/// above the median), so that pauses do not lower it.
pub fn speech_level(samples: &[f32]) -> f64 {
    level_over(samples, &louder_half(samples))
}

/// The RMS of the samples that `over` marks.
fn level_over(samples: &[f32], over: &[bool]) -> f64 {
    rms(samples
        .iter()
        .zip(over)
        .filter(|(_, o)| **o)
        .map(|(v, _)| *v))
}

/// Which samples are above the median magnitude.
fn louder_half(samples: &[f32]) -> Vec<bool> {
    let mut magnitudes: Vec<f32> = samples.iter().map(|v| v.abs()).collect();
    if magnitudes.is_empty() {
        return Vec::new();
    }
    let mid = magnitudes.len() / 2;
    let (_, &mut median, _) = magnitudes.select_nth_unstable_by(mid, f32::total_cmp);
    samples.iter().map(|v| v.abs() > median).collect()
}

fn rms(values: impl Iterator<Item = f32>) -> f64 {
    let (sum, n) = values.fold((0.0f64, 0usize), |(s, n), v| {
        (s + f64::from(v) * f64::from(v), n + 1)
    });
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

/// `samples` with Gaussian white noise `db_below` dB below their speech level.
pub fn with_noise(samples: &[f32], db_below: f64, rng: &mut impl Rng) -> Vec<f32> {
    let sd = speech_level(samples) * 10f64.powf(-db_below / 20.0);
    samples
        .iter()
        .map(|&v| v + (sd * rng.sample::<f64, _>(StandardNormal)) as f32)
        .collect()
}

/// A room's impulse response at 16 kHz, the statistical model of a diffuse field: the direct sound
/// (1 at sample 0), then from 5 ms on Gaussian noise whose envelope decays 60 dB in `rt60_s`
/// seconds, scaled so that the tail holds as much energy as the direct sound (a direct-to-
/// reverberant ratio of 0 dB: a talker a few metres from the microphone).
pub fn room_response(rt60_s: f64, rng: &mut impl Rng) -> Vec<f32> {
    let n = (RATE * rt60_s).round() as usize;
    let onset = (RATE * ROOM_ONSET_S) as usize;
    let mut tail: Vec<f64> = (0..n)
        .map(|i| {
            if i < onset {
                return 0.0;
            }
            let t = i as f64 / RATE;
            rng.sample::<f64, _>(StandardNormal) * 10f64.powf(-3.0 * t / rt60_s)
        })
        .collect();
    let energy = tail.iter().map(|v| v * v).sum::<f64>().sqrt();
    if energy > 0.0 {
        tail.iter_mut().for_each(|v| *v /= energy);
    }
    if let Some(first) = tail.first_mut() {
        *first = 1.0;
    }
    tail.into_iter().map(|v| v as f32).collect()
}

/// `samples` in a room of reverberation time `rt60_s` ([`room_response`]), as long as the dry
/// signal, at its speech level over the same samples.
pub fn in_room(samples: &[f32], rt60_s: f64, rng: &mut impl Rng) -> Vec<f32> {
    let wet = convolve(samples, &room_response(rt60_s, rng));
    let louder = louder_half(samples);
    let wet_level = level_over(&wet, &louder);
    if wet_level == 0.0 {
        return wet;
    }
    let gain = (level_over(samples, &louder) / wet_level) as f32;
    wet.into_iter().map(|v| v * gain).collect()
}

/// The first `x.len()` samples of the convolution of `x` with `h`, through one real FFT.
fn convolve(x: &[f32], h: &[f32]) -> Vec<f32> {
    if x.is_empty() || h.is_empty() {
        return vec![0.0; x.len()];
    }
    let len = (x.len() + h.len() - 1).next_power_of_two();
    let mut planner = RealFftPlanner::<f32>::new();
    let (forward, inverse) = (planner.plan_fft_forward(len), planner.plan_fft_inverse(len));
    let spectrum = |signal: &[f32]| {
        let mut input = forward.make_input_vec();
        input[..signal.len()].copy_from_slice(signal);
        let mut out = forward.make_output_vec();
        // Buffers of the planned lengths: the transform cannot fail.
        let _ = forward.process(&mut input, &mut out);
        out
    };
    let (a, b) = (spectrum(x), spectrum(h));
    let mut product: Vec<Complex<f32>> = a.iter().zip(&b).map(|(p, q)| p * q).collect();
    let mut out = inverse.make_output_vec();
    let _ = inverse.process(&mut product, &mut out);
    out.truncate(x.len());
    let scale = 1.0 / len as f32;
    out.iter_mut().for_each(|v| *v *= scale);
    out
}

/// `samples` (16 kHz) through a telephone line's band-pass, causally.
pub fn telephone(samples: &[f32]) -> Vec<f32> {
    let DigitalFilter::Sos(filter) = butter_dyn(
        TELEPHONE_ORDER,
        TELEPHONE_BAND_HZ.to_vec(),
        Some(FilterBandType::Bandpass),
        Some(false),
        Some(FilterOutputType::Sos),
        Some(RATE),
    ) else {
        unreachable!("butter with output Sos gives second-order sections")
    };
    let mut sos = filter.sos;
    sosfilt_dyn(samples.iter().map(|&v| f64::from(v)), &mut sos)
        .into_iter()
        .map(|v| v as f32)
        .collect()
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// A test signal: a 200 Hz tone whose loudness comes and goes, with pauses of silence.
    fn bursts(seconds: f64) -> Vec<f32> {
        (0..(RATE * seconds) as usize)
            .map(|i| {
                let t = i as f64 / RATE;
                let envelope = (std::f64::consts::PI * 2.0 * t).sin().max(0.0);
                (0.3 * envelope * (2.0 * std::f64::consts::PI * 200.0 * t).sin()) as f32
            })
            .collect()
    }

    #[test]
    fn noise_lies_the_asked_level_below_the_speech() {
        let speech = bursts(4.0);
        let noisy = with_noise(&speech, 20.0, &mut ChaCha8Rng::seed_from_u64(1));
        let noise: Vec<f32> = noisy.iter().zip(&speech).map(|(a, b)| a - b).collect();
        let db = 20.0 * (speech_level(&speech) / rms(noise.iter().copied())).log10();
        assert!((db - 20.0).abs() < 0.1, "{db} dB");
    }

    #[test]
    fn a_room_decays_60_db_in_its_reverberation_time() {
        // Schroeder's backward integration of the squared response: its level falls linearly in dB;
        // the fit from -5 to -25 dB, extrapolated to -60 dB (T20), is the reverberation time.
        for rt60 in [0.3, 0.7] {
            let h = room_response(rt60, &mut ChaCha8Rng::seed_from_u64(7));
            let mut tail: Vec<f64> = h[1..]
                .iter()
                .map(|&v| f64::from(v) * f64::from(v))
                .collect();
            let total: f64 = tail.iter().sum();
            assert!((total - 1.0).abs() < 1e-3, "tail energy {total}: DRR 0 dB");
            for i in (0..tail.len() - 1).rev() {
                tail[i] += tail[i + 1];
            }
            let db: Vec<f64> = tail.iter().map(|e| 10.0 * (e / total).log10()).collect();
            let at = |level: f64| db.iter().position(|&d| d <= level).unwrap() as f64 / RATE;
            let t20 = 3.0 * (at(-25.0) - at(-5.0));
            assert!(
                (t20 - rt60).abs() < 0.05 * rt60,
                "T20 {t20} s for RT60 {rt60} s"
            );
        }
    }

    #[test]
    fn a_room_keeps_the_speech_level_and_fills_the_pauses() {
        let speech = bursts(3.0);
        let wet = in_room(&speech, 0.7, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(wet.len(), speech.len());
        assert!((speech_level(&wet) / speech_level(&speech) - 1.0).abs() < 0.05);
        // The first pause (0.5-1.0 s) is silent dry and rings in the room.
        let pause = |x: &[f32]| {
            rms(x[(0.6 * RATE) as usize..(0.9 * RATE) as usize]
                .iter()
                .copied())
        };
        assert_eq!(pause(&speech), 0.0);
        assert!(pause(&wet) > 0.01 * speech_level(&speech));
    }

    #[test]
    fn convolution_matches_the_direct_sum() {
        let x: Vec<f32> = (0..300)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
            .collect();
        let h = [1.0, -0.5, 0.25, 0.0, 0.1];
        let direct: Vec<f32> = (0..x.len())
            .map(|n| {
                (0..h.len())
                    .filter(|&k| k <= n)
                    .map(|k| h[k] * x[n - k])
                    .sum()
            })
            .collect();
        for (a, b) in convolve(&x, &h).iter().zip(&direct) {
            assert!((a - b).abs() < 1e-5, "{a} {b}");
        }
    }

    #[test]
    fn a_telephone_line_passes_the_voice_band_only() {
        let tone = |hz: f64| -> Vec<f32> {
            (0..16_000)
                .map(|i| (2.0 * std::f64::consts::PI * hz * i as f64 / RATE).sin() as f32)
                .collect()
        };
        let gain = |hz: f64| {
            let out = telephone(&tone(hz));
            rms(out[8000..].iter().copied()) / rms(tone(hz)[8000..].iter().copied())
        };
        assert!((gain(1000.0) - 1.0).abs() < 0.05, "{}", gain(1000.0));
        assert!(gain(100.0) < 0.1 && gain(6000.0) < 0.1);
    }
}
