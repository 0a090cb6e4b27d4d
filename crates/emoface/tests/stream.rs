//! Streaming equals offline: the weights-free engine and the post-processing give the same frames,
//! bit for bit, however the audio or the frames are cut into chunks; and the stream keeps to its
//! documented look-ahead.

use std::path::Path;

use emoface::animation::{Animation, FPS, Frame};
use emoface::audio::{self, Speech, frame_count};
use emoface::engine::{AcousticEngine, AcousticSettings, Engine};
use emoface::post::{self, GazeSettings, PostSettings, PostStream, SavgolSettings};
use emoface::stream::LiveStream;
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
    assert_eq!(
        lookahead,
        2 * 800 / 3 + 1 + 256,
        "two frames plus half a 512-sample window"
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
    // Latency: 2 frames of lead, half a window, 7 frames of smoothing.
    let latency = live.latency_s();
    assert!((latency - (9.0 / 60.0 + 0.016)).abs() < 1e-9, "{latency}");
}
