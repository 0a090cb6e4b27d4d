//! The weights-free engine's lip sync on real speech it was not fitted on: the dev set in
//! `../shared/realdata` (or `$EMOFACE_REALDATA`; see `common::realdata`), an artist's animation of
//! Mandarin speech (facegood) and six video-tracked English speakers (grid), never committed here.
//! Without it the tests skip, saying so; under `CI=true` they fail.
//!
//! The shipped readout was fitted on this very data, so its figures here would be in-sample. These
//! tests run the fitting code instead (`emoface_train::acoustic::Fitter`, as `emoface fit-acoustic`
//! does) and score each set with a readout fitted without it, and each grid speaker with one fitted
//! without them: what a voice, a language and a recording chain the readout never heard get.

mod common;

use std::sync::OnceLock;

use emoface::audio::{self, Speech};
use emoface::engine::{AcousticEngine, AcousticSettings};
use emoface_train::acoustic::{FitOptions, Fitter, HeldOut, Split};
use emoface_train::lipsync::{LipSync, Performance, PerformanceClip};

/// The dev set, read once for every test of this file.
fn dev_set() -> Option<&'static Performance> {
    static DATA: OnceLock<Option<Performance>> = OnceLock::new();
    DATA.get_or_init(|| {
        let dir = common::realdata()?;
        Some(
            Performance::open_manifest(&dir.join("MANIFEST.csv"))
                .expect("the dev set's MANIFEST.csv reads"),
        )
    })
    .as_ref()
}

/// The dev set analysed for fitting, with the shipped options (clean and degraded copies), once.
fn fitter() -> Option<&'static Fitter<'static>> {
    static FITTER: OnceLock<Fitter<'static>> = OnceLock::new();
    let data = dev_set()?;
    Some(FITTER.get_or_init(|| {
        Fitter::new(data, FitOptions::default(), &mut |_, _| {}).expect("the dev set analyses")
    }))
}

/// Every held-out figure, on the clean audio and on the degraded copies, once.
fn held_out() -> Option<&'static [HeldOut]> {
    static HELD_OUT: OnceLock<Vec<HeldOut>> = OnceLock::new();
    let fitter = fitter()?;
    Some(HELD_OUT.get_or_init(|| fitter.held_out(true, &mut |_, _| {}).expect("held out")))
}

/// The figure of `split` on `set` and `audio` ("clean", or a degraded copy's name).
fn find<'a>(all: &'a [HeldOut], split: Split, set: &str, audio: &str) -> &'a HeldOut {
    all.iter()
        .find(|h| h.split == split && h.figures.set == set && h.audio == audio)
        .unwrap_or_else(|| panic!("no held-out figure {split:?} {set} {audio}"))
}

#[test]
fn a_readout_fitted_without_a_set_follows_its_jaw_better_than_loudness() {
    let Some(all) = held_out() else { return };
    // Measured when these figures were chosen (the shipped options, seed 0): facegood fitted on
    // grid alone jaw r 0.820 (envelope 0.752), lag +10 ms; grid fitted on facegood alone 0.713
    // (0.474), -3 ms; each grid speaker fitted without them 0.724, +2 ms.
    for (split, set, floor) in [
        (Split::WithoutSet, "facegood", 0.80),
        (Split::WithoutSet, "grid", 0.68),
        (Split::WithoutSpeaker, "grid", 0.68),
    ] {
        let f = &find(all, split, set, "clean").figures;
        let envelope = f
            .envelope_r
            .expect("the dev set's rates hold the envelope's band");
        assert!(
            f.jaw_r > floor && f.jaw_r > envelope + 0.05,
            "{set} ({split:?}): jaw r {:.3}, the loudness envelope's {envelope:.3}",
            f.jaw_r
        );
        assert!(
            f.lag_ms.abs() <= 20.0,
            "{set} ({split:?}): the mouth leads or lags by {:.0} ms",
            f.lag_ms
        );
    }
}

#[test]
fn in_noise_a_room_and_a_telephone_band_the_jaw_still_beats_loudness() {
    let Some(all) = held_out() else { return };
    // The floor: on no copy may the jaw follow the speech worse than the copy's own loudness does.
    // Measured: the smallest margin is facegood in the 0.7 s room, jaw r 0.682 against 0.665.
    let degraded: Vec<&HeldOut> = all.iter().filter(|h| h.audio != "clean").collect();
    assert_eq!(degraded.len(), 9, "three copies of three held-out figures");
    for h in degraded {
        let f = &h.figures;
        let envelope = f
            .envelope_r
            .expect("16 kHz copies hold the envelope's band");
        assert!(
            f.jaw_r > envelope,
            "{} ({:?}) {}: jaw r {:.3}, the loudness envelope's {envelope:.3}",
            f.set,
            h.split,
            h.audio,
            f.jaw_r
        );
    }
}

/// The engine with a readout fitted on grid alone, and facegood's first clip with its speech: an
/// artist's animation of a voice, a language and a recording the readout never heard.
fn unseen() -> Option<(AcousticEngine, &'static PerformanceClip, Speech)> {
    let fitter = fitter()?;
    let (readout, _) = fitter.fit(|c| c.set != "facegood").expect("fit on grid");
    let engine = AcousticEngine::with_readout(AcousticSettings::default(), readout).unwrap();
    let clip = dev_set()?
        .clips
        .iter()
        .find(|c| c.set == "facegood")
        .expect("the dev set has facegood clips");
    let speech = audio::load(&clip.audio).expect("the clip decodes");
    Some((engine, clip, speech))
}

fn score(engine: &AcousticEngine, clip: &PerformanceClip, samples: Vec<f32>) -> LipSync {
    let speech = Speech::from_samples_16k(samples).unwrap();
    clip.score(&clip.predict(engine, &speech).unwrap())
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
    let Some((engine, clip, speech)) = unseen() else {
        return;
    };
    // 30 dB down: the readout sees levels relative to the speaker's, not to full scale.
    let quiet: Vec<f32> = speech.samples().iter().map(|v| v * 0.0316).collect();
    let loud = score(&engine, clip, speech.samples().to_vec());
    let quiet = score(&engine, clip, quiet);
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
    let Some((engine, clip, speech)) = unseen() else {
        return;
    };
    let clean = score(&engine, clip, speech.samples().to_vec());
    // Uniform white noise 20 dB below the speech's RMS level (not the fit's Gaussian noise, nor its
    // speech level): a quiet room, a cheap microphone.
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
    let noisy = score(&engine, clip, noisy);
    // Measured: jaw r 0.824 clean, 0.823 here; rounding r 0.270 and 0.165.
    assert_jaw_holds(&clean, &noisy, 0.05, 20, "with noise 20 dB down");
    assert!(
        noisy.rounding_r > clean.rounding_r - 0.15,
        "rounding r {} clean, {} with noise 20 dB down",
        clean.rounding_r,
        noisy.rounding_r
    );
}

#[test]
fn a_reverberant_room_keeps_the_jaw_on_the_speech() {
    let Some((engine, clip, speech)) = unseen() else {
        return;
    };
    let clean = score(&engine, clip, speech.samples().to_vec());
    // A room whose sound decays 60 dB in 0.7 s (a bare office), of another model than the fit's
    // rooms: the direct sound, then from 5 ms on a tail of velvet noise (a random-sign impulse every
    // 0.5 ms on average, each at its own place in its slot), as loud in all as the direct sound.
    // Reverberation fills the pauses and smears the formants into the next sound.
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
    let reverberant = score(&engine, clip, wet);
    // Measured: jaw r 0.824 clean, 0.688 here, lag -30 ms (the tail holds the mouth open).
    assert_jaw_holds(&clean, &reverberant, 0.15, 40, "in a 0.7 s room");
}
