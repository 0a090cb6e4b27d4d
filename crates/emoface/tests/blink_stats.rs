//! Blink statistics on data made here: synthetic EAR tracks with known blinks, turned into landmark files
//! by placing the eye points; SVM fixtures with scikit-learn's answers and intervals with numpy's, both
//! written by scripts/make_blink_fixtures.py (synthetic, seeded).

use std::path::{Path, PathBuf};

use emoface::blink_stats::{
    self, Blink, BlinkStatsError, EarWindow, EyeClosure, LandmarkFormat, LandmarkTrack,
    ReadOptions, SvmModel, SvmParams, WINDOW,
};
use emoface::post::PostSettings;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{LogNormal, Normal};
use serde_json::Value;

type Face = [[f64; 2]; 68];

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/blink")
        .join(name)
}

/// Put an eye's six points so that its EAR is exactly `ear`: corners `width` apart, both lid pairs
/// `ear * width` apart.
fn place_eye(eye: &mut [[f64; 2]], x0: f64, y: f64, width: f64, ear: f64) {
    let h = ear * width / 2.0;
    eye[0] = [x0, y];
    eye[1] = [x0 + width / 3.0, y - h];
    eye[2] = [x0 + 2.0 * width / 3.0, y - h];
    eye[3] = [x0 + width, y];
    eye[4] = [x0 + 2.0 * width / 3.0, y + h];
    eye[5] = [x0 + width / 3.0, y + h];
}

/// A face whose eyes have the given EARs, moved by `shift` (the head moves; the EAR must not care).
fn face(ear_right: f64, ear_left: f64, shift: [f64; 2]) -> Face {
    let mut p = [[0.0; 2]; 68];
    for (k, q) in p.iter_mut().enumerate() {
        let a = k as f64 * std::f64::consts::TAU / 68.0;
        *q = [
            200.0 + shift[0] + 90.0 * a.cos(),
            220.0 + shift[1] + 110.0 * a.sin(),
        ];
    }
    place_eye(
        &mut p[36..42],
        140.0 + shift[0],
        180.0 + shift[1],
        40.0,
        ear_right,
    );
    place_eye(
        &mut p[42..48],
        230.0 + shift[0],
        181.0 + shift[1],
        38.0,
        ear_left,
    );
    p
}

/// Mean EAR per frame: ~0.3 open with noise, ~0.1 inside the blinks `(start, len)`.
fn ear_signal(seed: u64, len: usize, blinks: &[(usize, usize)]) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.01).unwrap();
    (0..len)
        .map(|t| {
            let shut = blinks.iter().any(|&(s, l)| (s..s + l).contains(&t));
            (if shut { 0.1 } else { 0.3 }) + rng.sample(noise)
        })
        .collect()
}

/// Faces for an EAR signal (eyes 0.02 apart around the mean, head drifting); `None` in `gaps`.
fn faces(ears: &[f64], gaps: &[usize]) -> Vec<Option<Face>> {
    ears.iter()
        .enumerate()
        .map(|(t, &e)| {
            let shift = [(t as f64 * 0.1).sin() * 5.0, t as f64 * 0.01];
            (!gaps.contains(&t)).then(|| face(e + 0.02, e - 0.02, shift))
        })
        .collect()
}

/// Plain format: 136 numbers a line, dlib order; gaps alternate between a nan row and an empty row.
fn plain_csv(frames: &[Option<Face>]) -> String {
    let mut out = String::from("# synthetic track\n");
    for (t, f) in frames.iter().enumerate() {
        let fields: Vec<String> = match f {
            Some(p) => p.iter().flatten().map(|v| v.to_string()).collect(),
            None if t % 2 == 0 => vec!["nan".into(); 136],
            None => vec![String::new(); 136],
        };
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

/// One OpenFace row: `(frame, confidence, success, face)`.
type OpenFaceRow = (u64, f64, u8, Option<Face>);

/// OpenFace 2.x layout: a header with spaces after the commas, other columns around the landmarks.
fn openface_csv(rows: &[OpenFaceRow]) -> String {
    let mut header: Vec<String> = [
        "frame",
        "face_id",
        "timestamp",
        "confidence",
        "success",
        "gaze_0_x",
        "eye_lmk_x_0",
        "eye_lmk_y_0",
    ]
    .map(String::from)
    .to_vec();
    header.extend((0..68).map(|k| format!("x_{k}")));
    header.extend((0..68).map(|k| format!("y_{k}")));
    header.extend(["X_0", "p_scale", "AU45_r"].map(String::from));
    let mut out = header.join(", ") + "\n";
    for &(frame, confidence, success, ref f) in rows {
        let p = f.unwrap_or([[0.0; 2]; 68]);
        let mut fields = vec![
            frame.to_string(),
            "0".into(),
            format!("{:.3}", (frame - 1) as f64 / 30.0),
            confidence.to_string(),
            success.to_string(),
            "0.1".into(),
            "1.5".into(),
            "2.5".into(),
        ];
        fields.extend(p.iter().map(|q| q[0].to_string()));
        fields.extend(p.iter().map(|q| q[1].to_string()));
        fields.extend(["5.0", "1.2", "0.0"].map(String::from));
        out.push_str(&fields.join(", "));
        out.push('\n');
    }
    out
}

fn parse(text: &str, format: LandmarkFormat) -> Result<LandmarkTrack, BlinkStatsError> {
    let options = ReadOptions {
        format,
        ..ReadOptions::default()
    };
    blink_stats::parse_landmarks(text, Path::new("track.csv"), &options)
}

/// Equal but for JSON's decimal round trip.
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-15 * a.abs().max(b.abs())
}

fn blink_starts(blinks: &[Blink]) -> Vec<(usize, usize)> {
    blinks.iter().map(|b| (b.start, b.len)).collect()
}

const LEN: usize = 300;
const BLINKS: [(usize, usize); 6] = [(20, 4), (60, 5), (110, 6), (170, 7), (230, 8), (280, 4)];
/// Frames without a face, between the blinks at 110 and 170.
const GAPS: [usize; 4] = [140, 141, 142, 143];

#[test]
fn ear_of_a_constructed_eye_is_exact() {
    let mut eye = [[0.0; 2]; 6];
    for ear in [0.05, 0.1, 0.3, 0.45] {
        place_eye(&mut eye, 10.0, 20.0, 33.0, ear);
        let got = blink_stats::eye_aspect_ratio(&eye).unwrap();
        assert!((got - ear).abs() < 1e-12, "{got} vs {ear}");
    }
    let f = blink_stats::frame_ear(&face(0.32, 0.28, [3.0, -2.0])).unwrap();
    assert!((f.right - 0.32).abs() < 1e-12 && (f.left - 0.28).abs() < 1e-12);
    assert!((f.mean - 0.3).abs() < 1e-12);
}

#[test]
fn an_eye_of_zero_width_has_no_ear() {
    assert_eq!(blink_stats::eye_aspect_ratio(&[[5.0, 5.0]; 6]), None);
    assert_eq!(blink_stats::frame_ear(&[[0.0; 2]; 68]), None);
}

#[test]
fn plain_track_gives_the_ears_and_blinks_it_was_made_from() {
    let ears = ear_signal(1, LEN, &BLINKS);
    let text = plain_csv(&faces(&ears, &GAPS));
    let track = parse(&text, LandmarkFormat::Auto).unwrap();
    assert_eq!(track.frames.len(), LEN);
    assert_eq!(track.face_frames(), LEN - GAPS.len());
    assert_eq!(track.timestamps, None);
    for (t, e) in blink_stats::ear_track(&track).iter().enumerate() {
        match e {
            Some(e) => assert!((e.mean - ears[t]).abs() < 1e-9, "frame {t}"),
            None => assert!(GAPS.contains(&t), "frame {t} lost its face"),
        }
    }

    let found = blink_stats::detect_blinks(
        &track,
        &EyeClosure::Threshold(0.2),
        blink_stats::DEFAULT_MIN_CLOSED,
    )
    .unwrap();
    assert_eq!(blink_starts(&found.blinks), BLINKS);
    // 110 -> 170 spans the gap, so it is not measured.
    assert_eq!(found.intervals, vec![40, 50, 60, 50]);
    assert_eq!(found.classified_frames(), LEN - GAPS.len());

    // Whitespace-separated rows read the same (a gap must then be a row of nan: empty fields would
    // make a blank line).
    let spaced: Vec<String> = text
        .lines()
        .map(|l| match l.chars().all(|c| c == ',') {
            true => vec!["nan"; 136].join(" "),
            false => l.replace(',', " "),
        })
        .collect();
    let spaced = parse(&spaced.join("\n"), LandmarkFormat::Plain).unwrap();
    assert_eq!(spaced.frames.len(), LEN);
    assert_eq!(spaced.face_frames(), LEN - GAPS.len());
}

#[test]
fn openface_track_honours_success_confidence_and_skipped_frames() {
    let ears = ear_signal(2, LEN, &BLINKS);
    let frames = faces(&ears, &[]);
    let mut rows = Vec::new();
    for (t, f) in frames.iter().enumerate() {
        let frame = t as u64 + 1; // OpenFace counts from 1
        match t {
            140 => continue,                          // a frame the file skips
            141 => rows.push((frame, 0.98, 0, None)), // tracker failed: zeros, success 0
            142 => rows.push((frame, 0.3, 1, *f)),    // low confidence
            143 => rows.push((frame, 0.97, 1, Some([[f64::NAN; 2]; 68]))),
            _ => rows.push((frame, 0.98, 1, *f)),
        }
    }
    let track = parse(&openface_csv(&rows), LandmarkFormat::Auto).unwrap();
    assert_eq!(track.first_frame, 1);
    assert_eq!(track.frames.len(), LEN);
    assert_eq!(track.face_frames(), LEN - 4);
    for t in GAPS {
        assert_eq!(track.frames[t], None, "frame index {t}");
    }
    let fps = track.fps_from_timestamps().unwrap();
    assert!((fps - 30.0).abs() < 0.01, "{fps}");

    let found = blink_stats::detect_blinks(&track, &EyeClosure::Threshold(0.2), 3).unwrap();
    assert_eq!(blink_starts(&found.blinks), BLINKS);
    assert_eq!(found.intervals, vec![40, 50, 60, 50]);

    // A lower confidence cut keeps the 0.3 row.
    let options = ReadOptions {
        format: LandmarkFormat::OpenFace,
        min_confidence: 0.2,
    };
    let lenient =
        blink_stats::parse_landmarks(&openface_csv(&rows), Path::new("of.csv"), &options).unwrap();
    assert_eq!(lenient.face_frames(), LEN - 3);

    let table = found.to_csv(&track, None);
    let mut lines = table.lines();
    assert_eq!(
        lines.next(),
        Some("frame,time_s,ear_right,ear_left,ear,score,closed,blink")
    );
    let row_21: Vec<&str> = lines.nth(20).unwrap().split(',').collect();
    assert_eq!(row_21[0], "21"); // frame index 20, first closed frame of blink 1
    assert_eq!(row_21[1], "0.6670");
    assert_eq!(row_21[6], "1");
    assert_eq!(row_21[7], "1");
    let gap_row: Vec<&str> = table.lines().nth(141).unwrap().split(',').collect();
    assert_eq!(gap_row[0], "141");
    assert!(gap_row[2..].iter().all(|f| f.is_empty()), "{gap_row:?}");
}

#[test]
fn openface_keeps_the_most_confident_of_several_faces() {
    let a = face(0.3, 0.3, [0.0, 0.0]);
    let b = face(0.2, 0.2, [50.0, 0.0]);
    let rows = [
        (1, 0.9, 1, Some(a)),
        (1, 0.95, 1, Some(b)),
        (2, 0.99, 1, Some(a)),
        (2, 0.9, 1, Some(b)),
        (3, 0.99, 0, Some(a)),
        (3, 0.85, 1, Some(b)),
    ];
    let track = parse(&openface_csv(&rows), LandmarkFormat::OpenFace).unwrap();
    assert_eq!(
        track.frames,
        vec![Some(Box::new(b)), Some(Box::new(a)), Some(Box::new(b))]
    );

    // A byte-order mark, as spreadsheet programs write, does not hide the first column.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bom.csv");
    std::fs::write(&path, format!("\u{feff}{}", openface_csv(&rows[2..]))).unwrap();
    let track = blink_stats::read_landmarks(&path, &ReadOptions::default()).unwrap();
    assert_eq!((track.first_frame, track.frames.len()), (2, 2));
}

fn windows_of(ears: &[f64], blinks: &[(usize, usize)]) -> (Vec<EarWindow>, Vec<EarWindow>) {
    let (mut open, mut closed) = (Vec::new(), Vec::new());
    for t in 3..ears.len() - 3 {
        let w: EarWindow = ears[t - 3..=t + 3].try_into().unwrap();
        if blinks.iter().any(|&(s, l)| (s..s + l).contains(&t)) {
            closed.push(w);
        } else {
            open.push(w);
        }
    }
    (open, closed)
}

#[test]
fn svm_matches_scikit_learn_on_the_fixtures() {
    let expected: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("svm_expected.json")).unwrap())
            .unwrap();
    for case in expected["cases"].as_array().unwrap() {
        let open = blink_stats::read_windows(&fixture(case["open"].as_str().unwrap())).unwrap();
        let closed = blink_stats::read_windows(&fixture(case["closed"].as_str().unwrap())).unwrap();
        let params = SvmParams {
            c: case["c"].as_f64().unwrap(),
            shrinking: case["shrinking"].as_bool().unwrap(),
            ..SvmParams::default()
        };
        let label = format!(
            "{} C={} shrinking={}",
            case["name"], params.c, params.shrinking
        );
        let (model, report) = blink_stats::train(&open, &closed, &params).unwrap();
        assert!(report.converged, "{label}");
        assert_eq!(
            report.iterations as u64,
            case["n_iter"].as_u64().unwrap(),
            "{label}"
        );
        let n_support: Vec<usize> = case["n_support"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(report.support_vectors.to_vec(), n_support, "{label}");
        for (k, want) in case["coef"].as_array().unwrap().iter().enumerate() {
            let (got, want) = (model.coef[k], want.as_f64().unwrap());
            // Same path as libsvm: only summation order differs.
            assert!(
                (got - want).abs() < 1e-9,
                "{label}: coef[{k}] {got} vs {want}"
            );
        }
        let want = case["intercept"].as_f64().unwrap();
        assert!((model.intercept - want).abs() < 1e-9, "{label}: intercept");
        assert_eq!(
            model.training_accuracy,
            case["accuracy"].as_f64().unwrap(),
            "{label}"
        );
    }
}

#[test]
fn svm_finds_the_known_blinks_of_a_new_track() {
    let train_ears = ear_signal(3, LEN, &BLINKS);
    let (open, closed) = windows_of(&train_ears, &BLINKS);
    let (model, _) = blink_stats::train(&open, &closed, &SvmParams::default()).unwrap();
    assert_eq!(model.training_accuracy, 1.0);

    let blinks = [(10, 5), (45, 8), (90, 4), (150, 6), (200, 7), (260, 5)];
    let ears = ear_signal(4, LEN, &blinks);
    let track = parse(&plain_csv(&faces(&ears, &GAPS)), LandmarkFormat::Plain).unwrap();
    let found = blink_stats::detect_blinks(&track, &EyeClosure::Svm(model.svm()), 3).unwrap();
    assert_eq!(blink_starts(&found.blinks), blinks);
    // The window needs three frames on each side: the ends and the frames near the gap are unknown.
    assert_eq!(found.closed[..3], [None; 3]);
    assert_eq!(found.closed[LEN - 3..], [None; 3]);
    assert!(found.closed[137..147].iter().all(Option::is_none));
    assert!(found.closed[136].is_some() && found.closed[147].is_some());
    // 90 -> 150 spans the gap.
    assert_eq!(found.intervals, vec![35, 45, 50, 60]);
}

#[test]
fn svm_model_files_round_trip_and_bad_ones_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let open = vec![[0.3; WINDOW], [0.31; WINDOW], [0.29; WINDOW]];
    let closed = vec![[0.1; WINDOW], [0.12; WINDOW]];
    let (model, _) = blink_stats::train(&open, &closed, &SvmParams::default()).unwrap();
    let path = dir.path().join("model.json");
    model.save(&path).unwrap();
    let loaded = SvmModel::load(&path).unwrap();
    for (a, b) in loaded.coef.iter().zip(&model.coef) {
        assert!(close(*a, *b));
    }
    assert!(close(loaded.intercept, model.intercept));
    assert_eq!(
        (loaded.open_windows, loaded.closed_windows, loaded.c),
        (3, 2, 0.8)
    );

    let good = std::fs::read_to_string(&path).unwrap();
    let cases = [
        (
            "{\n  \"kind\": \"emoface-blink-svm\",\n  oops\n}",
            "line 3, column",
        ),
        (
            &good.replace("emoface-blink-svm", "something-else"),
            "kind is 'something-else'",
        ),
        (
            &good.replace("\"window\": 7", "\"window\": 5"),
            "window is 5",
        ),
        (
            &good.replace("\"c\": 0.8", "\"c\": 0.8, \"extra\": 1"),
            "unknown field",
        ),
        ("", "line 1"),
    ];
    for (text, needle) in cases {
        let bad = dir.path().join("bad.json");
        std::fs::write(&bad, text).unwrap();
        let err = SvmModel::load(&bad).unwrap_err().to_string();
        assert!(err.contains("bad.json") && err.contains(needle), "{err}");
    }
    // A coefficient list of the wrong length.
    let v: Value = serde_json::from_str(&good).unwrap();
    let mut short = v.clone();
    short["coef"] = serde_json::json!([1.0, 2.0]);
    let bad = dir.path().join("short.json");
    std::fs::write(&bad, short.to_string()).unwrap();
    let err = SvmModel::load(&bad).unwrap_err().to_string();
    assert!(
        err.contains("short.json") && err.contains("length"),
        "{err}"
    );
}

#[test]
fn blinks_need_enough_closed_frames_and_stop_at_gaps() {
    let c = |s: &str| -> Vec<Option<bool>> {
        s.chars()
            .map(|ch| match ch {
                'x' => Some(true),
                '.' => Some(false),
                _ => None,
            })
            .collect()
    };
    // Runs of 2 are not blinks; a gap splits a run; a run at the end counts.
    let closed = c("..xx..xxx...xx?x...xxxx");
    let blinks = blink_stats::blink_runs(&closed, 3);
    assert_eq!(blink_starts(&blinks), vec![(6, 3), (19, 4)]);
    assert_eq!(blink_stats::blink_runs(&closed, 2).len(), 4);
    assert_eq!(
        blink_stats::intervals_between(&blinks, &closed),
        Vec::<usize>::new()
    );

    // A blink on the first frame has an unknown onset; a gap between two blinks hides others.
    let closed = c("xxx...xxx....xxx..?..xxx...xxx");
    let blinks = blink_stats::blink_runs(&closed, 3);
    assert_eq!(blinks.len(), 5);
    assert_eq!(blink_stats::intervals_between(&blinks, &closed), vec![7, 6]);
}

#[test]
fn fit_matches_numpy_on_the_fixture_intervals() {
    let expected: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("intervals_expected.json")).unwrap())
            .unwrap();
    let intervals = blink_stats::read_intervals(&fixture("intervals_lognormal.txt")).unwrap();
    let rates =
        blink_stats::rates_per_minute(&intervals, expected["fps"].as_f64().unwrap()).unwrap();
    let fit = blink_stats::fit_log_normal(&rates, expected["max_rate"].as_f64().unwrap()).unwrap();
    assert!((fit.mu - expected["mu"].as_f64().unwrap()).abs() < 1e-12);
    assert!((fit.sigma - expected["sigma"].as_f64().unwrap()).abs() < 1e-12);
    assert_eq!(fit.rates.len() as u64, expected["used"].as_u64().unwrap());
    assert_eq!(fit.dropped as u64, expected["dropped"].as_u64().unwrap());
}

#[test]
fn fit_recovers_a_seeded_log_normal() {
    let (mu, sigma, fps): (f64, f64, f64) = (3.0, 0.4, 60.0);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let dist = LogNormal::new(mu, sigma).unwrap();
    // Intervals in frames at 60 fps, as a detector would measure them (whole frames).
    let intervals: Vec<f64> = (0..4000)
        .map(|_| (60.0 * fps / rng.sample(dist)).round())
        .collect();
    let rates = blink_stats::rates_per_minute(&intervals, fps).unwrap();
    let fit = blink_stats::fit_log_normal(&rates, 100.0).unwrap();
    // Few of LogNormal(3, 0.4) lie above 100 (0.1%); standard errors are 0.006 and 0.005.
    assert!((fit.mu - mu).abs() < 0.03, "{}", fit.mu);
    assert!((fit.sigma - sigma).abs() < 0.03, "{}", fit.sigma);
    assert!(fit.dropped < 20);
}

#[test]
fn rates_at_the_cap_are_kept_and_above_it_dropped() {
    // 18 frames at 30 fps is exactly 100 per minute.
    let rates = blink_stats::rates_per_minute(&[18.0, 17.0, 36.0, 60.0], 30.0).unwrap();
    assert_eq!(rates, vec![100.0, 1800.0 / 17.0, 50.0, 30.0]);
    let fit = blink_stats::fit_log_normal(&rates, 100.0).unwrap();
    assert_eq!(fit.rates, vec![100.0, 50.0, 30.0]);
    assert_eq!(fit.dropped, 1);
    let logs = [100f64.ln(), 50f64.ln(), 30f64.ln()];
    let mean = logs.iter().sum::<f64>() / 3.0;
    let sd = (logs.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / 3.0).sqrt();
    assert!((fit.mu - mean).abs() < 1e-12 && (fit.sigma - sd).abs() < 1e-12);
}

#[test]
fn the_settings_file_is_what_post_processing_reads() {
    let rates = blink_stats::rates_per_minute(&[18.0, 36.0, 60.0, 45.0], 30.0).unwrap();
    let fit = blink_stats::fit_log_normal(&rates, 100.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("blink.json");
    blink_stats::write_post_settings(&path, &fit).unwrap();

    // Exactly {"blink": {"mu": ..., "sigma": ...}}.
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let top: Vec<&String> = v.as_object().unwrap().keys().collect();
    assert_eq!(top, ["blink"]);
    let blink: Vec<&String> = v["blink"].as_object().unwrap().keys().collect();
    assert_eq!(blink, ["mu", "sigma"]);

    let settings = PostSettings::from_json_file(&path).unwrap();
    let blink = settings.blink.clone().unwrap();
    assert!(close(blink.mu, fit.mu) && close(blink.sigma, fit.sigma));
    let defaults = PostSettings::default();
    assert_eq!(blink.min_rate, defaults.blink.as_ref().unwrap().min_rate);
    assert_eq!(
        (settings.smooth, settings.gaze),
        (defaults.smooth, defaults.gaze)
    );

    // Only the temporary-file dance's result is left.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec!["blink.json"]);

    // A different rate cap becomes the settings' clamp.
    let fit = blink_stats::fit_log_normal(&rates, 120.0).unwrap();
    let v: Value = serde_json::from_str(&blink_stats::post_settings_json(&fit).unwrap()).unwrap();
    assert_eq!(v["blink"]["max_rate"], 120.0);
}

#[test]
fn the_histogram_is_a_png_of_the_figure() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let dist = LogNormal::new(3.4, 0.5).unwrap();
    let rates: Vec<f64> = (0..400).map(|_| rng.sample(dist)).collect();
    let fit = blink_stats::fit_log_normal(&rates, 100.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hist.png");
    blink_stats::write_rate_histogram(&path, &fit).unwrap();

    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    assert_eq!((info.width, info.height), (900, 560));
    let pixels = &pixels[..info.buffer_size()];
    // Bars (steel blue) and the curve (red) are drawn.
    let has = |pred: &dyn Fn(&[u8]) -> bool| pixels.chunks(3).any(pred);
    assert!(has(&|p| p[2] > 150 && p[0] < 140 && p[1] < 180));
    assert!(has(&|p| p[0] > 180 && p[1] < 60 && p[2] < 60));
    // Text is drawn in black-ish pixels (title, labels).
    assert!(
        pixels
            .chunks(3)
            .filter(|p| p.iter().all(|&v| v < 60))
            .count()
            > 500
    );

    // A huge rate cap gets wider bins, not billions of them.
    let wide = blink_stats::fit_log_normal(&rates, 1e12).unwrap();
    assert!(
        blink_stats::rate_histogram_png(&wide)
            .unwrap()
            .starts_with(b"\x89PNG")
    );
}

/// The error of `f` on a file holding `text`, with its path checked.
fn error_on(text: &str, f: impl Fn(&Path) -> Result<(), BlinkStatsError>) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("input.txt");
    std::fs::write(&path, text).unwrap();
    let err = f(&path).unwrap_err().to_string();
    assert!(
        err.contains("input.txt"),
        "error does not name the file: {err}"
    );
    err
}

fn landmark_error(text: &str, format: LandmarkFormat) -> String {
    error_on(text, |p| {
        let options = ReadOptions {
            format,
            ..ReadOptions::default()
        };
        blink_stats::read_landmarks(p, &options).map(|_| ())
    })
}

#[test]
fn malformed_landmark_files_name_file_line_and_column() {
    let row = |v: &str, n: usize| vec![v; n].join(",");
    let plain = LandmarkFormat::Auto;
    let cases: Vec<(String, LandmarkFormat, Vec<&str>)> = vec![
        (String::new(), plain, vec!["empty file"]),
        ("\n\n# only a comment\n".into(), plain, vec!["empty file"]),
        (
            format!("{}\n{}\n", row("1", 136), row("1", 135)),
            plain,
            vec!["line 2", "expected 136 values", "found 135"],
        ),
        (
            format!("{}\n1,2,3,4,abc,{}\n", row("1", 136), row("1", 131)),
            plain,
            vec!["line 2, column 5", "x2", "'abc'"],
        ),
        (
            format!(
                "{}\n",
                (0..136)
                    .map(|k| format!("v{k}"))
                    .collect::<Vec<_>>()
                    .join(",")
            ),
            plain,
            vec!["line 1, column 1", "no header"],
        ),
        (
            format!("1,,{}\n", row("1", 134)),
            plain,
            vec!["line 1, column 2", "empty field"],
        ),
        (
            "frame, x_0, y_0\n1, 2, 3\n".into(),
            plain,
            vec!["line 1", "x_1", "more"],
        ),
        (
            "frame, success\n".into(),
            LandmarkFormat::OpenFace,
            vec!["line 1", "x_0"],
        ),
        // OpenFace 2.2 run with -aus only: recognised as OpenFace by its columns, and the error
        // names the missing landmark columns rather than a count of values.
        (
            format!(
                "frame, face_id, timestamp, confidence, success, {}\n1, 0, 0.0, 0.98, 1, {}\n",
                ["AU01_r", "AU02_r", "AU04_r", "AU45_c"].join(", "),
                row("0.5", 4)
            ),
            plain,
            vec![
                "line 1",
                "x_0..x_67",
                "y_0..y_67",
                "4 action-unit columns",
                "-2Dfp",
            ],
        ),
    ];
    for (text, format, needles) in cases {
        let err = landmark_error(&text, format);
        for n in needles {
            assert!(err.contains(n), "'{n}' not in: {err}");
        }
    }

    // OpenFace: a short row, a non-number in a landmark column, frames going back, a header alone.
    let f = face(0.3, 0.3, [0.0, 0.0]);
    let good = openface_csv(&[(1, 0.9, 1, Some(f)), (2, 0.9, 1, Some(f))]);
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    let err = landmark_error(&format!("{}\n{}\n1, 2\n", lines[0], lines[1]), plain);
    assert!(err.contains("line 3") && err.contains("fields"), "{err}");

    let mut fields: Vec<String> = lines[2].split(", ").map(String::from).collect();
    let y3 = 8 + 68 + 3; // after 8 leading columns and x_0..x_67
    fields[y3] = "oops".into();
    lines[2] = fields.join(", ");
    let err = landmark_error(&lines.join("\n"), plain);
    assert!(
        err.contains(&format!("line 3, column {}", y3 + 1)) && err.contains("y_3"),
        "{err}"
    );

    let back = openface_csv(&[(5, 0.9, 1, Some(f)), (4, 0.9, 1, Some(f))]);
    let err = landmark_error(&back, plain);
    assert!(
        err.contains("line 3") && err.contains("must increase"),
        "{err}"
    );

    // A jump that would need gigabytes of gaps (5 million frames of 1 KB each) is refused.
    let far = openface_csv(&[(1, 0.9, 1, Some(f)), (5_000_001, 0.9, 1, Some(f))]);
    let err = landmark_error(&far, plain);
    assert!(
        err.contains("line 3") && err.contains("longer than 4000000 frames"),
        "{err}"
    );

    let header_only = good.lines().next().unwrap().to_string();
    let err = landmark_error(&header_only, plain);
    assert!(err.contains("no frames"), "{err}");

    let fractional = good.replacen("\n1, 0,", "\n1.5, 0,", 1);
    let err = landmark_error(&fractional, plain);
    assert!(
        err.contains("line 2, column 1") && err.contains("whole frame number"),
        "{err}"
    );

    let missing =
        blink_stats::read_landmarks(Path::new("/nonexistent/x.csv"), &ReadOptions::default())
            .unwrap_err()
            .to_string();
    assert!(missing.contains("/nonexistent/x.csv"), "{missing}");
}

#[test]
fn malformed_window_and_interval_files_name_file_line_and_column() {
    let windows = |text: &str| error_on(text, |p| blink_stats::read_windows(p).map(|_| ()));
    let w = "[0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]";
    for (text, needles) in [
        ("", vec!["empty file"]),
        (
            "[0.3, 0.3]",
            vec!["line 1", "expected 7 EAR values", "found 2"],
        ),
        (
            &format!("{w}\n[0.3, 0.3, x, 0.3, 0.3, 0.3, 0.3]") as &str,
            vec!["line 2, column 3", "'x'"],
        ),
        (
            "[0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3",
            vec!["line 1", "brackets"],
        ),
        (
            "[0.3, 0.3, 0.3, nan, 0.3, 0.3, 0.3]",
            vec!["line 1, column 4", "finite"],
        ),
    ] {
        let err = windows(text);
        for n in needles {
            assert!(err.contains(n), "'{n}' not in: {err}");
        }
    }

    let intervals = |text: &str| error_on(text, |p| blink_stats::read_intervals(p).map(|_| ()));
    for (text, needles) in [
        ("", vec!["empty file"]),
        ("# nothing\n\n", vec!["empty file"]),
        ("12\n3x\n", vec!["line 2, column 1", "'3x'"]),
        ("12\n0\n", vec!["line 2, column 1", "positive"]),
        ("12, 14, -3\n", vec!["line 1, column 3", "positive"]),
    ] {
        let err = intervals(text);
        for n in needles {
            assert!(err.contains(n), "'{n}' not in: {err}");
        }
    }
}

#[test]
fn bad_arguments_are_errors_not_panics() {
    let w = [[0.3; WINDOW]];
    for (open, closed, c) in [
        (&w[..0], &w[..], 0.8),
        (&w[..], &w[..0], 0.8),
        (&w[..], &w[..], 0.0),
    ] {
        let params = SvmParams {
            c,
            ..SvmParams::default()
        };
        assert!(blink_stats::train(open, closed, &params).is_err());
    }
    let track = parse(&plain_csv(&faces(&[0.3; 10], &[])), LandmarkFormat::Plain).unwrap();
    assert!(blink_stats::detect_blinks(&track, &EyeClosure::Threshold(-1.0), 3).is_err());
    assert!(blink_stats::detect_blinks(&track, &EyeClosure::Threshold(0.2), 0).is_err());
    assert!(blink_stats::rates_per_minute(&[10.0], 0.0).is_err());
    assert!(blink_stats::rates_per_minute(&[0.0], 30.0).is_err());
    assert!(blink_stats::fit_log_normal(&[30.0], 100.0).is_err());
    assert!(blink_stats::fit_log_normal(&[300.0, 400.0, 30.0], 100.0).is_err());
    assert!(blink_stats::fit_log_normal(&[30.0, 30.0], 100.0).is_err());
    // A rate cap below the post-processing's minimum rate cannot become settings.
    let fit = blink_stats::fit_log_normal(&[5.0, 8.0], 10.0).unwrap();
    assert!(blink_stats::post_settings(&fit).is_err());
    // Writing into a missing folder fails cleanly, leaving nothing behind.
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("missing/blink.json");
    let fit = blink_stats::fit_log_normal(&[30.0, 40.0], 100.0).unwrap();
    assert!(blink_stats::write_post_settings(&target, &fit).is_err());
    assert!(!target.exists());
}
