//! Hostile input at the library's edges (issue 18): decompression bombs stop at the clip limit,
//! samples that no recording holds are refused, files cut short say so, settings that would cost
//! without bound are refused by name, no writer lets a NaN through, and temporary files of killed
//! writers are cleaned up.

mod support;

use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use emoface::audio::{self, AudioError, DecodeLimits, MAX_SAMPLE, Speech};
use emoface::engine::{AcousticEngine, Engine};
use emoface::formats::{self, Format};
use emoface::live::stream::LiveStream;
use emoface::output::Output;
use emoface::post::{self, GazeSettings, PostSettings, SavgolSettings};
use emoface::preview::PreviewOptions;
use emoface::{Animation, CONTROL_COUNT, Emotion};
use support::flac::constant_flac;

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(rel)
}

/// A 32-bit float WAV of `samples` at `rate` Hz, written by hound.
fn f32_wav(samples: &[f32], rate: u32) -> Vec<u8> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
    };
    let mut bytes = Cursor::new(Vec::new());
    let mut w = hound::WavWriter::new(&mut bytes, spec).unwrap();
    for &s in samples {
        w.write_sample(s).unwrap();
    }
    w.finalize().unwrap();
    bytes.into_inner()
}

#[test]
fn a_flac_bomb_stops_at_the_clip_limit() {
    // 1200 s declared and held in 12 KB: refused once 20 s have come out.
    let bomb = constant_flac(48_000, 1200 * 48_000, 1000, 65_535, 1200 * 48_000);
    assert!(bomb.len() < 16 << 10, "{} bytes", bomb.len());
    let e = audio::decode_with(bomb, None, &DecodeLimits::max_s(20.0)).unwrap_err();
    assert!(
        matches!(e, AudioError::TooLong { limit_s, .. } if limit_s == 20.0),
        "{e:?}"
    );
    assert!(e.to_string().contains("limit of 20 s"), "{e}");
    // The same when the header declares nothing (total samples 0: unknown).
    let quiet = constant_flac(8_000, 10 * 3600 * 8_000, 1000, 65_535, 0);
    let e = audio::decode_with(quiet, None, &DecodeLimits::max_s(30.0)).unwrap_err();
    assert!(matches!(e, AudioError::TooLong { .. }), "{e:?}");
    // Within the limit the blocks decode to what they hold: the constant, for the whole length.
    let ok = constant_flac(48_000, 5 * 48_000, 8192, 4096, 5 * 48_000);
    let speech = audio::decode_with(ok, None, &DecodeLimits::max_s(20.0)).unwrap();
    assert_eq!(speech.samples().len(), 5 * 16_000);
    let middle = &speech.samples()[16_000..64_000];
    assert!(
        middle.iter().all(|&s| (s - 0.25).abs() < 1e-3),
        "constant 8192/32768"
    );
    assert_eq!(speech.truncation(), None);
}

#[test]
fn the_limit_counts_at_the_streams_own_rate() {
    // One second over at 384 kHz (near FLAC's highest rate) and at 1 kHz: the count is of seconds,
    // whatever the rate.
    for rate in [384_000u32, 1_000] {
        let n = u64::from(rate) * 3;
        let flac = constant_flac(rate, n, 100, 65_535, n);
        let e = audio::decode_with(flac.clone(), None, &DecodeLimits::max_s(2.0)).unwrap_err();
        assert!(matches!(e, AudioError::TooLong { .. }), "{rate}: {e:?}");
        let speech = audio::decode_with(flac, None, &DecodeLimits::max_s(3.0)).unwrap();
        assert_eq!(speech.samples().len(), 48_000, "{rate}");
    }
}

#[test]
fn a_cancelled_decode_stops() {
    let cancel = Arc::new(AtomicBool::new(true));
    let limits = DecodeLimits {
        max_s: 60.0,
        cancel: Some(cancel),
    };
    let bytes = std::fs::read(fixture("speech/speech_16k.wav")).unwrap();
    let e = audio::decode_with(bytes, None, &limits).unwrap_err();
    assert!(matches!(e, AudioError::Cancelled { .. }), "{e:?}");
}

#[test]
fn samples_no_recording_holds_are_refused() {
    // A valid float WAV whose samples are near f32::MAX: refused, naming where.
    let mut x = vec![0.1f32; 8000];
    x[4000] = 3e38;
    let e = audio::decode(f32_wav(&x, 16_000), None).unwrap_err();
    match &e {
        AudioError::OutOfRange { index, seconds, .. } => {
            assert_eq!((*index, *seconds), (4000, 0.25))
        }
        other => panic!("{other:?}"),
    }
    assert!(e.to_string().contains("0.250 s"), "{e}");
    assert!(matches!(
        Speech::from_samples_16k(vec![-2.0 * MAX_SAMPLE; 400]),
        Err(AudioError::OutOfRange { index: 0, .. })
    ));
}

#[test]
fn the_loudest_accepted_audio_animates_to_finite_frames() {
    // Full-scale noise at the largest magnitude accepted: everything the engine and the
    // post-processing compute stays finite.
    let mut state = 0x853c_49e6_748f_ea9bu64;
    let samples: Vec<f32> = (0..32_000)
        .map(|i| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            let noise = (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0;
            // Silence in the middle: the level jumps from nothing to the most there can be.
            if (12_000..16_000).contains(&i) {
                0.0
            } else {
                noise * MAX_SAMPLE
            }
        })
        .collect();
    let speech = Speech::from_samples_16k(samples.clone()).unwrap();
    let engine = AcousticEngine::default();
    let mut anim = engine.animate(&speech, &Emotion::Happy.into()).unwrap();
    post::apply(&mut anim, &PostSettings::default()).unwrap();
    anim.check_finite().unwrap();
    let mut live = LiveStream::new(&engine, Emotion::Sad.into(), &PostSettings::default()).unwrap();
    let mut frames = live.push(&samples).unwrap();
    frames.extend(live.finish().unwrap());
    emoface::animation::check_finite(&frames, 0).unwrap();
}

#[test]
fn a_live_stream_refuses_bad_samples_where_they_are() {
    let engine = AcousticEngine::default();
    let mut live = LiveStream::new(&engine, Emotion::Neutral.into(), &PostSettings::default())
        .unwrap()
        .with_input_rate(48_000)
        .unwrap();
    live.push(&vec![0.0; 4800]).unwrap();
    let mut chunk = vec![0.0f32; 480];
    chunk[10] = f32::NAN;
    let e = live.push(&chunk).unwrap_err().to_string();
    assert!(e.contains("sample 4810") && e.contains("0.100 s"), "{e}");
    chunk[10] = 1e30;
    let e = live.push(&chunk).unwrap_err().to_string();
    assert!(e.contains("must lie within"), "{e}");
}

#[test]
fn a_file_cut_short_says_so() {
    let cut = audio::load(&fixture("audio/truncated.wav")).unwrap();
    let t = cut.truncation().expect("truncation reported");
    assert_eq!((t.declared_s, t.decoded_s), (0.5, 0.25));
    assert!(t.to_string().contains("cut short"), "{t}");
    // Cut after 2000 bytes (issue 18): a few frames, and the word that the file was short.
    let whole = std::fs::read(fixture("speech/speech_16k.wav")).unwrap();
    let short = audio::decode(whole[..2000].to_vec(), None).unwrap();
    assert!(short.truncation().is_some());
    for whole in [
        "audio/tone_s16_16k.wav",
        "audio/tone_44k.flac",
        "audio/tone_44k.mp3",
        "audio/tone_44k.ogg",
        "audio/tone_adpcm_ms_44k.wav",
        "audio/tone_f32_44k.wav",
        "speech/speech_48k.wav",
    ] {
        let speech = audio::load(&fixture(whole)).unwrap();
        assert_eq!(speech.truncation(), None, "{whole}");
    }
}

#[test]
fn settings_that_cost_without_bound_are_refused_by_name() {
    let wide = SavgolSettings {
        window: 100_001,
        order: 3,
    };
    let e = wide.validate().unwrap_err().to_string();
    assert!(e.contains("smooth.window") && e.contains("255"), "{e}");
    let file = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(file.path(), r#"{"smooth": {"window": 1000000001}}"#).unwrap();
    let e = PostSettings::from_json_file(file.path())
        .unwrap_err()
        .to_string();
    assert!(e.contains("smooth.window"), "{e}");
    let far = GazeSettings {
        max_radius: 1e308,
        ..GazeSettings::default()
    };
    let e = far.validate().unwrap_err().to_string();
    assert!(e.contains("max_radius") && e.contains("<= 1"), "{e}");
    // The widest window allowed smooths a clip shorter than itself.
    let mut anim = Animation::zeros(20);
    post::smooth(
        &mut anim,
        &SavgolSettings {
            window: 255,
            order: 7,
        },
    )
    .unwrap();
    anim.check_finite().unwrap();
}

#[test]
fn no_writer_lets_a_nan_through() {
    let dir = tempfile::tempdir().unwrap();
    let mut anim = Animation::zeros(10);
    anim.frames_mut()[7][12] = f32::NAN;
    let e = anim.check_finite().unwrap_err();
    assert_eq!(e.frame, 7);
    assert_eq!(e.control, emoface::Rig::metahuman().column_key(12));
    for ext in [
        "txt",
        "csv",
        "json",
        "anim",
        "ue.csv",
        "arkit.json",
        "png",
        "html",
    ] {
        let path = dir.path().join(format!("out.{ext}"));
        let kind = Output::from_path(&path).unwrap();
        let e = kind
            .write(&anim, None, &path, &PreviewOptions::default())
            .unwrap_err();
        assert!(e.to_string().contains("not a finite number"), "{ext}: {e}");
        assert!(!path.exists(), "{ext}");
    }
    let path = dir.path().join("direct.txt");
    assert!(formats::write_file(&anim, &path, Format::Reference).is_err());
    assert!(!path.exists());
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "no leftovers"
    );
    anim.frames_mut()[7][12] = f32::INFINITY;
    assert!(anim.check_finite().is_err());
    assert_eq!(CONTROL_COUNT, anim.frames()[0].len());
}

#[test]
fn a_write_cleans_the_leftovers_of_killed_writers() {
    let dir = tempfile::tempdir().unwrap();
    // Left by a writer that was killed: nothing holds a lock on it.
    let stale = dir.path().join(".emoface-Xy12ab.tmp");
    std::fs::write(&stale, vec![0u8; 4096]).unwrap();
    // Being written by a live writer, which holds its lock.
    let live = dir.path().join(".emoface-batch-7-9-Qq.tmp");
    std::fs::write(&live, b"partial").unwrap();
    let held = std::fs::File::open(&live).unwrap();
    fs4::FileExt::try_lock(&held).unwrap();
    let out = dir.path().join("anim.txt");
    formats::write_file(&Animation::zeros(3), &out, Format::Reference).unwrap();
    assert!(!stale.exists(), "a dead writer's file is removed");
    assert!(live.exists(), "a live writer's file stays");
    assert_eq!(formats::read_file(&out).unwrap().len(), 3);
    drop(held);
    assert_eq!(
        emoface::output::atomic::remove_stale_temp_files(dir.path()),
        1
    );
    assert!(!live.exists());
}
