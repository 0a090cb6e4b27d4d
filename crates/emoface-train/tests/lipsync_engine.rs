//! The weights-free engine's lip sync on the committed excerpt of the real-speech dev set (an artist's
//! animation of Mandarin speech and a video-tracked English speaker; see tests/fixtures/lipsync).
//!
//! These clips are part of the data the engine's readout was fitted on, so the figures here are
//! in-sample: the tests guard the engine against regressions in timing, jaw, rounding and robustness,
//! they do not show that it generalises. The held-out figures (each clip or speaker predicted by a
//! readout fitted without it) are in the engine's `articulation_model.json` and the README.

use std::path::{Path, PathBuf};

use emoface::audio::{self, Speech};
use emoface::engine::AcousticEngine;
use emoface_train::lipsync::{self, LipSync, Performance, PerformanceClip};

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/lipsync")
        .join(rel)
}

fn data() -> Performance {
    Performance::open_manifest(&fixture("MANIFEST.csv")).unwrap()
}

fn score(clip: &PerformanceClip, speech: &Speech) -> LipSync {
    let prediction = clip.predict(&AcousticEngine::default(), speech).unwrap();
    clip.score(&prediction)
}

#[test]
fn the_jaw_follows_real_performances_in_time_and_beats_loudness() {
    let data = data();
    let reports = lipsync::evaluate(&data, &[&AcousticEngine::default()], &mut |_, _| {}).unwrap();
    for set in ["facegood", "grid"] {
        let figures = reports[0].set(set).unwrap();
        // Measured when the readout was fitted: facegood jaw r 0.838, rounding 0.536, lag +10 ms,
        // envelope 0.765; grid 0.841, 0.556, -10 ms, envelope 0.601.
        assert!(figures.jaw_r > 0.8, "{set}: jaw r {}", figures.jaw_r);
        assert!(
            figures.lag_ms.abs() <= 20.0,
            "{set}: the mouth leads or lags by {} ms",
            figures.lag_ms
        );
        assert!(
            figures.jaw_r > figures.envelope_r + 0.05,
            "{set}: jaw r {} against the loudness envelope's {}",
            figures.jaw_r,
            figures.envelope_r
        );
        assert!(
            figures.rounding_r > 0.45,
            "{set}: rounding r {}",
            figures.rounding_r
        );
    }
}

/// The facegood excerpt's clip and its speech.
fn facegood() -> (PerformanceClip, Speech) {
    let clip = data()
        .clips
        .into_iter()
        .find(|c| c.set == "facegood")
        .unwrap();
    let speech = audio::load(&clip.audio).unwrap();
    (clip, speech)
}

#[test]
fn a_quiet_recording_animates_as_a_loud_one() {
    let (clip, speech) = facegood();
    // 30 dB down: the readout sees levels relative to the speaker's, not to full scale.
    let quiet: Vec<f32> = speech.samples().iter().map(|v| v * 0.0316).collect();
    let (loud, quiet) = (
        score(&clip, &speech),
        score(&clip, &Speech::from_samples_16k(quiet).unwrap()),
    );
    assert!(
        (loud.jaw_r - quiet.jaw_r).abs() < 0.01 && quiet.lag_ms.abs() <= 20,
        "jaw r {} at full level, {} 30 dB down (lag {} ms)",
        loud.jaw_r,
        quiet.jaw_r,
        quiet.lag_ms
    );
}

#[test]
fn room_noise_under_the_speech_keeps_the_jaw_and_lips_on_it() {
    let (clip, speech) = facegood();
    let clean = score(&clip, &speech);
    // White noise 20 dB below the speech's RMS level: a quiet room, a cheap microphone.
    let samples = speech.samples();
    let rms = (samples.iter().map(|v| v * v).sum::<f32>() / samples.len() as f32).sqrt();
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let noisy: Vec<f32> = samples
        .iter()
        .map(|v| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let uniform = (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
            // A uniform variable has variance 1/12: scale it to 0.1 of the speech's RMS.
            v + uniform * 12f32.sqrt() * 0.1 * rms
        })
        .collect();
    let noisy = score(&clip, &Speech::from_samples_16k(noisy).unwrap());
    assert!(
        noisy.jaw_r > clean.jaw_r - 0.1 && noisy.lag_ms.abs() <= 20,
        "jaw r {} clean, {} with noise 20 dB down (lag {} ms)",
        clean.jaw_r,
        noisy.jaw_r,
        noisy.lag_ms
    );
    // The formants the readout reads blur in noise. Measured when the readout was fitted (on noisy
    // copies too): rounding r 0.536 clean, 0.419 here; the engine before it read formants 0.532 and
    // 0.476; a readout with formants fitted on clean speech alone 0.532 and 0.212.
    assert!(
        noisy.rounding_r > clean.rounding_r - 0.15,
        "rounding r {} clean, {} with noise 20 dB down",
        clean.rounding_r,
        noisy.rounding_r
    );
}
