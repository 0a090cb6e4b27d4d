//! Datasets: the reference layout, manifests, every problem `check` must find, the per-emotion
//! summary. Clips are synthetic, with lengths chosen so that the frame counts are known by hand:
//! `T = floor(samples / 16000 * 60)`, e.g. 16000 samples -> 60 frames.

mod common;

use std::path::Path;

use common::{add_clip, layout, write_controls, write_wav};
use emoface::Emotion;
use emoface_train::{Dataset, Error, SourceKind};

fn zero(_: usize, _: usize) -> f32 {
    0.0
}

#[test]
fn a_clean_layout_is_summarised_per_emotion() {
    let (dir, _, _) = layout();
    let root = dir.path();
    // 1 s -> 60 frames, labels exact.
    add_clip(root, "ang_001", 16_000, 60, zero);
    // 1.5 s -> 90 frames; one label row too many is allowed and cut.
    add_clip(root, "ang_002", 24_000, 91, zero);
    // 0.5 s -> 30 frames; one row too few is allowed and leaves 29 labelled frames.
    add_clip(root, "hap_001", 8_000, 29, zero);
    // Upper-case prefixes name the emotion too.
    add_clip(root, "SUR_001", 16_000, 60, zero);
    // 267 samples: the shortest clip, exactly one frame (267 * 60 / 16000 = 1.001).
    add_clip(root, "neu_001", 267, 1, zero);

    let dataset = Dataset::open(root).expect("opens");
    assert_eq!(dataset.kind, SourceKind::Layout);
    assert!(dataset.problems.is_empty(), "{:?}", dataset.problems);
    let names: Vec<&str> = dataset.clips.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        ["SUR_001", "ang_001", "ang_002", "hap_001", "neu_001"]
    );
    assert_eq!(dataset.clips[0].emotion, Emotion::Surprise);

    let report = dataset.check();
    assert!(report.is_ok(), "{:?}", report.problems);
    assert_eq!(report.clips_listed, 5);
    let by = |e: Emotion| report.per_emotion[e.id()];
    assert_eq!(report.per_emotion.len(), 7);
    assert_eq!(by(Emotion::Angry).clips, 2);
    assert_eq!(by(Emotion::Angry).frames, 60 + 90);
    assert!((by(Emotion::Angry).duration_s - 2.5).abs() < 1e-12);
    assert_eq!(by(Emotion::Happy).clips, 1);
    assert_eq!(by(Emotion::Happy).frames, 29);
    assert!((by(Emotion::Happy).duration_s - 0.5).abs() < 1e-12);
    assert_eq!(by(Emotion::Neutral).frames, 1);
    assert!((by(Emotion::Neutral).duration_s - 267.0 / 16_000.0).abs() < 1e-12);
    assert_eq!(by(Emotion::Surprise).frames, 60);
    for e in [Emotion::Disgust, Emotion::Fear, Emotion::Sad] {
        assert_eq!(by(e).clips, 0);
        assert_eq!(by(e).frames, 0);
        assert_eq!(by(e).duration_s, 0.0);
    }
    assert_eq!(report.total.clips, 5);
    assert_eq!(report.total.frames, 60 + 90 + 29 + 1 + 60);
    assert!((report.total.duration_s - (2.5 + 0.5 + 1.0 + 267.0 / 16_000.0)).abs() < 1e-12);
}

#[test]
fn loading_cuts_labels_to_the_frame_count_and_keeps_the_values() {
    let (dir, _, _) = layout();
    let root = dir.path();
    add_clip(root, "sad_001", 16_000, 61, |r, c| {
        (r as f32) * 0.01 - (c as f32) * 0.001
    });
    let dataset = Dataset::open(root).expect("opens");
    let clip = dataset.clips[0].load().expect("loads");
    assert_eq!(clip.speech.samples().len(), 16_000);
    assert_eq!(clip.audio_frames(), 60);
    assert_eq!(clip.label_rows, 61);
    assert_eq!(clip.controls.len(), 60);
    let frames = clip.controls.frames();
    assert!((frames[59][0] - 0.59).abs() < 1e-6);
    assert!((frames[10][173] - (0.1 - 0.173)).abs() < 1e-6);
}

#[test]
fn a_44k_clip_is_resampled_and_counted_at_16k() {
    let (dir, wav, ctr) = layout();
    // 44100 samples at 44.1 kHz: 1 s, 60 frames at 16 kHz.
    write_wav(&wav.join("fea_001.wav"), 44_100, 44_100);
    write_controls(&ctr.join("fea_001.txt"), 60, zero);
    let report = Dataset::open(dir.path()).expect("opens").check();
    assert!(report.is_ok(), "{:?}", report.problems);
    let fear = report.per_emotion[Emotion::Fear.id()];
    assert_eq!(fear.frames, 60);
    assert!((fear.duration_s - 1.0).abs() < 1e-3, "{}", fear.duration_s);
}

/// The problem of `kind` about `file`, which must be the only one of its kind for that file.
fn problem<'a>(
    report: &'a emoface_train::CheckReport,
    kind: &str,
    file: &str,
) -> &'a emoface_train::Problem {
    let found: Vec<_> = report
        .problems
        .iter()
        .filter(|p| p.kind == kind && p.file.ends_with(file))
        .collect();
    assert_eq!(found.len(), 1, "{kind} {file}: {:#?}", report.problems);
    assert!(
        found[0].message.contains(file),
        "the message names the file: {}",
        found[0].message
    );
    found[0]
}

#[test]
fn check_finds_every_problem_and_names_the_file() {
    let (dir, wav, ctr) = layout();
    let root = dir.path();
    add_clip(root, "neu_good", 16_000, 60, zero);
    // An audio file without controls, and controls without audio.
    write_wav(&wav.join("hap_lonely.wav"), 16_000, 16_000);
    write_controls(&ctr.join("sad_orphan.txt"), 60, zero);
    // A name that starts with no emotion.
    add_clip(root, "xyz_001", 16_000, 60, zero);
    // Two frames too many, and two too few.
    add_clip(root, "ang_long", 16_000, 62, zero);
    add_clip(root, "ang_short", 16_000, 58, zero);
    // Line 5 has 173 values.
    add_clip(root, "dis_columns", 16_000, 60, zero);
    let path = ctr.join("dis_columns.txt");
    let mut lines: Vec<String> = std::fs::read_to_string(&path)
        .expect("read")
        .lines()
        .map(str::to_string)
        .collect();
    lines[4] = lines[4].rsplit_once(',').expect("has commas").0.to_string();
    std::fs::write(&path, lines.join("\n")).expect("write");
    // Line 3, column 10 is NaN.
    add_clip(root, "fea_nan", 16_000, 60, |r, c| {
        if r == 2 && c == 9 { f32::NAN } else { 0.0 }
    });
    // Audio that is not audio, and the same clip's labels broken too: both are reported.
    std::fs::write(wav.join("sur_noise.wav"), b"this is not a wav file at all").expect("write");
    std::fs::write(ctr.join("sur_noise.txt"), "1,2,3\n").expect("write");
    // Hidden files are not clips.
    std::fs::write(wav.join("._neu_good.wav"), b"resource fork").expect("write");

    let dataset = Dataset::open(root).expect("opens");
    assert_eq!(dataset.problems.len(), 3, "{:#?}", dataset.problems);
    let report = dataset.check();
    assert_eq!(report.problems.len(), 9, "{:#?}", report.problems);
    assert_eq!(report.clips_listed, 9);

    let p = problem(&report, "missing_controls", "hap_lonely.wav");
    assert!(
        p.message.contains("VALID_CTR/hap_lonely.txt"),
        "{}",
        p.message
    );
    let p = problem(&report, "missing_audio", "sad_orphan.txt");
    assert!(p.message.contains("WAV/sad_orphan.wav"), "{}", p.message);
    let p = problem(&report, "unknown_emotion", "xyz_001.wav");
    assert!(p.message.contains("\"xyz\""), "{}", p.message);
    let p = problem(&report, "frame_count", "ang_long.txt");
    assert!(
        p.message.contains("62 frames") && p.message.contains("gives 60"),
        "{}",
        p.message
    );
    let p = problem(&report, "frame_count", "ang_short.txt");
    assert!(p.message.contains("58 frames"), "{}", p.message);
    let p = problem(&report, "controls", "dis_columns.txt");
    assert_eq!(p.line, Some(5));
    assert!(
        p.message.contains("line 5") && p.message.contains("expected 174 values, found 173"),
        "{}",
        p.message
    );
    let p = problem(&report, "controls", "fea_nan.txt");
    assert_eq!(p.line, Some(3));
    assert!(
        p.message.contains("line 3, column 10") && p.message.contains("finite"),
        "{}",
        p.message
    );
    let p = problem(&report, "audio", "sur_noise.wav");
    assert_eq!(p.clip.as_deref(), Some("sur_noise"));
    let p = problem(&report, "controls", "sur_noise.txt");
    assert!(p.message.contains("found 3"), "{}", p.message);

    // Only the good clip is summarised.
    assert_eq!(report.total.clips, 1);
    assert_eq!(report.total.frames, 60);
    assert!(!report.is_ok());

    // The JSON form carries the same facts.
    let json = serde_json::to_value(&report).expect("serialises");
    assert_eq!(json["problems"].as_array().map(Vec::len), Some(9));
    assert_eq!(json["total"]["clips"], 1);
    assert_eq!(json["per_emotion"][4]["emotion"], "neutral");
    assert_eq!(json["per_emotion"][4]["frames"], 60);
    let nan = json["problems"]
        .as_array()
        .and_then(|a| a.iter().find(|p| p["clip"] == "fea_nan"))
        .expect("the NaN problem");
    assert_eq!(nan["kind"], "controls");
    assert_eq!(nan["line"], 3);
}

#[test]
fn a_folder_without_the_layout_or_clips_is_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::create_dir(dir.path().join("WAV")).expect("mkdir");
    let e = Dataset::open(dir.path()).expect_err("no VALID_CTR");
    assert!(matches!(e, Error::NotADataset { .. }), "{e}");
    assert!(e.to_string().contains("VALID_CTR"), "{e}");

    std::fs::create_dir(dir.path().join("VALID_CTR")).expect("mkdir");
    let e = Dataset::open(dir.path()).expect_err("empty");
    assert!(matches!(e, Error::NoClips { .. }), "{e}");

    let e = Dataset::open(&dir.path().join("nowhere")).expect_err("missing");
    assert!(matches!(e, Error::Read { .. }), "{e}");
    assert!(e.to_string().contains("nowhere"), "{e}");

    let txt = dir.path().join("list.txt");
    std::fs::write(&txt, "audio,controls\n").expect("write");
    let e = Dataset::open(&txt).expect_err("not a csv");
    assert!(matches!(e, Error::NotADataset { .. }), "{e}");
}

/// Clips in two folders far from the manifest, and a manifest next to neither.
fn manifest_data(dir: &Path) {
    std::fs::create_dir_all(dir.join("audio")).expect("mkdir");
    std::fs::create_dir_all(dir.join("labels")).expect("mkdir");
    write_wav(&dir.join("audio/take1.wav"), 16_000, 16_000);
    write_controls(&dir.join("labels/take1.txt"), 60, zero);
    write_wav(&dir.join("audio/hap_take2.wav"), 8_000, 16_000);
    write_controls(&dir.join("labels/take2.txt"), 30, zero);
    write_wav(&dir.join("audio/take3.wav"), 24_000, 16_000);
    write_controls(&dir.join("labels/take3.txt"), 90, zero);
}

#[test]
fn a_manifest_lists_clips_anywhere_with_their_emotions() {
    let dir = tempfile::tempdir().expect("tempdir");
    manifest_data(dir.path());
    let abs = dir.path().join("audio/take3.wav");
    let manifest = dir.path().join("lists/train.csv");
    std::fs::create_dir_all(manifest.parent().expect("parent")).expect("mkdir");
    std::fs::write(
        &manifest,
        format!(
            "audio,controls,emotion\n\
             ../audio/take1.wav,../labels/take1.txt,sad\n\
             ../audio/hap_take2.wav,../labels/take2.txt,\n\
             {},../labels/take3.txt,6\n",
            abs.display()
        ),
    )
    .expect("write");
    let dataset = Dataset::open(&manifest).expect("opens");
    assert_eq!(dataset.kind, SourceKind::Manifest);
    assert!(dataset.problems.is_empty(), "{:?}", dataset.problems);
    let emotions: Vec<Emotion> = dataset.clips.iter().map(|c| c.emotion).collect();
    assert_eq!(emotions, [Emotion::Sad, Emotion::Happy, Emotion::Surprise]);
    assert_eq!(dataset.clips[1].name, "hap_take2");
    assert_eq!(dataset.clips[2].line, Some(4));
    let report = dataset.check();
    assert!(report.is_ok(), "{:?}", report.problems);
    assert_eq!(report.total.clips, 3);
    assert_eq!(report.total.frames, 180);
    assert_eq!(report.per_emotion[Emotion::Happy.id()].frames, 30);
}

#[test]
fn a_manifest_reports_every_bad_row_with_its_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    manifest_data(dir.path());
    let manifest = dir.path().join("m.csv");
    std::fs::write(
        &manifest,
        "audio,controls,emotion\n\
         audio/take1.wav,labels/take1.txt,angry\n\
         audio/missing.wav,labels/take1.txt,angry\n\
         audio/take1.wav,labels/missing.txt,angry\n\
         audio/take1.wav,labels/take1.txt,bored\n\
         audio/take3.wav,labels/take3.txt\n\
         audio/take1.wav,,angry\n\
         audio/take1.wav,labels/take1.txt,\n",
    )
    .expect("write");
    let dataset = Dataset::open(&manifest).expect("opens");
    assert_eq!(dataset.clips.len(), 1);
    let lines: Vec<Option<usize>> = dataset.problems.iter().map(|p| p.line).collect();
    assert_eq!(
        lines,
        [Some(3), Some(4), Some(5), Some(6), Some(7), Some(8)]
    );
    for p in &dataset.problems {
        assert_eq!(p.kind, "manifest");
        assert!(
            p.message
                .starts_with(&format!("{}: line ", manifest.display()))
        );
    }
    let messages: Vec<&str> = dataset
        .problems
        .iter()
        .map(|p| p.message.as_str())
        .collect();
    assert!(
        messages[0].contains("missing.wav does not exist"),
        "{}",
        messages[0]
    );
    assert!(
        messages[1].contains("missing.txt does not exist"),
        "{}",
        messages[1]
    );
    assert!(
        messages[2].contains("unknown emotion \"bored\""),
        "{}",
        messages[2]
    );
    assert!(messages[3].contains("fields"), "{}", messages[3]);
    assert!(messages[4].contains("no control file"), "{}", messages[4]);
    assert!(
        messages[5].contains("\"take1\" does not start with"),
        "{}",
        messages[5]
    );
    assert_eq!(dataset.check().problems.len(), 6);
}

#[test]
fn a_manifest_header_must_name_known_columns() {
    let dir = tempfile::tempdir().expect("tempdir");
    let m = dir.path().join("m.csv");
    std::fs::write(&m, "audio,labels\nx.wav,x.txt\n").expect("write");
    let e = Dataset::open(&m).expect_err("unknown column");
    assert!(
        e.to_string().contains("line 1: unknown column \"labels\""),
        "{e}"
    );
    std::fs::write(&m, "audio,emotion\nx.wav,sad\n").expect("write");
    let e = Dataset::open(&m).expect_err("no controls column");
    assert!(e.to_string().contains("line 1"), "{e}");
    std::fs::write(&m, "audio,controls,emotion\n").expect("write");
    let e = Dataset::open(&m).expect_err("no rows");
    assert!(matches!(e, Error::NoClips { .. }), "{e}");
}

#[test]
fn manifest_controls_may_be_csv_or_json_at_60_fps_only() {
    use emoface::animation::Animation;
    use emoface::formats::{Format, write_file};
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    write_wav(&d.join("a.wav"), 16_000, 16_000);
    let frames = vec![[0.25; emoface::CONTROL_COUNT]; 60];
    write_file(
        &Animation::new(60, frames.clone()),
        &d.join("a.json"),
        Format::Json,
    )
    .expect("json");
    write_file(&Animation::new(60, frames), &d.join("a60.csv"), Format::Csv).expect("csv");
    let half = vec![[0.25; emoface::CONTROL_COUNT]; 30];
    write_file(&Animation::new(30, half), &d.join("a30.csv"), Format::Csv).expect("csv");
    let manifest = d.join("m.csv");
    std::fs::write(
        &manifest,
        "audio,controls,emotion\na.wav,a.json,neutral\na.wav,a60.csv,neutral\na.wav,a30.csv,neutral\n",
    )
    .expect("write");
    let report = Dataset::open(&manifest).expect("opens").check();
    assert_eq!(report.total.clips, 2);
    assert_eq!(report.total.frames, 120);
    assert_eq!(report.problems.len(), 1, "{:?}", report.problems);
    let p = problem(&report, "frame_rate", "a30.csv");
    assert!(p.message.contains("30 frames a second"), "{}", p.message);
}
