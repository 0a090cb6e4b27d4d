//! `emoface eval` on performance data end to end: this project's synthetic performance data
//! (crates/emoface-train/tests/fixtures/lipsync, in the dev set's manifest layout), a Live Link Face
//! take, and bad data. None of it needs real speech: the figures are checked against the library's.

mod common;

use std::path::{Path, PathBuf};

use common::{emoface, speech, stderr};
use emoface_train::Performance;

fn lipsync_fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface-train/tests/fixtures/lipsync")
        .join(rel)
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

fn stdout(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn eval_reports_lip_sync_per_clip_and_set_with_the_envelope() {
    let manifest = lipsync_fixture("MANIFEST.csv");
    let out = emoface(&[
        "eval",
        "--data",
        path_str(&manifest),
        "--model",
        "acoustic",
        "--model",
        "acoustic",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let header = text
        .lines()
        .find(|l| l.starts_with("set "))
        .unwrap_or_else(|| panic!("no header row in\n{text}"));
    let columns: Vec<&str> = header.split('|').map(str::trim).collect();
    assert_eq!(columns.len(), 3, "two models side by side: {header}");
    assert!(
        columns[0].ends_with("jaw r"),
        "the envelope's column: {header}"
    );
    for model in &columns[1..] {
        let names: Vec<&str> = model
            .split("  ")
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .collect();
        assert_eq!(
            names,
            ["jaw r", "vs env", "rounding", "lag ms", "r at lag"],
            "{header}"
        );
    }
    for row in ["sentence_de", "syllables_44k", "(1 clip)"] {
        assert!(text.contains(row), "{row} in\n{text}");
    }

    // The figures are those of what `emoface animate --emotion neutral --no-blink --no-gaze` writes,
    // scored by the library (to the 6 decimals of the file).
    let out = emoface(&["eval", "--data", path_str(&manifest), "--json", "-"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(json["kind"], "manifest");
    let clips = json["models"][0]["clips"].as_array().expect("clips");
    let data = Performance::open_manifest(&manifest).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (clip, reported) in data.clips.iter().zip(clips) {
        let txt = dir.path().join(format!("{}.txt", clip.name));
        let animate = emoface(&[
            "animate",
            path_str(&clip.audio),
            "--emotion",
            "neutral",
            "--no-blink",
            "--no-gaze",
            "-o",
            path_str(&txt),
        ]);
        assert!(animate.status.success(), "{}", stderr(&animate));
        let figures = clip.score(&emoface::formats::read_file(&txt).unwrap());
        assert_eq!(reported["clip"], clip.name.as_str());
        assert_eq!(reported["lag_ms"], figures.lag_ms);
        for (name, want) in [
            ("jaw_r", figures.jaw_r),
            ("rounding_r", figures.rounding_r),
            ("jaw_r_at_lag", figures.jaw_r_at_lag),
            ("envelope_r", clip.envelope_r().unwrap().unwrap()),
        ] {
            let got = reported[name].as_f64().expect(name);
            assert!(
                (got - want).abs() < 1e-6,
                "{}: {name} {got} vs {want}",
                clip.name
            );
        }
    }
    let sets = json["models"][0]["sets"].as_array().expect("sets");
    assert_eq!(
        (sets[0]["set"].clone(), sets[1]["set"].clone()),
        ("artist".into(), "tracked".into())
    );
}

/// A Live Link Face take in the app's format (only the columns used here, and a few others), beside
/// a copy of the 44.1 kHz speech fixture (4.6 s, longer than the take).
fn write_take(dir: &Path) -> PathBuf {
    let mut text = String::from(
        "Timecode,BlendshapeCount,EyeBlinkLeft,JawOpen,MouthFunnel,MouthPucker,HeadYaw\n",
    );
    for f in 0..170 {
        let jaw = (f * 37 % 700) as f64 / 1024.0;
        let round = (f * 13 % 400) as f64 / 1024.0;
        text += &format!(
            "10:20:{:02}:{:02}.000,61,0.0,{jaw:.10},{round:.10},{:.10},0.01\n",
            f / 60,
            f % 60,
            round / 2.0
        );
    }
    let take = dir.join("MySlate_3_iPhone.csv");
    std::fs::write(&take, text).unwrap();
    std::fs::copy(speech("speech_44k.wav"), dir.join("MySlate_3_iPhone.wav")).unwrap();
    take
}

#[test]
fn eval_measures_a_live_link_face_take() {
    let dir = tempfile::tempdir().unwrap();
    let take = write_take(dir.path());
    let out = emoface(&["eval", "--data", path_str(&take)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains("performance take") && text.contains("MySlate_3_iPhone"),
        "{text}"
    );

    let audio = dir.path().join("speech.wav");
    std::fs::rename(dir.path().join("MySlate_3_iPhone.wav"), &audio).unwrap();
    let out = emoface(&["eval", "--data", path_str(&take)]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("no audio beside the take") && err.contains("--audio"),
        "{err}"
    );
    let out = emoface(&[
        "eval",
        "--data",
        path_str(&take),
        "--audio",
        path_str(&audio),
        "--json",
        "-",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(json["kind"], "take");
    assert_eq!(json["models"][0]["clips"][0]["set"], "take");
}

#[test]
fn eval_refuses_bad_performance_data() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        lipsync_fixture("tracked/syllables_44k.wav"),
        dir.path().join("a.wav"),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("a.csv"),
        "frame,time,JawOpen,MouthPucker\n0,0,0.1,0.2\n1,0.04,0.2,oops\n",
    )
    .unwrap();
    let manifest = dir.path().join("MANIFEST.csv");
    std::fs::write(
        &manifest,
        "audio,curves,set,fps,jaw,rounding\na.wav,a.csv,s,25,JawOpen,MouthPucker\n",
    )
    .unwrap();
    let out = emoface(&["eval", "--data", path_str(&manifest)]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.starts_with("error: ")
            && err.contains("a.csv: line 3")
            && err.contains("column 4 (MouthPucker)")
            && !err.contains("panicked"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");

    let out = emoface(&["eval", "--data", path_str(&manifest), "--audio", "a.wav"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("--audio is for a Live Link Face take"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn eval_measures_telephone_audio_without_the_envelope() {
    let dir = tempfile::tempdir().unwrap();
    let take = write_take(dir.path());
    // The take's audio at 8 kHz (every n-th sample: aliased, which the table does not mind).
    let wav = dir.path().join("MySlate_3_iPhone.wav");
    let mut reader = hound::WavReader::open(&wav).unwrap();
    let rate = reader.spec().sample_rate;
    let samples: Vec<i16> = reader.samples::<i16>().map(Result::unwrap).collect();
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 8_000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut writer = hound::WavWriter::create(&wav, spec).unwrap();
    let n = (samples.len() as u64 * 8_000 / u64::from(rate)) as usize;
    for i in 0..n {
        writer
            .write_sample(samples[i * rate as usize / 8_000])
            .unwrap();
    }
    writer.finalize().unwrap();

    let out = emoface(&["eval", "--data", path_str(&take)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let row = text
        .lines()
        .find(|l| l.starts_with("take ") && l.contains("MySlate_3_iPhone"))
        .unwrap_or_else(|| panic!("no clip row in\n{text}"));
    let fields: Vec<&str> = row.split_whitespace().collect();
    // set, clip, frames, envelope | jaw r, vs env, ...
    assert_eq!(fields[3], "-", "{row}");
    assert_eq!(fields[6], "-", "{row}");
    assert!(fields[5].parse::<f64>().is_ok(), "{row}");
    assert!(
        text.contains("no envelope where the audio is at 8000 Hz"),
        "{text}"
    );

    let out = emoface(&["eval", "--data", path_str(&take), "--json", "-"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let model = &json["models"][0];
    assert!(model["clips"][0]["envelope_r"].is_null(), "{model}");
    assert!(model["sets"][0]["envelope_r"].is_null(), "{model}");
    assert!(model["clips"][0]["jaw_r"].is_f64(), "{model}");
}
