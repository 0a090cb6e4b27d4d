//! The weights-free engine's lip sync on an excerpt of the real-speech dev set (an artist's animation
//! of Mandarin speech and a video-tracked English speaker): facegood clip 1114_2_01 from 30.0 s to
//! 50.0 s and grid clip bbaf2n whole, read from `../shared/realdata` (or `$EMOFACE_REALDATA`; see
//! `common::realdata`), which is never committed here. Without it the tests skip, saying so; under
//! `CI=true` they fail.
//!
//! These clips are part of the data the engine's readout was fitted on, so the figures here are
//! in-sample: the tests guard the engine against regressions in timing, jaw, rounding and robustness,
//! they do not show that it generalises. The held-out figures (each clip or speaker predicted by a
//! readout fitted without it) are in the engine's `articulation_model.json` and the README.

mod common;

use std::path::Path;

use emoface::audio::{self, Speech};
use emoface::engine::AcousticEngine;
use emoface_train::lipsync::{self, LipSync, Performance, PerformanceClip};

/// The excerpt's artist clip, and the span of it cut out, in seconds.
const FACEGOOD: &str = "1114_2_01";
const CUT_S: (f64, f64) = (30.0, 50.0);
/// The excerpt's video-tracked clip, whole.
const GRID: &str = "bbaf2n";

/// The excerpt, with the cut clip's audio in a temporary folder that lives as long as it does.
struct Excerpt {
    data: Performance,
    _dir: tempfile::TempDir,
}

/// The excerpt from the dev set, or `None` (after saying why) where the dev set is not here.
fn data() -> Option<Excerpt> {
    let realdata = common::realdata()?;
    let all = Performance::open_manifest(&realdata.join("MANIFEST.csv"))
        .expect("the dev set's MANIFEST.csv reads");
    let clip = |name: &str| {
        all.clips
            .iter()
            .find(|c| c.name == name)
            .unwrap_or_else(|| panic!("no clip {name} in {}", all.path.display()))
    };
    let dir = tempfile::tempdir().expect("a temporary folder");
    let clips = vec![cut(clip(FACEGOOD), CUT_S, dir.path()), clip(GRID).clone()];
    Some(Excerpt {
        data: Performance {
            path: all.path.clone(),
            clips,
        },
        _dir: dir,
    })
}

/// `clip` from `start` to `end` s, named `<name>_<start>s`: its curve frames in that span with their
/// times re-based to the cut (to 6 significant digits, as the dev set's curve files write times), and
/// its audio's samples in it, unchanged, in a 16-bit WAV under `dir`.
fn cut(clip: &PerformanceClip, (start, end): (f64, f64), dir: &Path) -> PerformanceClip {
    let mut reader = hound::WavReader::open(&clip.audio).expect("the clip's audio is a WAV");
    let spec = reader.spec();
    let samples: Vec<i16> = reader
        .samples::<i16>()
        .collect::<Result<_, _>>()
        .expect("the clip's audio is 16-bit");
    let rate = f64::from(spec.sample_rate);
    let (from, to) = (
        (start * rate).round() as usize,
        (end * rate).round() as usize,
    );
    let name = format!("{}_{start}s", clip.name);
    let audio = dir.join(format!("{name}.wav"));
    let mut writer = hound::WavWriter::create(&audio, spec).expect("write the cut's WAV");
    for &sample in &samples[from..to] {
        writer.write_sample(sample).expect("write the cut's WAV");
    }
    writer.finalize().expect("write the cut's WAV");
    let keep: Vec<usize> = (0..clip.frames())
        .filter(|&i| (start..end).contains(&clip.times[i]))
        .collect();
    let rebased = |t: f64| {
        format!("{:.5e}", t - start)
            .parse::<f64>()
            .expect("a formatted number parses")
    };
    PerformanceClip {
        name,
        set: clip.set.clone(),
        audio,
        curves: clip.curves.clone(),
        times: keep.iter().map(|&i| rebased(clip.times[i])).collect(),
        jaw: keep.iter().map(|&i| clip.jaw[i]).collect(),
        rounding: keep.iter().map(|&i| clip.rounding[i]).collect(),
    }
}

fn score(clip: &PerformanceClip, speech: &Speech) -> LipSync {
    let prediction = clip.predict(&AcousticEngine::default(), speech).unwrap();
    clip.score(&prediction)
}

#[test]
fn the_jaw_follows_real_performances_in_time_and_beats_loudness() {
    let Some(excerpt) = data() else { return };
    let reports =
        lipsync::evaluate(&excerpt.data, &[&AcousticEngine::default()], &mut |_, _| {}).unwrap();
    for set in ["facegood", "grid"] {
        let figures = reports[0].set(set).unwrap();
        // This excerpt's figures when the readout was fitted (the whole dev set's are in the
        // README): facegood jaw r 0.837, rounding 0.534, lag +20 ms, envelope 0.765; grid 0.818,
        // 0.580, -10 ms, envelope 0.601.
        assert!(figures.jaw_r > 0.8, "{set}: jaw r {}", figures.jaw_r);
        assert!(
            figures.lag_ms.abs() <= 20.0,
            "{set}: the mouth leads or lags by {} ms",
            figures.lag_ms
        );
        let envelope_r = figures.envelope_r.unwrap();
        assert!(
            figures.jaw_r > envelope_r + 0.05,
            "{set}: jaw r {} against the loudness envelope's {envelope_r}",
            figures.jaw_r,
        );
        assert!(
            figures.rounding_r > 0.45,
            "{set}: rounding r {}",
            figures.rounding_r
        );
    }
}

/// The facegood excerpt's clip and its speech, or `None` where the dev set is not here.
fn facegood() -> Option<(PerformanceClip, Speech)> {
    let excerpt = data()?;
    let clip = excerpt
        .data
        .clips
        .into_iter()
        .find(|c| c.set == "facegood")
        .expect("the excerpt has a facegood clip");
    let speech = audio::load(&clip.audio).expect("the cut's audio decodes");
    Some((clip, speech))
}

/// Jaw r of `degraded` at most `drop` below that of `clean`, and its lag within `lag_ms`.
fn assert_jaw_holds(clean: &LipSync, degraded: &LipSync, drop: f64, lag_ms: i32, how: &str) {
    assert!(
        degraded.jaw_r > clean.jaw_r - drop && degraded.lag_ms.abs() <= lag_ms,
        "jaw r {} clean, {} {how} (lag {} ms)",
        clean.jaw_r,
        degraded.jaw_r,
        degraded.lag_ms
    );
}

/// xorshift64: the same noise on every machine and with every version of the dependencies.
fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    }
}

#[test]
fn a_quiet_recording_animates_as_a_loud_one() {
    let Some((clip, speech)) = facegood() else {
        return;
    };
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
    let Some((clip, speech)) = facegood() else {
        return;
    };
    let clean = score(&clip, &speech);
    // White noise 20 dB below the speech's RMS level: a quiet room, a cheap microphone.
    let samples = speech.samples();
    let rms = (samples.iter().map(|v| v * v).sum::<f32>() / samples.len() as f32).sqrt();
    let mut next = xorshift(0x2545_f491_4f6c_dd1d);
    let noisy: Vec<f32> = samples
        .iter()
        .map(|v| {
            let uniform = (next() >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
            // A uniform variable has variance 1/12: scale it to 0.1 of the speech's RMS.
            v + uniform * 12f32.sqrt() * 0.1 * rms
        })
        .collect();
    let noisy = score(&clip, &Speech::from_samples_16k(noisy).unwrap());
    assert_jaw_holds(&clean, &noisy, 0.1, 20, "with noise 20 dB down");
    // The formants the readout reads blur in noise. Measured when the readout was fitted (on noisy
    // and reverberant copies too): rounding r 0.534 clean, 0.432 here; the engine before it read
    // formants 0.532 and 0.476; a readout with formants fitted on clean speech alone 0.532 and 0.212.
    assert!(
        noisy.rounding_r > clean.rounding_r - 0.15,
        "rounding r {} clean, {} with noise 20 dB down",
        clean.rounding_r,
        noisy.rounding_r
    );
}

#[test]
fn a_reverberant_room_keeps_the_jaw_on_the_speech() {
    let Some((clip, speech)) = facegood() else {
        return;
    };
    let clean = score(&clip, &speech);
    // A room whose sound decays 60 dB in 0.7 s (a bare office): the direct sound, then from 5 ms on a
    // tail of velvet noise (a random-sign impulse every 0.5 ms on average, each at its own place in
    // its slot), as loud in all as the direct sound. Reverberation fills the pauses and smears the
    // formants into the next sound.
    let (rate, rt60) = (16_000.0f32, 0.7f32);
    let mut next = xorshift(0x9e37_79b9_7f4a_7c15);
    let slot = 8;
    let mut taps: Vec<(usize, f32)> = (80..(rt60 * rate) as usize)
        .step_by(slot)
        .map(|start| {
            let r = next();
            let sign = if r & 1 == 0 { 1.0 } else { -1.0 };
            let at = start + (r >> 32) as usize % slot;
            (at, sign * 10f32.powf(-3.0 * at as f32 / (rt60 * rate)))
        })
        .collect();
    let tail = taps.iter().map(|(_, g)| g * g).sum::<f32>().sqrt();
    for tap in &mut taps {
        tap.1 /= tail;
    }
    let samples = speech.samples();
    let mut wet = samples.to_vec();
    for &(at, gain) in &taps {
        for (w, v) in wet[at..].iter_mut().zip(samples) {
            *w += gain * v;
        }
    }
    let peak = wet.iter().fold(0f32, |m, v| m.max(v.abs()));
    let wet: Vec<f32> = wet.iter().map(|v| v * 0.9 / peak).collect();
    let reverberant = score(&clip, &Speech::from_samples_16k(wet).unwrap());
    // Measured when the readout was fitted (on reverberant copies too, of another room model): jaw r
    // 0.837 clean, 0.736 here, lag -30 ms (the tail holds the mouth open); the readout fitted on clean
    // and noisy copies alone gave 0.655 and -50 ms.
    assert_jaw_holds(&clean, &reverberant, 0.12, 40, "in a 0.7 s room");
}
