//! `emoface dataset check` and `emoface eval` end to end: synthetic datasets in a temporary folder
//! (clip lengths chosen so frame counts are known by hand: 16000 samples at 16 kHz = 60 frames), and
//! the committed speech clip with labels made by `emoface animate` itself.

mod common;

use std::path::{Path, PathBuf};

use common::{emoface, speech, stderr};

fn write_wav(path: &Path, samples: usize) {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16_000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).expect("create wav");
    for i in 0..samples {
        // A 220 Hz tone: real signal for the decoder.
        let v = (i as f64 / 16_000.0 * 220.0 * std::f64::consts::TAU).sin() * 16_000.0;
        w.write_sample(v as i16).expect("write sample");
    }
    w.finalize().expect("finish wav");
}

fn write_controls(path: &Path, rows: usize) {
    let line = vec!["0.000000"; emoface::CONTROL_COUNT].join(",");
    std::fs::write(path, format!("{line}\n").repeat(rows)).expect("write controls");
}

/// A dataset folder with WAV/ and VALID_CTR/.
fn layout() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::create_dir(dir.path().join("WAV")).expect("mkdir");
    std::fs::create_dir(dir.path().join("VALID_CTR")).expect("mkdir");
    dir
}

fn add_clip(root: &Path, name: &str, samples: usize, rows: usize) {
    write_wav(&root.join(format!("WAV/{name}.wav")), samples);
    write_controls(&root.join(format!("VALID_CTR/{name}.txt")), rows);
}

fn stdout(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("UTF-8 temporary path")
}

/// The whitespace-separated fields of the table row that starts with `first`.
fn row(text: &str, first: &str) -> Vec<String> {
    text.lines()
        .map(|l| l.split_whitespace().map(str::to_string).collect::<Vec<_>>())
        .find(|f| f.first().map(String::as_str) == Some(first))
        .unwrap_or_else(|| panic!("no row {first:?} in\n{text}"))
}

fn error_line(out: &std::process::Output) -> String {
    let err = stderr(out);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one error line: {err}");
    assert!(lines[0].starts_with("error: "), "{err}");
    lines[0].to_string()
}

#[test]
fn check_summarises_a_clean_dataset_per_emotion() {
    let dir = layout();
    let root = dir.path();
    add_clip(root, "ang_1", 16_000, 60);
    add_clip(root, "ang_2", 24_000, 91); // one row more than 90 frames: allowed, cut
    add_clip(root, "sad_1", 8_000, 30);

    let out = emoface(&["dataset", "check", path_str(root)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert_eq!(row(&text, "angry"), ["angry", "2", "0:00:02.5", "150"]);
    assert_eq!(row(&text, "sad"), ["sad", "1", "0:00:00.5", "30"]);
    assert_eq!(row(&text, "fear"), ["fear", "0", "0:00:00.0", "0"]);
    assert_eq!(row(&text, "total"), ["total", "3", "0:00:03.0", "180"]);

    let out = emoface(&["dataset", "check", path_str(root), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(json["kind"], "layout");
    assert_eq!(json["per_emotion"][0]["emotion"], "angry");
    assert_eq!(json["per_emotion"][0]["clips"], 2);
    assert_eq!(json["per_emotion"][0]["frames"], 150);
    assert_eq!(json["per_emotion"][0]["duration_s"], 2.5);
    assert_eq!(json["total"]["frames"], 180);
    assert_eq!(json["problems"].as_array().map(Vec::len), Some(0));
}

#[test]
fn check_lists_every_problem_and_exits_non_zero() {
    let dir = layout();
    let root = dir.path();
    add_clip(root, "neu_ok", 16_000, 60);
    write_wav(&root.join("WAV/hap_alone.wav"), 16_000);
    write_controls(&root.join("VALID_CTR/sad_alone.txt"), 60);
    add_clip(root, "abc_1", 16_000, 60);
    add_clip(root, "ang_long", 16_000, 63);
    // 173 values on line 2, a NaN on line 4.
    add_clip(root, "dis_cols", 16_000, 60);
    let cols = root.join("VALID_CTR/dis_cols.txt");
    let text = std::fs::read_to_string(&cols).expect("read");
    let mut lines: Vec<&str> = text.lines().collect();
    let short = lines[1].rsplit_once(',').expect("commas").0.to_string();
    lines[1] = &short;
    std::fs::write(&cols, lines.join("\n")).expect("write");
    add_clip(root, "fea_nan", 16_000, 60);
    let nan = root.join("VALID_CTR/fea_nan.txt");
    let text = std::fs::read_to_string(&nan).expect("read");
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[3] = lines[3].replacen("0.000000", "nan", 1);
    std::fs::write(&nan, lines.join("\n")).expect("write");

    let out = emoface(&["dataset", "check", path_str(root)]);
    assert!(!out.status.success());
    let err = error_line(&out);
    assert!(err.contains("6 problem(s)"), "{err}");
    let text = stdout(&out);
    for needle in [
        "hap_alone.wav: no control file",
        "sad_alone.txt: no audio file",
        "abc_1.wav: unknown emotion prefix \"abc\"",
        "ang_long.txt: 63 frames",
        "dis_cols.txt: line 2, column 174: expected 174 values, found 173",
        "fea_nan.txt: line 4, column 1: \"nan\" is not a finite number",
    ] {
        assert!(text.contains(needle), "{needle:?} in\n{text}");
    }
    assert_eq!(row(&text, "total"), ["total", "1", "0:00:01.0", "60"]);

    let out = emoface(&["dataset", "check", path_str(root), "--json"]);
    assert!(!out.status.success());
    error_line(&out);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let kinds: Vec<&str> = json["problems"]
        .as_array()
        .expect("problems")
        .iter()
        .filter_map(|p| p["kind"].as_str())
        .collect();
    let mut sorted = kinds.clone();
    sorted.sort_unstable();
    assert_eq!(
        sorted,
        [
            "controls",
            "controls",
            "frame_count",
            "missing_audio",
            "missing_controls",
            "unknown_emotion"
        ]
    );
}

#[test]
fn check_reads_a_manifest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    write_wav(&d.join("a.wav"), 16_000);
    write_controls(&d.join("a.txt"), 60);
    write_wav(&d.join("sur_b.wav"), 32_000);
    write_controls(&d.join("b.txt"), 120);
    let manifest = d.join("clips.csv");
    std::fs::write(
        &manifest,
        "audio,controls,emotion\na.wav,a.txt,fear\nsur_b.wav,b.txt,\nnope.wav,a.txt,sad\n",
    )
    .expect("write");
    let out = emoface(&["dataset", "check", path_str(&manifest)]);
    assert!(!out.status.success());
    let text = stdout(&out);
    assert!(text.contains("clips.csv: line 4: audio file"), "{text}");
    assert_eq!(row(&text, "fear"), ["fear", "1", "0:00:01.0", "60"]);
    assert_eq!(
        row(&text, "surprise"),
        ["surprise", "1", "0:00:02.0", "120"]
    );

    std::fs::write(&manifest, "audio,ctrl\n").expect("write");
    let out = emoface(&["dataset", "check", path_str(&manifest)]);
    assert!(!out.status.success());
    assert!(error_line(&out).contains("line 1: unknown column \"ctrl\""));
}

fn tiny_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../emoface-neural/tests/fixtures/tiny_a.pth")
}

const RAW: [&str; 3] = ["--no-smooth", "--no-blink", "--no-gaze"];

fn mae(v: &serde_json::Value, region: &str) -> f64 {
    v[region]
        .as_f64()
        .unwrap_or_else(|| panic!("{region} in {v}"))
}

/// Hand-written labels (a pattern of values in 0..1) for the committed clip.
fn hand_label(r: usize, c: usize) -> f64 {
    ((r * 7 + c * 3) % 11) as f64 / 10.0
}

/// The mean absolute difference of `emoface animate ARGS` (raw: no smoothing, blinks or gaze) of
/// the committed clip from [`hand_label`], computed here; and its frame count.
fn raw_distance(dir: &Path, args: &[&str]) -> (f64, usize) {
    let out = dir.join("raw.txt");
    let audio = speech("speech_16k.wav");
    let mut all = vec!["animate", path_str(&audio), "-o", path_str(&out)];
    all.extend_from_slice(args);
    all.extend(RAW);
    let r = emoface(&all);
    assert!(r.status.success(), "{}", stderr(&r));
    let text = std::fs::read_to_string(&out).expect("raw output");
    let (mut sum, mut n, mut frames) = (0f64, 0usize, 0usize);
    for (row, line) in text.lines().enumerate() {
        for (c, v) in line.split(',').enumerate() {
            sum += (v.parse::<f64>().expect("a number") - hand_label(row, c)).abs();
            n += 1;
        }
        frames += 1;
    }
    (sum / n as f64, frames)
}

/// A dataset of the committed clip (278 frames) under each name, labelled by [`hand_label`].
fn hand_labelled(names: &[&str]) -> tempfile::TempDir {
    let dir = layout();
    for name in names {
        std::fs::copy(
            speech("speech_16k.wav"),
            dir.path().join(format!("WAV/{name}.wav")),
        )
        .expect("copy");
        let mut text = String::new();
        for r in 0..278 {
            let row: Vec<String> = (0..174)
                .map(|c| format!("{:.1}", hand_label(r, c)))
                .collect();
            text.push_str(&row.join(","));
            text.push('\n');
        }
        std::fs::write(dir.path().join(format!("VALID_CTR/{name}.txt")), text).expect("labels");
    }
    dir
}

#[test]
fn eval_scores_the_raw_output_of_the_weights_free_engine_against_hand_written_labels() {
    let dir = hand_labelled(&["hap_hand", "sad_hand"]);
    let (happy_want, frames) = raw_distance(dir.path(), &["--emotion", "happy"]);
    let (sad_want, _) = raw_distance(dir.path(), &["--emotion", "sad"]);
    assert_eq!(frames, 278);
    std::fs::remove_file(dir.path().join("raw.txt")).expect("remove");
    let json_path = dir.path().join("eval.json");
    // No --model: the weights-free engine.
    let out = emoface(&[
        "eval",
        "--data",
        path_str(dir.path()),
        "--json",
        path_str(&json_path),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        row(&text, "happy")[1] == "1" && row(&text, "all")[1] == "2",
        "{text}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json_path).expect("written")).expect("JSON");
    let model = &json["models"][0];
    assert_eq!(model["model"], "acoustic");
    let (happy, sad) = (&model["per_emotion"][0], &model["per_emotion"][1]);
    assert_eq!(
        (&happy["emotion"], &sad["emotion"]),
        (&"happy".into(), &"sad".into())
    );
    // animate writes 6 decimals.
    for (got, want) in [(happy, happy_want), (sad, sad_want)] {
        assert!(
            (mae(got, "full") - want).abs() < 1e-6,
            "{got}: by hand {want}"
        );
    }
    assert!(happy_want > 0.1 && (happy_want - sad_want).abs() > 1e-4);
    assert_eq!(model["overall"]["frames"].as_u64(), Some(2 * 278));
    assert_eq!(model["overall"]["frames"], json["frames"]);
    // The overall figure pools both clips (equal lengths here, so it is their mean).
    let all = mae(&model["overall"], "full");
    assert!((all - (happy_want + sad_want) / 2.0).abs() < 1e-6);
}

#[test]
fn eval_runs_the_tiny_neural_model_next_to_the_weights_free_engine() {
    let model = tiny_model();
    let dir = hand_labelled(&["ang_tiny"]);
    let (want, _) = raw_distance(
        dir.path(),
        &["--emotion", "angry", "--model", path_str(&model)],
    );
    let (acoustic_want, _) = raw_distance(dir.path(), &["--emotion", "angry"]);
    std::fs::remove_file(dir.path().join("raw.txt")).expect("remove");
    let out = emoface(&[
        "eval",
        "--model",
        "acoustic",
        "--model",
        path_str(&model),
        "--data",
        path_str(dir.path()),
        "--json",
        "-",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let models = json["models"].as_array().expect("models");
    assert_eq!(models.len(), 2);
    assert_eq!(models[0]["engine"], "acoustic");
    assert_eq!(models[1]["engine"], "neural");
    assert_eq!(models[1]["model"], path_str(&model));
    // Each scores its raw output's distance from the labels, as computed here.
    for (m, want) in [(&models[1], want), (&models[0], acoustic_want)] {
        assert!(
            (mae(&m["overall"], "full") - want).abs() < 1e-6,
            "{m}: by hand {want}"
        );
    }
    assert!((want - acoustic_want).abs() > 1e-3);
    assert_eq!(models[1]["clips"][0]["name"], "ang_tiny");

    // The table shows both, side by side.
    let out = emoface(&[
        "eval",
        "--model",
        "acoustic",
        "--model",
        path_str(&model),
        "--data",
        path_str(dir.path()),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let angry = row(&text, "angry");
    // emotion, clips, then | and three figures per model.
    assert_eq!(angry.len(), 2 + 2 * 4, "{text}");
    assert!(
        text.contains("acoustic") && text.contains("tiny_a.pth"),
        "{text}"
    );
}

#[test]
fn eval_errors_are_one_line() {
    let dir = layout();
    add_clip(dir.path(), "neu_1", 16_000, 60);
    write_wav(&dir.path().join("WAV/neu_2.wav"), 16_000);
    let data = path_str(dir.path());

    let out = emoface(&["eval", "--data", data]);
    assert!(!out.status.success());
    let err = error_line(&out);
    assert!(
        err.contains("neu_2.wav: no control file") && err.contains("emoface dataset check"),
        "{err}"
    );

    let missing = dir.path().join("missing.pth");
    let out = emoface(&["eval", "--data", data, "--model", path_str(&missing)]);
    assert!(!out.status.success());
    assert!(error_line(&out).contains("missing.pth"));

    let out = emoface(&["eval", "--data", path_str(&dir.path().join("nowhere"))]);
    assert!(!out.status.success());
    assert!(error_line(&out).contains("nowhere"));
}
