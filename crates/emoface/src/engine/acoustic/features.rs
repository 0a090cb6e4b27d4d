//! Acoustic analysis at the animation frame rate: band energies, voicing and pitch from the
//! autocorrelation, and the first two formants from an LPC envelope. Language-independent cues that
//! tell open vowels from close ones, rounded from spread, and fricatives, nasals and closures from vowels.

use std::sync::Arc;

use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};

use crate::animation::FPS;
use crate::audio::SAMPLE_RATE;

/// Analysis window: 32 ms at 16 kHz, long enough for two periods of a 70 Hz voice.
pub const WINDOW: usize = 512;
/// Transform length: twice the window, so that autocorrelation lags up to the window length do not wrap.
const FFT_LEN: usize = 2 * WINDOW;
/// Envelope transform length for formant peaks (31 Hz bins, refined by parabolic interpolation).
const ENVELOPE_LEN: usize = 512;
const LPC_ORDER: usize = 16;
const PRE_EMPHASIS: f32 = 0.97;
/// Pitch search range in Hz.
const F0_MIN: f32 = 70.0;
const F0_MAX: f32 = 400.0;

/// The speech band whose level stands for loudness: vowel formants without the voicing bar below
/// or the frication above (300-4000 Hz).
const BAND_SPEECH: (f32, f32) = (300.0, 4000.0);

/// Band edges in Hz: nasal murmur and voicing, vowel formants, palatal frication, alveolar frication.
const BAND_LOW: (f32, f32) = (60.0, 400.0);
const BAND_SONORANT: (f32, f32) = (400.0, 2500.0);
const BAND_MID: (f32, f32) = (2500.0, 4500.0);
const BAND_HIGH: (f32, f32) = (4500.0, 8000.0);

/// What one frame of audio tells about the mouth. Energies are mean-square powers in dB re full scale.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameFeatures {
    /// 60-8000 Hz.
    pub level_db: f32,
    /// 60-400 Hz: voicing bar, nasal murmur.
    pub low_db: f32,
    /// 400-2500 Hz: vowel formants F1/F2.
    pub sonorant_db: f32,
    /// 2500-4500 Hz: post-alveolar frication (sh).
    pub mid_db: f32,
    /// 4500-8000 Hz: alveolar frication (s).
    pub high_db: f32,
    /// 300-4000 Hz: the speech level.
    pub speech_db: f32,
    /// Normalised autocorrelation peak in the pitch range, 0 (noise) to 1 (periodic).
    pub voicing: f32,
    /// Fundamental frequency in Hz at the autocorrelation peak.
    pub f0_hz: f32,
    /// First formant in Hz, 0 when none was found.
    pub f1_hz: f32,
    /// Second formant in Hz, 0 when none was found.
    pub f2_hz: f32,
}

/// Sample index at the centre of animation frame `t`.
pub fn frame_centre(t: usize) -> i64 {
    ((t as f64 + 0.5) * f64::from(SAMPLE_RATE) / f64::from(FPS)).round() as i64
}

/// Per-frame analyser; holds its transforms and scratch buffers so that analysis allocates nothing.
pub struct Analyser {
    forward: Arc<dyn RealToComplex<f32>>,
    inverse: Arc<dyn ComplexToReal<f32>>,
    envelope: Arc<dyn RealToComplex<f32>>,
    window: Vec<f32>,
    /// Autocorrelation of the window itself, to undo its taper (Boersma 1993).
    window_acf: Vec<f32>,
    power_norm: f32,
    frame: Vec<f32>,
    spectrum: Vec<Complex<f32>>,
    acf: Vec<f32>,
    power: Vec<f32>,
    env_in: Vec<f32>,
    env_out: Vec<Complex<f32>>,
    scratch_fwd: Vec<Complex<f32>>,
    scratch_inv: Vec<Complex<f32>>,
    scratch_env: Vec<Complex<f32>>,
}

impl Default for Analyser {
    fn default() -> Self {
        Self::new()
    }
}

impl Analyser {
    pub fn new() -> Self {
        let mut planner = RealFftPlanner::<f32>::new();
        let forward = planner.plan_fft_forward(FFT_LEN);
        let inverse = planner.plan_fft_inverse(FFT_LEN);
        let envelope = planner.plan_fft_forward(ENVELOPE_LEN);
        let window: Vec<f32> = (0..WINDOW)
            .map(|n| {
                0.5 - 0.5 * (2.0 * std::f32::consts::PI * (n as f32 + 0.5) / WINDOW as f32).cos()
            })
            .collect();
        let window_power: f32 = window.iter().map(|w| w * w).sum();
        let mut this = Self {
            scratch_fwd: forward.make_scratch_vec(),
            scratch_inv: inverse.make_scratch_vec(),
            scratch_env: envelope.make_scratch_vec(),
            spectrum: forward.make_output_vec(),
            acf: inverse.make_output_vec(),
            power: vec![0.0; FFT_LEN / 2 + 1],
            frame: forward.make_input_vec(),
            env_in: envelope.make_input_vec(),
            env_out: envelope.make_output_vec(),
            forward,
            inverse,
            envelope,
            window_acf: Vec::new(),
            // One-sided spectrum to mean-square power, corrected for the window's energy.
            power_norm: 2.0 / (FFT_LEN as f32 * window_power),
            window,
        };
        this.frame.fill(0.0);
        let window = this.window.clone();
        this.frame[..WINDOW].copy_from_slice(&window);
        this.autocorrelate();
        this.window_acf = this.acf.clone();
        this
    }

    /// Analyse the window centred on sample `centre` of `samples` (zeros outside the clip).
    pub fn analyse(&mut self, samples: &[f32], centre: i64) -> FrameFeatures {
        let start = centre - (WINDOW as i64) / 2;
        self.frame.fill(0.0);
        let mut mean = 0.0;
        for (n, slot) in self.frame[..WINDOW].iter_mut().enumerate() {
            let i = start + n as i64;
            if i >= 0 && (i as usize) < samples.len() {
                *slot = samples[i as usize];
                mean += *slot;
            }
        }
        mean /= WINDOW as f32;
        for (x, w) in self.frame[..WINDOW].iter_mut().zip(&self.window) {
            *x = (*x - mean) * w;
        }
        self.autocorrelate();
        let power = &self.power;
        let band = |(lo, hi): (f32, f32)| {
            let bin = SAMPLE_RATE as f32 / FFT_LEN as f32;
            let (a, b) = (
                (lo / bin).ceil() as usize,
                ((hi / bin).floor() as usize).min(FFT_LEN / 2),
            );
            let sum: f32 = power[a..b].iter().sum();
            10.0 * (sum + 1e-12).log10()
        };
        let features = FrameFeatures {
            level_db: band((BAND_LOW.0, BAND_HIGH.1)),
            low_db: band(BAND_LOW),
            sonorant_db: band(BAND_SONORANT),
            mid_db: band(BAND_MID),
            high_db: band(BAND_HIGH),
            speech_db: band(BAND_SPEECH),
            ..FrameFeatures::default()
        };
        let (voicing, f0_hz) = self.pitch();
        let (f1_hz, f2_hz) = self.formants();
        FrameFeatures {
            voicing,
            f0_hz,
            f1_hz,
            f2_hz,
            ..features
        }
    }

    /// Transform `self.frame`; leave the power per bin in `self.power` and the autocorrelation in `self.acf`.
    fn autocorrelate(&mut self) {
        // Buffers of our own making always have the planned lengths, so the transforms cannot fail.
        let _ = self.forward.process_with_scratch(
            &mut self.frame,
            &mut self.spectrum,
            &mut self.scratch_fwd,
        );
        for (p, c) in self.power.iter_mut().zip(self.spectrum.iter_mut()) {
            let e = c.norm_sqr();
            *p = e * self.power_norm;
            *c = Complex::new(e, 0.0);
        }
        let _ = self.inverse.process_with_scratch(
            &mut self.spectrum,
            &mut self.acf,
            &mut self.scratch_inv,
        );
    }

    /// Voicing strength and F0 from the window-corrected normalised autocorrelation.
    fn pitch(&self) -> (f32, f32) {
        let r0 = self.acf[0];
        if r0 <= 1e-9 {
            return (0.0, 0.0);
        }
        let lo = (SAMPLE_RATE as f32 / F0_MAX) as usize;
        let hi = (SAMPLE_RATE as f32 / F0_MIN) as usize;
        let norm = |l: usize| (self.acf[l] / r0) / (self.window_acf[l] / self.window_acf[0]);
        let mut best = (0.0f32, 0usize);
        for l in lo..=hi {
            let v = norm(l);
            if v > best.0 {
                best = (v, l);
            }
        }
        let (peak, lag) = best;
        if lag == 0 {
            return (0.0, 0.0);
        }
        let lag = if lag > lo && lag < hi {
            let (a, b, c) = (norm(lag - 1), peak, norm(lag + 1));
            let d = a - 2.0 * b + c;
            if d.abs() > 1e-9 {
                lag as f32 + 0.5 * (a - c) / d
            } else {
                lag as f32
            }
        } else {
            lag as f32
        };
        (peak.clamp(0.0, 1.0), SAMPLE_RATE as f32 / lag)
    }

    /// F1 and F2 as the peaks of the LPC envelope of the pre-emphasised frame.
    fn formants(&mut self) -> (f32, f32) {
        // Autocorrelation of the pre-emphasised window, exactly: r_y = (1 + a^2) r_x[l] - a (r_x[l-1] + r_x[l+1]).
        let a = PRE_EMPHASIS;
        let mut r = [0.0f64; LPC_ORDER + 1];
        for (l, slot) in r.iter_mut().enumerate() {
            let prev = if l == 0 { self.acf[1] } else { self.acf[l - 1] };
            let v = (1.0 + a * a) * self.acf[l] - a * (prev + self.acf[l + 1]);
            // Gaussian lag window (60 Hz) keeps the envelope from locking onto single harmonics.
            let lag_w = (-0.5
                * (2.0 * std::f64::consts::PI * 60.0 * l as f64 / f64::from(SAMPLE_RATE)).powi(2))
            .exp();
            *slot = f64::from(v) * lag_w;
        }
        r[0] *= 1.0 + 1e-4;
        let Some(lpc) = levinson(&r) else {
            return (0.0, 0.0);
        };
        self.env_in.fill(0.0);
        for (slot, &c) in self.env_in.iter_mut().zip(&lpc) {
            *slot = c as f32;
        }
        let _ = self.envelope.process_with_scratch(
            &mut self.env_in,
            &mut self.env_out,
            &mut self.scratch_env,
        );
        let bin = SAMPLE_RATE as f32 / ENVELOPE_LEN as f32;
        // Envelope peaks are minima of |A|^2; only bins up to 3.1 kHz matter for F1 and F2.
        let top = ((3100.0 / bin) as usize).min(self.env_out.len() - 1);
        let mut inv = [0.0f32; ENVELOPE_LEN / 2 + 1];
        for (slot, c) in inv.iter_mut().zip(&self.env_out[..=top]) {
            *slot = c.norm_sqr();
        }
        let mut peaks = [0.0f32; ENVELOPE_LEN / 2];
        let mut found = 0;
        for k in 1..top {
            if inv[k] < inv[k - 1] && inv[k] <= inv[k + 1] {
                let (y0, y1, y2) = (inv[k - 1].ln(), inv[k].ln(), inv[k + 1].ln());
                let d = y0 - 2.0 * y1 + y2;
                let offset = if d.abs() > 1e-9 {
                    0.5 * (y0 - y2) / d
                } else {
                    0.0
                };
                peaks[found] = (k as f32 + offset) * bin;
                found += 1;
            }
        }
        let peaks = &peaks[..found];
        let f1 = peaks
            .iter()
            .copied()
            .find(|&f| (200.0..1100.0).contains(&f))
            .unwrap_or(0.0);
        let f2_floor = if f1 > 0.0 {
            (f1 + 250.0).max(650.0)
        } else {
            650.0
        };
        let f2 = peaks
            .iter()
            .copied()
            .find(|&f| f >= f2_floor && f <= 3000.0)
            .unwrap_or(0.0);
        (f1, f2)
    }
}

/// Levinson-Durbin: prediction polynomial `[1, a1, .., ap]` from autocorrelation `r[0..=p]`, or None
/// when the frame is silent or numerically singular.
fn levinson(r: &[f64]) -> Option<Vec<f64>> {
    let p = r.len() - 1;
    if r[0] <= 1e-12 {
        return None;
    }
    let mut a = vec![0.0; p + 1];
    a[0] = 1.0;
    let mut err = r[0];
    for i in 1..=p {
        let acc: f64 = (1..i).map(|j| a[j] * r[i - j]).sum::<f64>() + r[i];
        let k = -acc / err;
        let prev = a.clone();
        for j in 1..i {
            a[j] = prev[j] + k * prev[i - j];
        }
        a[i] = k;
        err *= 1.0 - k * k;
        if err <= 0.0 {
            return None;
        }
    }
    Some(a)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(freq: f32, amp: f32, n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| {
                amp * (2.0 * std::f32::consts::PI * freq * i as f32 / SAMPLE_RATE as f32).sin()
            })
            .collect()
    }

    #[test]
    fn full_scale_sine_power_is_minus_3_db() {
        let x = sine(1000.0, 1.0, 4000);
        let f = Analyser::new().analyse(&x, 2000);
        assert!((f.level_db + 3.01).abs() < 0.2, "{}", f.level_db);
        assert!((f.sonorant_db + 3.01).abs() < 0.2);
        assert!(f.high_db < -40.0, "{}", f.high_db);
    }

    #[test]
    fn pitch_of_a_pulse_train() {
        // A 150 Hz glottal-like pulse train through a one-pole filter: periodic, rich in harmonics.
        let mut x = vec![0.0f32; 4000];
        let period = SAMPLE_RATE as f32 / 150.0;
        let mut next = 0.0;
        let mut y = 0.0;
        for (i, v) in x.iter_mut().enumerate() {
            let pulse = if i as f32 >= next {
                next += period;
                1.0
            } else {
                0.0
            };
            y = 0.9 * y + pulse;
            *v = y * 0.1;
        }
        let f = Analyser::new().analyse(&x, 2000);
        assert!(f.voicing > 0.8, "{}", f.voicing);
        assert!((f.f0_hz - 150.0).abs() < 3.0, "{}", f.f0_hz);
    }

    #[test]
    fn noise_is_unvoiced() {
        let mut state = 12345u32;
        let x: Vec<f32> = (0..4000)
            .map(|_| {
                state = state.wrapping_mul(1664525).wrapping_add(1013904223);
                (state >> 8) as f32 / (1u32 << 24) as f32 - 0.5
            })
            .collect();
        let f = Analyser::new().analyse(&x, 2000);
        assert!(f.voicing < 0.4, "{}", f.voicing);
    }

    #[test]
    fn formants_of_a_synthetic_vowel() {
        // 120 Hz pulses through two resonators at 700 and 1200 Hz: an /a/-like vowel.
        let mut src = vec![0.0f64; 6000];
        let period = f64::from(SAMPLE_RATE) / 120.0;
        let mut next = 0.0;
        for (i, v) in src.iter_mut().enumerate() {
            if i as f64 >= next {
                *v = 1.0;
                next += period;
            }
        }
        let resonate = |x: &[f64], f: f64, bw: f64| {
            let fs = f64::from(SAMPLE_RATE);
            let r = (-std::f64::consts::PI * bw / fs).exp();
            let c = 2.0 * r * (2.0 * std::f64::consts::PI * f / fs).cos();
            let mut y = vec![0.0; x.len()];
            for i in 0..x.len() {
                y[i] = x[i] + c * if i > 0 { y[i - 1] } else { 0.0 }
                    - r * r * if i > 1 { y[i - 2] } else { 0.0 };
            }
            y
        };
        let y = resonate(&resonate(&src, 700.0, 80.0), 1200.0, 90.0);
        let peak = y.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let x: Vec<f32> = y.iter().map(|v| (v / peak * 0.5) as f32).collect();
        let f = Analyser::new().analyse(&x, 3000);
        assert!((f.f1_hz - 700.0).abs() < 80.0, "F1 {}", f.f1_hz);
        assert!((f.f2_hz - 1200.0).abs() < 120.0, "F2 {}", f.f2_hz);
    }
}
