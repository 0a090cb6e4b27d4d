//! Speed of the weights-free pipeline, stage by stage: `cargo bench -p emoface --bench pipeline`.
//! Prints wall-clock times and multiples of real time for one minute of speech (the committed
//! sentence, repeated), single-threaded.

use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

use emoface::audio::{self, Speech};
use emoface::engine::{AcousticEngine, Engine};
use emoface::formats::{self, Format};
use emoface::post::{self, PostSettings};
use emoface::{Emotion, EmotionTrack};

const CLIP_S: f64 = 60.0;

/// Best of `runs` timings of `f`.
fn best<T>(runs: usize, mut f: impl FnMut() -> T) -> Duration {
    (0..runs)
        .map(|_| {
            let start = Instant::now();
            black_box(f());
            start.elapsed()
        })
        .min()
        .unwrap_or_default()
}

fn report(stage: &str, t: Duration) {
    let s = t.as_secs_f64();
    println!(
        "{stage:<34} {:>9.2} ms   {:>9.0}x real time",
        s * 1e3,
        CLIP_S / s
    );
}

/// A 16-bit PCM WAV file in memory, to time decoding without touching the disk.
fn wav_bytes(samples: &[f32], rate: u32) -> Vec<u8> {
    let data_len = (samples.len() * 2) as u32;
    let mut out = Vec::with_capacity(44 + data_len as usize);
    out.extend_from_slice(b"RIFF");
    out.extend_from_slice(&(36 + data_len).to_le_bytes());
    out.extend_from_slice(b"WAVEfmt ");
    out.extend_from_slice(&16u32.to_le_bytes());
    out.extend_from_slice(&1u16.to_le_bytes());
    out.extend_from_slice(&1u16.to_le_bytes());
    out.extend_from_slice(&rate.to_le_bytes());
    out.extend_from_slice(&(rate * 2).to_le_bytes());
    out.extend_from_slice(&2u16.to_le_bytes());
    out.extend_from_slice(&16u16.to_le_bytes());
    out.extend_from_slice(b"data");
    out.extend_from_slice(&data_len.to_le_bytes());
    for s in samples {
        out.extend_from_slice(&((s.clamp(-1.0, 1.0) * 32767.0) as i16).to_le_bytes());
    }
    out
}

fn main() {
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/speech/speech_48k.wav");
    let sentence_48k = match std::fs::read(&fixture).map(|b| audio::decode(b, Some("wav"))) {
        Ok(Ok(s)) => s,
        _ => {
            eprintln!("cannot read {}", fixture.display());
            std::process::exit(1);
        }
    };
    let sentence = sentence_48k.samples();
    let n = (CLIP_S * 16_000.0) as usize;
    let minute: Vec<f32> = sentence.iter().copied().cycle().take(n).collect();
    let speech = match Speech::from_samples_16k(minute.clone()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    // The same minute at 48 kHz, by repeating each 16 kHz sample three times (content is irrelevant here).
    let minute_48k: Vec<f32> = minute.iter().flat_map(|&s| [s; 3]).collect();
    let wav_16k = wav_bytes(&minute, 16_000);
    let wav_48k = wav_bytes(&minute_48k, 48_000);

    let engine = AcousticEngine::default();
    let emotion = EmotionTrack::from(Emotion::Happy);
    let anim = engine
        .animate(&speech, &emotion)
        .unwrap_or_else(|_| emoface::Animation::zeros(0));
    println!(
        "one minute of speech ({} frames at 60 fps), best of 5 runs:",
        anim.len()
    );
    report(
        "decode 16 kHz WAV (pass-through)",
        best(5, || audio::decode(wav_16k.clone(), Some("wav"))),
    );
    report(
        "decode + resample 48 kHz WAV",
        best(5, || audio::decode(wav_48k.clone(), Some("wav"))),
    );
    report(
        "acoustic engine",
        best(5, || engine.animate(&speech, &emotion)),
    );
    let settings = PostSettings::default();
    report(
        "post (savgol, blink, gaze)",
        best(5, || {
            let mut a = anim.clone();
            post::apply(&mut a, &settings).map(|()| a)
        }),
    );
    report(
        "write reference text",
        best(5, || formats::to_string(&anim, Format::Reference)),
    );
    report(
        "whole pipeline from 48 kHz WAV",
        best(5, || {
            let speech = audio::decode(wav_48k.clone(), Some("wav")).ok()?;
            let mut a = engine.animate(&speech, &emotion).ok()?;
            post::apply(&mut a, &settings).ok()?;
            Some(formats::to_string(&a, Format::Reference))
        }),
    );
}
