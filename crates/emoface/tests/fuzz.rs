//! Fuzz targets of the library's readers (issue 18): audio decoders, animation files, batch
//! manifests, post-processing settings and landmark files. Each replays its regression corpus
//! (`tests/fuzz/corpus/<target>/`, inputs that once failed) and then a bounded number of mutations
//! of its seeds; see `tests/support/fuzz.rs` for longer runs.
//!
//! What every target checks: no panic (and no abort: no allocation beyond what the input can
//! justify), and what is read is usable. Decoded audio is finite, in range and within the clip
//! limit; an animation read writes back to a file that reads back the same; a manifest's outputs
//! stay in the output folder and off the summary; settings that validate post-process a clip to
//! finite values; a landmark track stays within its frame limit and its eye ratios are finite.

mod support;

use std::path::{Path, PathBuf};

use emoface::audio::{self, DecodeLimits, MAX_SAMPLE, SAMPLE_RATE};
use emoface::batch::{Manifest, Shard, Summary};
use emoface::blink_stats::{self, LandmarkFormat, ReadOptions};
use emoface::formats::{self, Format};
use emoface::output::Output;
use emoface::post::{self, PostSettings};
use emoface::{Animation, CONTROL_COUNT};
use support::fuzz::fuzz;

fn manifest_dir() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn corpus(target: &str) -> PathBuf {
    manifest_dir().join("tests/fuzz/corpus").join(target)
}

fn fixture(rel: &str) -> Vec<u8> {
    std::fs::read(manifest_dir().join("tests/fixtures").join(rel)).unwrap()
}

/// Limit of the audio target: a bomb may decode to at most this.
const CLIP_S: f64 = 5.0;

#[test]
fn audio_decoders() {
    let seeds = [
        "audio/tone_44k.flac",
        "audio/tone_44k.mp3",
        "audio/tone_44k.ogg",
        "audio/tone_adpcm_ms_44k.wav",
        "audio/tone_u8_44k.wav",
        "audio/tone_s24_44k.wav",
        "audio/tone_f32_44k.wav",
        "audio/tone_stereo_s16_16k.wav",
        "audio/tone_with_video_44k.ogg",
        "audio/truncated.wav",
    ]
    .map(fixture)
    .to_vec();
    fuzz(
        "audio",
        &corpus("audio"),
        seeds,
        400,
        |bytes| match audio::decode_with(bytes.to_vec(), None, &DecodeLimits::max_s(CLIP_S)) {
            Ok(speech) => {
                let x = speech.samples();
                assert!(x.len() as f64 <= CLIP_S * f64::from(SAMPLE_RATE) + 1.0);
                assert!(x.iter().all(|v| v.abs() <= MAX_SAMPLE));
            }
            Err(e) => assert!(!e.to_string().is_empty()),
        },
    );
}

/// A few frames with every kind of value the writers format.
fn sample_animation() -> Animation {
    let frames = (0..4)
        .map(|t| {
            let mut f = [0.0f32; CONTROL_COUNT];
            for (c, v) in f.iter_mut().enumerate() {
                *v = ((t * 31 + c * 7) % 200) as f32 / 100.0 - 1.0;
            }
            f
        })
        .collect();
    Animation::new(60, frames)
}

#[test]
fn animation_readers() {
    let anim = sample_animation();
    let seeds = Format::ALL
        .iter()
        .map(|&f| formats::to_string(&anim, f).into_bytes())
        .collect();
    fuzz("animation", &corpus("animation"), seeds, 600, |bytes| {
        let Ok(text) = std::str::from_utf8(bytes) else {
            return;
        };
        for format in Format::ALL {
            let Ok(first) = formats::from_str(text, format, "fuzz") else {
                continue;
            };
            first.check_finite().unwrap();
            // What was read is written, and that reads back to itself.
            let written = formats::to_string(&first, format);
            let again = formats::from_str(&written, format, "written")
                .unwrap_or_else(|e| panic!("{format:?}: its own output does not read: {e}"));
            assert_eq!(formats::to_string(&again, format), written, "{format:?}");
        }
    });
}

#[test]
fn manifests() {
    let seeds = vec![
        b"audio,emotion,timeline,output,model,formats,seed\na.wav,happy:0.5,,x/y,,txt;anim,3\nb.wav,,\"0:neutral,1:sad\",,,json,\n".to_vec(),
        b"{\"audio\": \"a.wav\", \"output\": \"one\", \"formats\": [\"txt\", \"arkit.json\"]}\n{\"audio\": \"b.wav\", \"seed\": 9}\n".to_vec(),
    ];
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    fuzz("manifest", &corpus("manifest"), seeds, 400, |bytes| {
        for name in ["m.csv", "m.jsonl"] {
            let path = dir.path().join(name);
            std::fs::write(&path, bytes).unwrap();
            let Ok(manifest) = Manifest::read(&path, &[Output::Animation(Format::Reference)])
            else {
                continue;
            };
            let Ok(plan) = emoface::batch::plan(&manifest, &out, Shard::ALL) else {
                continue;
            };
            for item in &plan.items {
                for (_, p) in &item.outputs {
                    let rel = p.strip_prefix(&out).expect("inside the output folder");
                    assert!(
                        rel.components()
                            .all(|c| matches!(c, std::path::Component::Normal(_)))
                    );
                    assert!(!Summary::is_file_name(&rel.to_string_lossy()), "{rel:?}");
                }
            }
        }
    });
}

#[test]
fn post_settings() {
    let seeds = vec![
        PostSettings::default().to_json().into_bytes(),
        br#"{"blink": {"mu": 3.2, "sigma": 0.4}, "gaze": null, "seed": 7}"#.to_vec(),
        br#"{"smooth": {"window": 31, "order": 5}, "gaze": {"min_radius": 0.05, "max_radius": 0.9}}"#
            .to_vec(),
    ];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("settings.json");
    fuzz("settings", &corpus("settings"), seeds, 600, |bytes| {
        std::fs::write(&path, bytes).unwrap();
        let Ok(settings) = PostSettings::from_json_file(&path) else {
            return;
        };
        let mut anim = Animation::zeros(300);
        post::apply(&mut anim, &settings).unwrap();
        anim.check_finite().unwrap();
        let again = PostSettings::from_json_file(write_json(dir.path(), &settings.to_json()))
            .expect("written settings read back");
        assert_eq!(again, settings);
    });
}

fn write_json(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join("written.json");
    std::fs::write(&path, text).unwrap();
    path
}

/// Two frames of landmarks: a plain file and an OpenFace CSV.
fn landmark_seeds() -> Vec<Vec<u8>> {
    let point = |k: usize| [100.0 + 3.0 * k as f64, 200.0 + (k % 7) as f64];
    let plain: String = (0..2)
        .map(|_| {
            (0..68)
                .flat_map(point)
                .map(|v| format!("{v:.1}"))
                .collect::<Vec<_>>()
                .join(",")
                + "\n"
        })
        .collect();
    let mut openface = String::from("frame, face_id, timestamp, confidence, success");
    for axis in ["x", "y"] {
        for k in 0..68 {
            openface.push_str(&format!(", {axis}_{k}"));
        }
    }
    openface.push('\n');
    for frame in 1..=2 {
        openface.push_str(&format!("{frame}, 0, {:.3}, 0.98, 1", frame as f64 / 30.0));
        for axis in 0..2 {
            for k in 0..68 {
                openface.push_str(&format!(", {:.1}", point(k)[axis]));
            }
        }
        openface.push('\n');
    }
    vec![plain.into_bytes(), openface.into_bytes()]
}

#[test]
fn landmark_readers() {
    fuzz(
        "landmarks",
        &corpus("landmarks"),
        landmark_seeds(),
        400,
        |bytes| {
            let Ok(text) = std::str::from_utf8(bytes) else {
                return;
            };
            for format in [
                LandmarkFormat::Auto,
                LandmarkFormat::OpenFace,
                LandmarkFormat::Plain,
            ] {
                let options = ReadOptions {
                    format,
                    ..ReadOptions::default()
                };
                let Ok(track) = blink_stats::parse_landmarks(text, Path::new("fuzz.csv"), &options)
                else {
                    continue;
                };
                assert!(track.frames.len() as u64 <= blink_stats::landmarks::MAX_FRAMES);
                for ear in blink_stats::ear_track(&track).into_iter().flatten() {
                    assert!(ear.mean.is_finite() && ear.left.is_finite() && ear.right.is_finite());
                }
            }
        },
    );
}
