//! Streaming equals offline: the weights-free engine and the post-processing give the same frames,
//! bit for bit, however the audio or the frames are cut into chunks; and the stream keeps to its
//! documented look-ahead.

use std::path::Path;

use emoface::animation::{Animation, FPS, Frame};
use emoface::audio::{self, Speech, frame_count};
use emoface::engine::{AcousticEngine, AcousticSettings, Engine};
use emoface::live::stream::LiveStream;
use emoface::post::{self, GazeSettings, PostSettings, PostStream, SavgolSettings};
use emoface::{Emotion, EmotionLevel, EmotionTrack, Rig};

fn speech() -> Speech {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/speech/speech_16k.wav");
    audio::load(&path).unwrap()
}

/// Chunk sizes that cut the clip everywhere: single samples, odd sizes, sizes that straddle frames.
fn chunks(len: usize, seed: u64, sizes: &[usize]) -> Vec<usize> {
    let mut state = seed;
    let mut out = Vec::new();
    let mut total = 0;
    while total < len {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let size = sizes[(state >> 33) as usize % sizes.len()].min(len - total);
        out.push(size);
        total += size;
    }
    out
}

#[test]
fn acoustic_stream_equals_offline_for_any_chunking() {
    let speech = speech();
    let emotion = EmotionTrack::parse_timeline("0:neutral,1:happy:0.7,2.5:angry").unwrap();
    for lead in [0, 2, 5] {
        let engine = AcousticEngine::new(AcousticSettings {
            lead_frames: lead,
            ..AcousticSettings::default()
        })
        .unwrap();
        let offline = engine.animate(&speech, &emotion).unwrap();
        for seed in 0..3 {
            let mut stream = engine.stream(emotion.clone()).unwrap();
            let mut frames: Vec<Frame> = Vec::new();
            let mut at = 0;
            for size in chunks(
                speech.samples().len(),
                seed,
                &[1, 7, 160, 267, 333, 1000, 4000, 16_000],
            ) {
                frames.extend(stream.push(&speech.samples()[at..at + size]).unwrap());
                at += size;
            }
            frames.extend(stream.finish().unwrap());
            assert_eq!(frames.len(), offline.len(), "lead {lead}, seed {seed}");
            assert!(
                frames == offline.frames(),
                "lead {lead}, seed {seed}: streaming differs from offline"
            );
        }
    }
}

#[test]
fn acoustic_stream_keeps_to_its_lookahead() {
    let speech = speech();
    let engine = AcousticEngine::default();
    let mut stream = engine.stream(EmotionTrack::from(Emotion::Neutral)).unwrap();
    let lookahead = (stream.lookahead_s() * 16_000.0).ceil() as usize;
    // The closure test reads 6 frames (100 ms, 1600 samples) ahead, the readout 2; the analysis
    // window of the last of them reaches half its 512 samples further.
    assert!(
        lookahead.abs_diff(1600 + 256) <= 1,
        "six frames plus half a 512-sample window: {lookahead}"
    );
    let mut total = 0;
    for chunk in speech.samples().chunks(160) {
        stream.push(chunk).unwrap();
        total += chunk.len();
        // Every frame whose audio, plus the look-ahead, has been heard is out (one frame of slack for
        // a frame whose own samples are still arriving).
        let due = frame_count(total.saturating_sub(lookahead));
        assert!(
            stream.frames_out() + 1 >= due,
            "{} frames out after {total} samples, {due} due",
            stream.frames_out()
        );
    }
}

fn post_settings_variants() -> Vec<PostSettings> {
    vec![
        PostSettings {
            seed: 11,
            ..PostSettings::default()
        },
        PostSettings {
            smooth: None,
            seed: 3,
            ..PostSettings::default()
        },
        PostSettings {
            smooth: Some(SavgolSettings {
                window: 31,
                order: 4,
            }),
            blink: None,
            ..PostSettings::default()
        },
        PostSettings {
            gaze: Some(GazeSettings {
                min_interval: 0,
                max_interval: 3,
                move_frames: 1,
                ..GazeSettings::default()
            }),
            ..PostSettings::default()
        },
    ]
}

#[test]
fn post_stream_equals_offline_post_for_any_chunking() {
    let raw = AcousticEngine::default()
        .animate(&speech(), &EmotionTrack::from(Emotion::Sad))
        .unwrap();
    for settings in post_settings_variants() {
        let mut offline = raw.clone();
        post::apply(&mut offline, &settings).unwrap();
        for seed in 0..3 {
            let mut stream = PostStream::new(&settings, FPS).unwrap();
            let mut frames = Vec::new();
            let mut at = 0;
            for size in chunks(raw.len(), seed, &[1, 2, 5, 13, 40]) {
                frames.extend(stream.push(&raw.frames()[at..at + size]));
                at += size;
            }
            frames.extend(stream.finish());
            assert!(
                frames == offline.frames(),
                "{settings:?}: streaming post differs from offline"
            );
        }
    }
}

#[test]
fn post_stream_handles_clips_shorter_than_the_window() {
    let settings = PostSettings::default();
    for len in [1, 2, 7, 14] {
        let anim = Animation::new(FPS, (0..len).map(|t| [t as f32 * 0.01; 174]).collect());
        let mut offline = anim.clone();
        post::apply(&mut offline, &settings).unwrap();
        let mut stream = PostStream::new(&settings, FPS).unwrap();
        let mut frames = stream.push(anim.frames());
        frames.extend(stream.finish());
        assert!(frames == offline.frames(), "{len} frames");
    }
}

#[test]
fn live_stream_changes_emotion_smoothly_from_the_next_frame() {
    let speech = speech();
    let engine = AcousticEngine::default();
    let settings = PostSettings {
        blink: None,
        gaze: None,
        ..PostSettings::default()
    };
    let mut live =
        LiveStream::new(&engine, EmotionTrack::from(Emotion::Neutral), &settings).unwrap();
    let samples = speech.samples();
    let half = samples.len() / 2;
    let mut frames = live.push(&samples[..half]).unwrap();
    live.change_emotion(EmotionLevel {
        emotion: Emotion::Angry,
        intensity: 1.0,
    })
    .unwrap();
    frames.extend(live.push(&samples[half..]).unwrap());
    frames.extend(live.finish().unwrap());
    assert_eq!(frames.len(), speech.frame_count());
    let brow = Rig::metahuman().column("CTRL_L_brow_down-translateY");
    let curve: Vec<f32> = frames.iter().map(|f| f[brow]).collect();
    assert!(
        curve[..100].iter().all(|&v| v.abs() < 1e-3),
        "neutral before the change"
    );
    assert!(*curve.last().unwrap() > 0.5, "angry after it");
    let step = curve
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f32::max);
    assert!(step < 0.06, "no jump: {step}");
    // Latency: the model's 6 frames, half a window, 7 frames of smoothing.
    let latency = live.latency_s();
    assert!((latency - (13.0 / 60.0 + 0.016)).abs() < 1e-9, "{latency}");
}

/// The committed sentence at 48 kHz, as stored (not resampled).
fn speech_48k() -> Vec<f32> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/speech/speech_48k.wav");
    let mut reader = hound::WavReader::open(path).unwrap();
    let spec = reader.spec();
    assert_eq!((spec.sample_rate, spec.channels), (48000, 1));
    let scale = 2f32.powi(i32::from(spec.bits_per_sample) - 1);
    reader
        .samples::<i32>()
        .map(|s| s.unwrap() as f32 / scale)
        .collect()
}

#[test]
fn live_stream_at_48k_equals_offline_on_the_same_resampling() {
    let raw = speech_48k();
    let engine = AcousticEngine::default();
    let emotion = EmotionTrack::parse_timeline("0:neutral,1:happy:0.7").unwrap();
    let settings = PostSettings::default();
    // Offline on the live filter's 16 kHz samples, and on the whole-clip filter's.
    let mut resampler = audio::StreamResampler::new(48000).unwrap();
    let mut live_16k = resampler.push(&raw).unwrap();
    live_16k.extend(resampler.finish().unwrap());
    let offline = |samples: Vec<f32>| {
        let speech = Speech::from_samples_16k(samples).unwrap();
        let mut anim = engine.animate(&speech, &emotion).unwrap();
        post::apply(&mut anim, &settings).unwrap();
        anim
    };
    let same_filter = offline(live_16k);
    let whole_clip_filter = offline(audio::resample_to_16k(&raw, 48000).unwrap());
    for seed in 0..2 {
        let mut live = LiveStream::new(&engine, emotion.clone(), &settings)
            .unwrap()
            .with_input_rate(48000)
            .unwrap();
        assert_eq!(live.input_rate(), 48000);
        let mut frames = Vec::new();
        let mut at = 0;
        for size in chunks(raw.len(), seed, &[1, 480, 441, 4800, 48_000]) {
            frames.extend(live.push(&raw[at..at + size]).unwrap());
            at += size;
        }
        frames.extend(live.finish().unwrap());
        assert!(frames == same_filter.frames(), "seed {seed}");
        // The resampler's 24 ms on top of the 16 kHz stream's latency.
        let at_16k = LiveStream::new(&engine, emotion.clone(), &settings).unwrap();
        assert!((live.latency_s() - at_16k.latency_s() - 0.024).abs() < 1e-9);
    }
    // The live filter's shorter block (its cutoff 4 % lower) moves the animation little: measured
    // max 0.069 (lip closure around one plosive, 5 % of its value), mean 0.0002.
    let worst = same_filter
        .frames()
        .iter()
        .zip(whole_clip_filter.frames())
        .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
        .fold(0f32, f32::max);
    let mean = same_filter
        .frames()
        .iter()
        .zip(whole_clip_filter.frames())
        .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| f64::from((x - y).abs())))
        .sum::<f64>()
        / (same_filter.len() * emoface::CONTROL_COUNT) as f64;
    eprintln!("live filter vs whole-clip filter: max {worst} mean {mean}");
    assert!(worst < 0.1 && mean < 1e-3, "max {worst}, mean {mean}");
}
