//! The neural engine on a live stream ([`emoface_neural::NeuralStream`]), on the tiny fixture model:
//! chunking does not change the output, the frame count is the offline one, the distance from the
//! offline engine is within a measured bound, and bad input or settings give clear errors.

mod common;
use common::fixture;

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use emoface::animation::Frame;
use emoface::audio::{Speech, frame_count};
use emoface::emotion::{EmotionKey, EmotionLevel, EmotionTrack};
use emoface::engine::{Engine, EngineError, EngineStream};
use emoface::{Emotion, FPS};
use emoface_neural::stream::offline_on_stream_grid;
use emoface_neural::{EmoFace, LongAudio, NeuralEngine, NeuralStream, StreamSettings};

const CASES: usize = 4;

/// The raw 16 kHz samples of the fixture cases (401 samples to 1.2 s).
fn cases() -> Vec<Vec<f32>> {
    let t: HashMap<String, Tensor> =
        candle_core::safetensors::load(fixture("cases.safetensors"), &Device::Cpu).unwrap();
    (0..CASES)
        .map(|i| t[&format!("case{i}.raw")].to_vec1().unwrap())
        .collect()
}

/// The committed English sentence, 16 kHz, 4.6 s.
fn sentence() -> Vec<f32> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface/tests/fixtures/speech/speech_16k.wav");
    emoface::audio::load(&path).unwrap().samples().to_vec()
}

fn engine(settings: StreamSettings) -> NeuralEngine {
    let model = EmoFace::load(&fixture("tiny_a.pth")).unwrap();
    NeuralEngine::new(model, LongAudio::Exact)
        .unwrap()
        .with_stream_settings(settings)
        .unwrap()
}

fn settings(context_s: f64, hop_frames: usize, lookahead_s: f64) -> StreamSettings {
    StreamSettings {
        context_s,
        hop_frames,
        lookahead_s,
    }
}

/// Stream `samples` in chunks of `chunk`; every push's frames must be final (never re-emitted).
fn stream(
    engine: &NeuralEngine,
    samples: &[f32],
    chunk: usize,
    emotion: &EmotionTrack,
) -> Vec<Frame> {
    let mut s = engine.stream(emotion.clone()).unwrap();
    let mut out = Vec::new();
    for c in samples.chunks(chunk) {
        out.extend(s.push(c).unwrap());
        assert_eq!(s.frames_out(), out.len());
    }
    out.extend(s.finish().unwrap());
    out
}

/// [`stream`] in 10 ms chunks on one model with other settings.
fn stream_with(
    model: &EmoFace,
    s: &StreamSettings,
    samples: &[f32],
    emotion: &EmotionTrack,
) -> Vec<Frame> {
    let mut stream = NeuralStream::new(model, s, emotion.clone()).unwrap();
    let mut out = Vec::new();
    for c in samples.chunks(160) {
        out.extend(stream.push(c).unwrap());
    }
    out.extend(stream.finish().unwrap());
    out
}

fn offline(engine: &NeuralEngine, samples: &[f32], emotion: &EmotionTrack) -> Vec<Frame> {
    let speech = Speech::from_samples_16k(samples.to_vec()).unwrap();
    engine.animate(&speech, emotion).unwrap().frames().to_vec()
}

/// Max and mean absolute difference over all values of all frames.
fn distance(a: &[Frame], b: &[Frame]) -> (f32, f64) {
    assert_eq!(a.len(), b.len());
    let (mut max, mut sum) = (0f32, 0f64);
    for (x, y) in a.iter().zip(b) {
        for (p, q) in x.iter().zip(y) {
            let d = (p - q).abs();
            max = max.max(d);
            sum += f64::from(d);
        }
    }
    (max, sum / (a.len() * emoface::CONTROL_COUNT) as f64)
}

fn bits(frames: &[Frame]) -> Vec<u32> {
    frames.iter().flatten().map(|v| v.to_bits()).collect()
}

#[test]
fn chunking_does_not_change_a_single_bit() {
    let happy: EmotionTrack = Emotion::Happy.into();
    let mut clips = cases();
    clips.push(sentence()[..32_000].to_vec());
    // The fixture cases and 2 s of the sentence with one setting, the 2 s with a second (its
    // look-ahead off the conv grid).
    for (s, clips) in [
        (settings(1.0, 6, 0.0), &clips[1..]),
        (settings(0.5, 4, 0.07), &clips[CASES..]),
    ] {
        let engine = engine(s);
        for clip in clips {
            let whole = stream(&engine, clip, clip.len(), &happy);
            for chunk in [1, 160, 16_000] {
                let chunked = stream(&engine, clip, chunk, &happy);
                assert!(
                    bits(&chunked) == bits(&whole),
                    "{} samples in chunks of {chunk} differ from one push",
                    clip.len()
                );
            }
        }
    }
}

#[test]
fn frame_count_is_the_offline_one() {
    let neutral: EmotionTrack = Emotion::Neutral.into();
    let sentence = sentence();
    let engine = engine(StreamSettings::default());
    let mut clips = cases();
    // The shortest clips the network takes, and lengths around frame and conv boundaries.
    for n in [400, 401, 533, 534, 720, 721, 1040, 1041, 16_000, 16_267] {
        clips.push(sentence[..n].to_vec());
    }
    for clip in &clips {
        let t = offline(&engine, clip, &neutral).len();
        assert_eq!(t, frame_count(clip.len()));
        for s in [settings(0.3, 1, 0.0), settings(2.0, 7, 0.25)] {
            let frames = stream_with(engine.model(), &s, clip, &neutral);
            assert_eq!(frames.len(), t, "{s:?}: {} samples", clip.len());
        }
    }
}

/// Distance from the offline engine, and its two parts (see `emoface_neural::stream`): the time
/// grid (`grid`: the offline network on the whole clip with the stream's time mapping, against the
/// offline engine) and the window (the stream against `grid`).
///
/// Measured on the tiny fixture model (random weights; the committed sentence, 4.6 s, happy;
/// outputs within +-2.6), before post-processing:
///
/// | context, hop, look-ahead | total max / mean | window max / mean |
/// |---|---|---|
/// | 0.5 s, 3, 0 | 2.20 / 0.139 | 1.80 / 0.056 |
/// | 1 s, 6, 0 | 2.20 / 0.134 | 1.66 / 0.041 |
/// | 2 s, 12, 0.2 s | 2.17 / 0.132 | 1.84 / 0.032 |
/// | 4 s, 30, 1 s | 2.17 / 0.112 | 0.12 / 0.0095 |
/// | 20 s, 6, 10 s (one window, the whole clip) | 2.18 / 0.110 | 0 / 0 |
///
/// The grid alone is 2.18 / 0.110: random conv features change completely from one 20 ms conv
/// frame to the next (as much as their own size), so the offline mapping's lag of up to 0.4 conv
/// frames changes the output about as much as any change could; a trained model's features are
/// smooth at that scale. The window part comes from the transformer's shorter context and from
/// the statistics (input normalisation, layer 0's GroupNorm) of the audio heard so far, not the
/// whole clip's: largest at the speech's onset half a second in (frames 22-33 give the maxima),
/// where what has been heard is mostly silence.
///
/// What is asserted: the whole-clip window (the last window, with the whole clip's statistics)
/// reproduces `grid` to rounding; the window part shrinks
/// as the window and look-ahead grow; every figure stays within the measured one, with [`MARGIN`]
/// for the figures' rounding (half a unit of their last digit is at most 0.6%) and other CPUs'.
const MARGIN: f64 = 1.02;

#[test]
fn distance_from_the_offline_engine_is_within_the_measured_bound() {
    let happy: EmotionTrack = Emotion::Happy.into();
    let clip = sentence();
    // (settings, total max, total mean, window max, window mean): the measured figures.
    let table = [
        (settings(0.5, 3, 0.0), 2.20, 0.139, 1.80, 0.056),
        (settings(1.0, 6, 0.0), 2.20, 0.134, 1.66, 0.041),
        (settings(2.0, 12, 0.2), 2.17, 0.132, 1.84, 0.032),
        (settings(4.0, 30, 1.0), 2.17, 0.112, 0.12, 0.0095),
        (settings(20.0, 6, 10.0), 2.18, 0.110, 1e-5, 1e-6),
    ];
    let engine = engine(StreamSettings::default());
    let exact = offline(&engine, &clip, &happy);
    let grid = offline_on_stream_grid(engine.model(), &clip, &happy).unwrap();
    let (gmax, gmean) = distance(&grid, &exact);
    let mut last_window_mean = f64::INFINITY;
    for (s, total_max, total_mean, window_max, window_mean) in table {
        let streamed = stream_with(engine.model(), &s, &clip, &happy);
        let (tmax, tmean) = distance(&streamed, &exact);
        let (wmax, wmean) = distance(&streamed, &grid);
        eprintln!(
            "context {} s, hop {}, lookahead {} s: total max {tmax:.4} mean {tmean:.5}; window max \
             {wmax:.4} mean {wmean:.5}; grid max {gmax:.4} mean {gmean:.5}",
            s.context_s, s.hop_frames, s.lookahead_s
        );
        assert!(tmax <= total_max * MARGIN as f32, "{s:?}: total max {tmax}");
        assert!(tmean <= total_mean * MARGIN, "{s:?}: total mean {tmean}");
        assert!(
            wmax <= window_max * MARGIN as f32,
            "{s:?}: window max {wmax}"
        );
        assert!(wmean <= window_mean * MARGIN, "{s:?}: window mean {wmean}");
        assert!(
            wmean < last_window_mean,
            "{s:?}: a longer window is not closer"
        );
        last_window_mean = wmean;
    }
}

#[test]
fn too_short_audio_is_a_clear_error() {
    let engine = engine(StreamSettings::default());
    for n in [0, 1, 266, 267, 399] {
        let mut s = engine.stream(Emotion::Sad.into()).unwrap();
        assert!(s.push(&vec![0.1; n]).unwrap().is_empty());
        match s.finish() {
            Err(EngineError::Run(m)) => {
                assert!(
                    m.contains(&format!("{n} samples")) && m.contains("400"),
                    "{n}: {m}"
                );
            }
            other => panic!("{n} samples: expected an error, got {other:?}"),
        }
        // The stream is still usable: more audio, then a proper end.
        s.push(&vec![0.1; 400]).unwrap();
        assert_eq!(s.finish().unwrap().len(), frame_count(n + 400));
    }
}

#[test]
fn finish_flushes_once_and_a_finished_stream_takes_no_audio() {
    let engine = engine(StreamSettings::default());
    let clip = &cases()[3];
    let mut s = engine.stream(Emotion::Fear.into()).unwrap();
    let mut n = s.push(clip).unwrap().len();
    n += s.finish().unwrap().len();
    assert_eq!(n, frame_count(clip.len()));
    assert!(s.finish().unwrap().is_empty());
    assert!(matches!(s.push(&[0.0; 160]), Err(EngineError::Run(m)) if m.contains("finished")));
}

/// `set_emotion` during a stream acts as the offline track would from the frame it takes effect.
#[test]
fn emotion_changes_apply_per_frame() {
    let engine = engine(StreamSettings::default());
    let clip = sentence();
    let neutral = EmotionTrack::constant(EmotionLevel::full(Emotion::Neutral));
    let mut s = engine.stream(neutral.clone()).unwrap();
    let mut changed = Vec::new();
    let (before, after) = clip.split_at(16_000);
    changed.extend(s.push(before).unwrap());
    let key = EmotionKey {
        time_s: s.frames_out() as f64 / f64::from(FPS),
        level: EmotionLevel::full(Emotion::Angry),
    };
    let track = neutral.with_key(key).unwrap();
    s.set_emotion(track.clone());
    assert_eq!(s.emotion(), &track);
    changed.extend(s.push(after).unwrap());
    changed.extend(s.finish().unwrap());
    // The same as a stream that had the whole timeline from the start.
    let planned = stream(&engine, &clip, 160, &track);
    assert!(bits(&changed) == bits(&planned));
    // And close to the offline engine with that timeline.
    let grid = offline_on_stream_grid(engine.model(), &clip, &track).unwrap();
    let (_, mean) = distance(&changed, &grid);
    assert!(mean <= 0.1, "{mean}");
}

#[test]
fn latency_is_reported_and_memory_stays_bounded() {
    let model = EmoFace::load(&fixture("tiny_a.pth")).unwrap();
    for (s, latency) in [
        // Hop 3 (50 ms): the worst first frame waits 50 ms + 25 ms (its conv frame's field).
        (settings(1.0, 3, 0.0), 0.075),
        (settings(1.0, 6, 0.0), 0.125),
        // 100 ms of hop, 40 ms of look-ahead and 5 ms more to reach the conv grid.
        (settings(1.0, 6, 0.04), 0.145),
    ] {
        let mut stream = NeuralStream::new(&model, &s, Emotion::Happy.into()).unwrap();
        assert!(
            (stream.lookahead_s() - latency).abs() < 1e-9,
            "{s:?}: {}",
            stream.lookahead_s()
        );
        assert_eq!(s.latency_s(&model).unwrap(), stream.lookahead_s());
        if s.hop_frames != 6 || s.lookahead_s == 0.0 {
            continue;
        }
        let clip = sentence();
        let mut most = 0;
        for c in clip.chunks(160) {
            stream.push(c).unwrap();
            most = most.max(stream.buffered());
        }
        let bound = ((s.context_s + s.lookahead_s) * 16_000.0) as usize + 6 * 267 + 3 * 320;
        assert!(most <= bound, "{s:?}: {most} samples held > {bound}");
    }
}

#[test]
fn bad_settings_are_clear_errors() {
    let model = EmoFace::load(&fixture("tiny_a.pth")).unwrap();
    for (s, words) in [
        (settings(1.0, 0, 0.0), "hop_frames 0"),
        (settings(1.0, 601, 0.0), "hop_frames 601"),
        (settings(1.0, 3, -0.1), "lookahead_s -0.1"),
        (settings(1.0, 3, f64::NAN), "lookahead_s NaN"),
        (settings(0.0, 3, 0.0), "context_s 0"),
        (settings(61.0, 3, 0.0), "context_s 61"),
        (settings(0.1, 6, 0.0), "too short"),
        (settings(0.5, 6, 0.5), "at least"),
    ] {
        let e = NeuralStream::new(&model, &s, Emotion::Happy.into())
            .err()
            .unwrap_or_else(|| panic!("{s:?} accepted"))
            .to_string();
        assert!(e.contains(words), "{s:?}: {e}");
        let engine = NeuralEngine::new(
            EmoFace::load(&fixture("tiny_a.pth")).unwrap(),
            LongAudio::Auto,
        )
        .unwrap();
        assert!(engine.with_stream_settings(s).is_err());
    }
}

/// The neural stream under the post-processing stream, as the server and `emoface live` use it.
#[test]
fn live_stream_runs_on_the_neural_engine() {
    let engine = engine(StreamSettings::default());
    let clip = sentence();
    let post = emoface::post::PostSettings::default();
    let mut live = emoface::live::LiveStream::new(&engine, Emotion::Happy.into(), &post).unwrap();
    let mut n = 0;
    for c in clip.chunks(320) {
        n += live.push(c).unwrap().len();
    }
    n += live.finish().unwrap().len();
    assert_eq!(n, frame_count(clip.len()));
    assert!(live.latency_s() > 0.075);
}
