//! `emoface eval` on performance data end to end: this project's synthetic performance data
//! (crates/emoface-train/tests/fixtures/lipsync, in the dev set's manifest layout), a Live Link Face
//! take, and bad data. None of it needs real speech: the figures are checked against the library's.

mod common;

use std::path::{Path, PathBuf};

use common::{emoface, speech, stderr, temp_files};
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

/// Run `emoface` with `args`, which must fail with one error line that contains `says`; the line.
fn refused(args: &[&str], says: &str) -> String {
    let out = emoface(args);
    let err = stderr(&out);
    assert!(!out.status.success(), "{args:?} was taken");
    assert!(
        err.starts_with("error: ") && err.contains(says) && !err.contains("panicked"),
        "{args:?}: {err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
    err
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

    refused(
        &["eval", "--data", path_str(&manifest), "--audio", "a.wav"],
        "--audio is for a Live Link Face take",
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

/// The arguments of `emoface fit-acoustic --data DATA -o OUT`, then `extra`.
fn fit_args<'a>(data: &'a Path, out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "fit-acoustic",
        "--data",
        path_str(data),
        "-o",
        path_str(out),
    ];
    args.extend_from_slice(extra);
    args
}

/// `emoface fit-acoustic` on the synthetic performance data (two sets of one clip each), into `dir`.
fn fit_readout(dir: &Path, extra: &[&str]) -> (PathBuf, std::process::Output) {
    let readout = dir.join("readout.json");
    let manifest = lipsync_fixture("MANIFEST.csv");
    let out = emoface(&fit_args(&manifest, &readout, extra));
    (readout, out)
}

#[test]
fn fit_acoustic_writes_a_readout_that_animate_and_eval_run() {
    let dir = tempfile::tempdir().unwrap();
    let (readout, out) = fit_readout(dir.path(), &["--held-out", "--clean-only"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("fitted on 2 clips"), "{text}");
    // Each set scored by a readout fitted on the other alone; no set here has two speakers.
    for set in ["artist", "tracked"] {
        assert!(
            text.lines().any(|l| l.starts_with("without the set")
                && l.contains(" clean ")
                && l.contains(set)),
            "no held-out line for {set} in\n{text}"
        );
    }
    assert!(!text.contains("without each speaker"), "{text}");
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&readout).unwrap()).unwrap();
    let inputs = file["options"]["layout"]["offsets"]
        .as_array()
        .unwrap()
        .len()
        * 3
        + file["options"]["layout"]["activity_spans"]
            .as_array()
            .unwrap()
            .len()
            * 2;
    assert_eq!(
        file["readouts"]["open"]["weights"]
            .as_array()
            .unwrap()
            .len(),
        inputs
    );
    assert_eq!(file["held_out"].as_array().unwrap().len(), 2, "{file}");
    assert_eq!(file["fitted_on"].as_array().unwrap().len(), 2, "{file}");

    // The readout animates: the same frames as the shipped engine gives, other values.
    let clip = speech("speech_16k.wav");
    let (fitted, shipped) = (
        dir.path().join("fitted.txt"),
        dir.path().join("shipped.txt"),
    );
    for (out_path, model) in [(&fitted, Some(&readout)), (&shipped, None)] {
        let mut args = vec![
            "animate",
            path_str(&clip),
            "-o",
            path_str(out_path),
            "--no-blink",
            "--no-gaze",
        ];
        if let Some(model) = model {
            args.extend(["--model", path_str(model)]);
        }
        let out = emoface(&args);
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let (a, b) = (
        std::fs::read_to_string(&fitted).unwrap(),
        std::fs::read_to_string(&shipped).unwrap(),
    );
    assert_eq!(a.lines().count(), 278);
    assert_eq!(a.lines().count(), b.lines().count());
    assert_ne!(
        a, b,
        "a readout fitted on two synthetic clips is not the shipped one"
    );

    // eval takes it as a model beside the shipped engine.
    let manifest = lipsync_fixture("MANIFEST.csv");
    let out = emoface(&[
        "eval",
        "--data",
        path_str(&manifest),
        "--model",
        "acoustic",
        "--model",
        path_str(&readout),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("readout.json"), "{}", stdout(&out));
}

#[test]
fn fit_acoustic_says_when_there_is_nothing_to_leave_out() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = std::fs::read_to_string(lipsync_fixture("MANIFEST.csv")).unwrap();
    let mut lines = manifest.lines();
    let (header, artist) = (lines.next().unwrap(), lines.next().unwrap());
    let one = dir.path().join("one.csv");
    std::fs::write(&one, format!("{header}\n{artist}\n")).unwrap();
    std::fs::create_dir_all(dir.path().join("artist")).unwrap();
    for ext in ["wav", "csv"] {
        let name = format!("artist/sentence_de.{ext}");
        std::fs::copy(lipsync_fixture(&name), dir.path().join(&name)).unwrap();
    }
    let readout = dir.path().join("r.json");
    let out = emoface(&fit_args(&one, &readout, &["--held-out"]));
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.starts_with("fitted on 1 clip ("), "{text}");
    assert!(text.contains("held out: nothing to leave out"), "{text}");
    assert!(readout.exists());
}

#[test]
fn fit_acoustic_refuses_bad_options_and_data_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = lipsync_fixture("MANIFEST.csv");
    let readout = dir.path().join("readout.json");
    let fit = |data: &Path, out: &Path, extra: &[&str], says: &str| {
        refused(&fit_args(data, out, extra), says);
        assert!(!out.exists(), "{extra:?} left a readout");
    };
    fit(
        &manifest,
        &readout,
        &["--lambda", "-1"],
        "lambda -1 must be above 0",
    );
    fit(
        &manifest,
        &readout,
        &["--noise-db", "20,loud"],
        "--noise-db: \"loud\" is not a number",
    );
    fit(
        &manifest,
        &readout,
        &["--room-s", "5"],
        "reverberation time 5 s must be within 0.05..3",
    );
    fit(
        &manifest,
        &readout,
        &["--copy-weight", "-0.5"],
        "copy weight -0.5 must be 0 or more",
    );
    fit(
        &manifest,
        &dir.path().join("readout.txt"),
        &[],
        "a readout file is JSON",
    );
    // A dataset of the 174 controls is not performance data.
    let dataset = dir.path().join("data");
    std::fs::create_dir_all(dataset.join("WAV")).unwrap();
    fit(&dataset, &readout, &[], "not performance data");
    assert!(
        temp_files(dir.path()).is_empty(),
        "{:?}",
        temp_files(dir.path())
    );
}

#[test]
fn a_bad_readout_file_is_named_and_refused() {
    let dir = tempfile::tempdir().unwrap();
    let clip = speech("speech_16k.wav");
    let out_file = dir.path().join("out.txt");
    let animate = |model: &Path, extra: &[&str], says: &str| {
        let mut args = vec![
            "animate",
            path_str(&clip),
            "-o",
            path_str(&out_file),
            "--model",
            path_str(model),
        ];
        args.extend_from_slice(extra);
        let err = refused(&args, says);
        assert!(err.contains(path_str(model)), "the file is named: {err}");
    };
    let write = |name: &str, text: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path
    };
    let short = write(
        "short.json",
        r#"{"layout": {"offsets": [0], "activity_spans": []}, "readouts": {"open": {"weights": [1, 2], "bias": 0}, "round": {"weights": [1, 2, 3], "bias": 0}}}"#,
    );
    animate(
        &short,
        &[],
        "readout open: 2 weights for a layout of 3 inputs",
    );
    let other = write("notes.json", r#"{"hello": "world"}"#);
    animate(&other, &[], "not a readout file");
    // The neural engine's flags do not apply to a readout.
    let (readout, out) = fit_readout(dir.path(), &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    animate(&readout, &["--exact"], "are for EmoFace checkpoints");
    assert!(!out_file.exists());
}
