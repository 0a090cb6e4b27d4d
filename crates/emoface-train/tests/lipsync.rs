//! The lip-sync measure against the dev set's definition, `score.py`, on this project's synthetic
//! performance data (tests/fixtures/lipsync, made by scripts/make_lipsync_fixtures.py, which runs
//! score.py and scipy on them): the figures of fixed prediction files, scipy's band-pass and
//! score.py's envelope; takes against the same curves given as a manifest; bad data.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use emoface::engine::AcousticEngine;
use emoface::exports::arkit::mapping::{NAMES, ROTATION_NAMES};
use emoface::exports::arkit::{LiveLinkFaceTake, TAKE_ORDER};
use emoface::formats;
use emoface_train::Error;
use emoface_train::lipsync::{
    self, ClipFigures, DataKind, EnvelopeError, LipSyncReport, Performance,
};
use serde::Deserialize;

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/lipsync")
        .join(rel)
}

/// A speech clip of the library's fixtures (espeak-ng, made by this project).
fn speech(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface/tests/fixtures/speech")
        .join(name)
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// score.py's JSON: per-clip figures and, per set, their frame-weighted means.
#[derive(Deserialize)]
struct Expected {
    clips: Vec<ClipFigures>,
    sets: BTreeMap<String, ExpectedSet>,
}

#[derive(Deserialize)]
struct ExpectedSet {
    jaw_r: f64,
    rounding_r: f64,
    lag_ms: f64,
    jaw_r_at_lag: f64,
    envelope_r: f64,
}

#[derive(Deserialize)]
struct FilterFixture {
    cases: Vec<FilterCase>,
    envelopes: BTreeMap<String, Envelope>,
}

#[derive(Deserialize)]
struct FilterCase {
    rate: u32,
    sos: Vec<[f64; 6]>,
    x: Vec<f64>,
    y: Vec<f64>,
}

#[derive(Deserialize)]
struct Envelope {
    times: Vec<f64>,
    db: Vec<f64>,
}

fn read_json<T: for<'de> Deserialize<'de>>(rel: &str) -> T {
    serde_json::from_str(&std::fs::read_to_string(fixture(rel)).unwrap()).unwrap()
}

/// The figures of the committed predictions on a performance's clips, as the library computes them.
fn score_predictions(data: &Performance, pred_dir: &Path) -> Vec<ClipFigures> {
    data.clips
        .iter()
        .map(|clip| {
            let pred = formats::read_file(&pred_dir.join(format!("{}.txt", clip.name))).unwrap();
            ClipFigures::new(clip, clip.score(&pred), clip.envelope_r().unwrap())
        })
        .collect()
}

#[test]
fn the_figures_of_fixed_predictions_are_score_pys() {
    let expected: Expected = read_json("expected.json");
    let data = Performance::open_manifest(&fixture("MANIFEST.csv")).unwrap();
    let report = LipSyncReport::new("fixed", score_predictions(&data, &fixture("pred")));
    assert_eq!(report.clips.len(), expected.clips.len());
    for (got, want) in report.clips.iter().zip(&expected.clips) {
        assert_eq!(
            (&got.clip, &got.set, got.frames, got.lag_ms),
            (&want.clip, &want.set, want.frames, want.lag_ms)
        );
        for (name, g, w) in [
            ("jaw r", got.jaw_r, want.jaw_r),
            ("rounding r", got.rounding_r, want.rounding_r),
            ("r at lag", got.jaw_r_at_lag, want.jaw_r_at_lag),
            (
                "envelope r",
                got.envelope_r.unwrap(),
                want.envelope_r.unwrap(),
            ),
        ] {
            assert!(
                close(g, w, 1e-6),
                "{}: {name} {g} vs score.py {w}",
                got.clip
            );
        }
    }
    // The fixture's predictions cover what the figures can do: a prediction too early and one too
    // late, and a rounding signal that does not move (r 0).
    let lags: Vec<i32> = report.clips.iter().map(|c| c.lag_ms).collect();
    assert!(lags[0] > 0 && lags[1] < 0, "{lags:?}");
    assert_eq!(report.clips[1].rounding_r, 0.0);

    assert_eq!(report.sets.len(), expected.sets.len());
    for set in &report.sets {
        let want = &expected.sets[&set.set];
        for (name, g, w) in [
            ("jaw r", set.jaw_r, want.jaw_r),
            ("rounding r", set.rounding_r, want.rounding_r),
            ("lag", set.lag_ms, want.lag_ms),
            ("r at lag", set.jaw_r_at_lag, want.jaw_r_at_lag),
            ("envelope r", set.envelope_r.unwrap(), want.envelope_r),
        ] {
            assert!(close(g, w, 1e-6), "{}: {name} {g} vs score.py {w}", set.set);
        }
    }
}

#[test]
fn the_band_pass_is_scipys() {
    let filter: FilterFixture = read_json("filter.json");
    for case in &filter.cases {
        let sos = lipsync::envelope_filter(case.rate).unwrap();
        assert_eq!(sos.len(), case.sos.len());
        for (got, want) in sos.iter().zip(&case.sos) {
            let got = [got.b[0], got.b[1], got.b[2], got.a[0], got.a[1], got.a[2]];
            for (g, w) in got.iter().zip(want) {
                assert!(
                    close(*g, *w, 1e-12 * w.abs().max(1e-3)),
                    "{} Hz: {got:?} vs scipy {want:?}",
                    case.rate
                );
            }
        }
        let y = lipsync::band_pass(&sos, &case.x).unwrap();
        assert_eq!(y.len(), case.y.len());
        let worst = y
            .iter()
            .zip(&case.y)
            .map(|(g, w)| (g - w).abs())
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-9,
            "{} Hz: sosfiltfilt off by {worst:e}",
            case.rate
        );
    }
    // The shortest signal scipy filters is one sample longer than its padding (27 here).
    let sos = lipsync::envelope_filter(22_050).unwrap();
    assert!(matches!(
        lipsync::band_pass(&sos, &[0.0; 27]),
        Err(EnvelopeError::TooShort {
            samples: 27,
            needed: 27
        })
    ));
    // The band's top edge must be below the Nyquist frequency.
    assert!(matches!(
        lipsync::envelope_filter(8_000),
        Err(EnvelopeError::SampleRate { rate: 8_000 })
    ));
    assert!(lipsync::envelope_filter(8_001).is_ok());
}

#[test]
fn the_envelope_is_score_pys_at_the_files_own_rate() {
    let filter: FilterFixture = read_json("filter.json");
    let data = Performance::open_manifest(&fixture("MANIFEST.csv")).unwrap();
    let mut rates = Vec::new();
    for clip in &data.clips {
        let want = &filter.envelopes[&clip.name];
        assert_eq!(clip.times, want.times, "{}: curve times", clip.name);
        let (samples, rate) = emoface::audio::load_mono(&clip.audio).unwrap();
        rates.push(rate);
        let got = lipsync::envelope(&samples, rate, &clip.times).unwrap();
        let worst = got
            .iter()
            .zip(&want.db)
            .map(|(g, w)| (g - w).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-9, "{}: envelope off by {worst:e} dB", clip.name);
    }
    assert_eq!(rates, [16_000, 44_100], "the tracked clip is not resampled");
    // Past the audio's end the window is empty: no level, and a Pearson r of 0 (as numpy's NaN std).
    let level = lipsync::envelope(&[0.1; 1000], 16_000, &[0.0, 1.0]).unwrap();
    assert!(level[0].is_finite() && level[1].is_nan());
    assert_eq!(
        lipsync::pearson(&[1.0, f64::NAN, 2.0], &[1.0, 2.0, 3.0]),
        0.0
    );
}

#[test]
fn interp_and_pearson_are_numpys() {
    // The examples of numpy's documentation of np.interp (3.14 there, 3.5 here: past the end too).
    let (xp, fp) = ([1.0, 2.0, 3.0], [3.0, 2.0, 0.0]);
    assert_eq!(lipsync::interp(&[2.5], &xp, &fp), [1.0]);
    let got = lipsync::interp(&[0.0, 1.0, 1.5, 2.72, 3.5], &xp, &fp);
    for (g, w) in got.iter().zip([3.0, 3.0, 2.5, 0.56, 0.0]) {
        assert!(close(*g, w, 1e-12), "{got:?}");
    }
    // np.corrcoef([1, 2, 3, 4], [2, 1, 4, 3])[0, 1] = 0.6; a constant has no r.
    assert!(close(
        lipsync::pearson(&[1.0, 2.0, 3.0, 4.0], &[2.0, 1.0, 4.0, 3.0]),
        0.6,
        1e-15
    ));
    assert_eq!(lipsync::pearson(&[1.0, 2.0, 3.0], &[5.0; 3]), 0.0);
    assert_eq!(
        lipsync::pearson(&[1.0, 1.0 + 1e-10, 1.0], &[1.0, 2.0, 3.0]),
        0.0
    );
}

#[test]
fn the_rounding_controls_are_the_rigs_purse_and_funnel() {
    let rig = emoface::Rig::metahuman();
    let names: Vec<&str> = lipsync::rounding_controls()
        .iter()
        .map(|&c| rig.controls()[c].name)
        .collect();
    assert_eq!(names.len(), 8, "{names:?}");
    for side in ["L", "R"] {
        for control in ["funnelD", "funnelU", "purseD", "purseU"] {
            let name = format!("CTRL_{side}_mouth_{control}-translateY");
            assert!(names.contains(&name.as_str()), "{name} in {names:?}");
        }
    }
}

/// The Live Link Face app's take header: `Timecode,BlendshapeCount`, then the 61 values in its order.
fn take_header() -> String {
    let all: Vec<&str> = NAMES.iter().chain(ROTATION_NAMES.iter()).copied().collect();
    let mut header = vec!["Timecode", "BlendshapeCount"];
    header.extend(TAKE_ORDER.iter().map(|&i| all[i]));
    header.join(",")
}

/// A take of `frames` frames at 60 fps from 14:03:27 frame 12, with jaw, pucker and funnel given per
/// frame as multiples of 1/1024 (exact in f32 and in 10 decimals); its curves as a manifest's curve
/// CSV, at the frame times the take's reader gives (the envelope's windows start at whole samples, so
/// the last bit of a time can move one); both beside a copy of the 44.1 kHz speech fixture (4.6 s,
/// longer than the take).
fn write_take(dir: &Path, frames: usize) -> (PathBuf, PathBuf) {
    let header = take_header();
    let columns: Vec<&str> = header.split(',').collect();
    let value = |f: usize, name: &str| -> f64 {
        let k = match name {
            "JawOpen" => (f * 37 % 700) + 20 * (f % 9),
            "MouthPucker" => (f * 13 % 400) + 3 * (f % 5),
            "MouthFunnel" => (f * 29 % 300) + 7 * (f % 4),
            _ => return 0.0,
        };
        k as f64 / 1024.0
    };
    let mut take = header.clone() + "\n";
    let start = (14 * 3600 + 3 * 60 + 27) * 60 + 12;
    for f in 0..frames {
        let n = start + f;
        let (seconds, frame) = (n / 60, n % 60);
        let timecode = format!(
            "{:02}:{:02}:{:02}:{frame:02}.000",
            seconds / 3600,
            seconds / 60 % 60,
            seconds % 60
        );
        let mut row = vec![timecode, "61".to_string()];
        row.extend(columns[2..].iter().map(|c| format!("{:.10}", value(f, c))));
        take += &(row.join(",") + "\n");
    }
    let take_path = dir.join("MySlate_7_iPhone.csv");
    std::fs::write(&take_path, take).unwrap();
    let times = LiveLinkFaceTake::read(&take_path).unwrap().times().to_vec();
    let mut curves = "frame,time,JawOpen,MouthPucker,MouthFunnel\n".to_string();
    for (f, t) in times.iter().enumerate() {
        assert!(close(*t, f as f64 / 60.0, 1e-9), "frame {f} at {t} s");
        curves += &format!(
            "{f},{t},{:.10},{:.10},{:.10}\n",
            value(f, "JawOpen"),
            value(f, "MouthPucker"),
            value(f, "MouthFunnel")
        );
    }
    std::fs::write(dir.join("curves.csv"), curves).unwrap();
    let audio = dir.join("MySlate_7_iPhone.wav");
    std::fs::copy(speech("speech_44k.wav"), &audio).unwrap();
    let manifest = dir.join("MANIFEST.csv");
    std::fs::write(
        &manifest,
        "audio,curves,set,fps,jaw,rounding\n\
         MySlate_7_iPhone.wav,curves.csv,take,60,JawOpen,MouthPucker;MouthFunnel\n",
    )
    .unwrap();
    (take_path, manifest)
}

#[test]
fn a_take_scores_as_its_curves_in_a_manifest() {
    let dir = tempfile::tempdir().unwrap();
    let (take_path, manifest) = write_take(dir.path(), 170);
    let take = Performance::open_take(&take_path, None).unwrap();
    let listed = Performance::open_manifest(&manifest).unwrap();
    let (a, b) = (&take.clips[0], &listed.clips[0]);
    assert_eq!(
        (a.name.as_str(), a.set.as_str()),
        ("MySlate_7_iPhone", "take")
    );
    assert_eq!(
        a.audio,
        dir.path().join("MySlate_7_iPhone.wav"),
        "found by its stem"
    );
    assert_eq!(
        (&a.times, &a.jaw, &a.rounding),
        (&b.times, &b.jaw, &b.rounding)
    );

    let pred = formats::read_file(&fixture("pred/sentence_de.txt")).unwrap();
    let figures = |clip: &lipsync::PerformanceClip| {
        ClipFigures::new(clip, clip.score(&pred), clip.envelope_r().unwrap())
    };
    let (fa, fb) = (figures(a), figures(b));
    assert_eq!(fa, fb);
    assert!(
        fa.jaw_r != 0.0 && fa.rounding_r != 0.0 && fa.envelope_r.is_some_and(|r| r != 0.0),
        "{fa:?}"
    );

    // --audio names the audio; without one beside the take, the error says what was looked for.
    let other = dir.path().join("speech.wav");
    std::fs::rename(&a.audio, &other).unwrap();
    let given = Performance::open_take(&take_path, Some(&other)).unwrap();
    assert_eq!(given.clips[0].audio, other);
    let err = Performance::open_take(&take_path, None).unwrap_err();
    assert!(matches!(err, Error::TakeAudio { .. }), "{err}");
    let message = err.to_string();
    assert!(
        message.contains("MySlate_7_iPhone.csv") && message.contains("wav, mov, m4a"),
        "{message}"
    );
}

#[test]
fn data_kinds_are_told_from_the_header() {
    let dir = tempfile::tempdir().unwrap();
    let (take, manifest) = write_take(dir.path(), 70);
    assert_eq!(lipsync::detect(&take).unwrap(), DataKind::Take);
    assert_eq!(
        lipsync::detect(&manifest).unwrap(),
        DataKind::Performance(manifest.clone())
    );
    assert_eq!(
        lipsync::detect(dir.path()).unwrap(),
        DataKind::Performance(manifest.clone())
    );
    let dataset = dir.path().join("dataset.csv");
    std::fs::write(&dataset, "audio,controls,emotion\n").unwrap();
    assert_eq!(lipsync::detect(&dataset).unwrap(), DataKind::Dataset);
    let empty = tempfile::tempdir().unwrap();
    assert_eq!(lipsync::detect(empty.path()).unwrap(), DataKind::Dataset);
    let err = lipsync::detect(&dir.path().join("missing.csv")).unwrap_err();
    assert!(err.to_string().contains("missing.csv"), "{err}");
}

/// The error of a manifest whose curve file is `curves`, with the manifest row `row`.
fn bad_manifest(curves: &str, row: &str) -> Error {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        fixture("tracked/syllables_44k.wav"),
        dir.path().join("a.wav"),
    )
    .unwrap();
    std::fs::write(dir.path().join("a.csv"), curves).unwrap();
    let manifest = dir.path().join("MANIFEST.csv");
    std::fs::write(
        &manifest,
        format!("audio,curves,set,fps,jaw,rounding\n{row}\n"),
    )
    .unwrap();
    Performance::open_manifest(&manifest).unwrap_err()
}

#[test]
fn bad_performance_data_gives_clear_errors() {
    let row = "a.wav,a.csv,s,25,JawOpen,MouthPucker;MouthFunnel";
    let good = "frame,time,JawOpen,MouthPucker,MouthFunnel\n0,0,0.1,0.2,0.3\n1,0.04,0.2,0.1,0.3\n";
    let cases: [(&str, &str, &[&str]); 9] = [
        (
            "frame,time,JawOpen,MouthPucker,MouthFunnel\n0,0,0.1,0.2,0.3\n1,0.04,x,0.1,0.3\n",
            row,
            &[
                "a.csv: line 3",
                "column 3 (JawOpen)",
                "\"x\" is not a finite number",
            ],
        ),
        (
            "frame,time,JawOpen,MouthPucker,MouthFunnel\n0,0,0.1,0.2,NaN\n",
            row,
            &["a.csv: line 2", "column 5 (MouthFunnel)"],
        ),
        (
            "frame,time,JawOpen,MouthPucker,MouthFunnel\n0,-0.5,0.1,0.2,0.3\n",
            row,
            &[
                "a.csv: line 2",
                "column 2 (time)",
                "before the audio starts",
            ],
        ),
        (
            "frame,time,JawOpen,MouthPucker\n0,0,0.1,0.2\n",
            row,
            &["a.csv: line 1", "no column \"MouthFunnel\""],
        ),
        (
            "frame,time,JawOpen,MouthPucker,MouthFunnel\n0,0,0.1,0.2\n",
            row,
            &["a.csv: line 2", "4 fields, but the header has 5"],
        ),
        (
            "frame,time,JawOpen,MouthPucker,MouthFunnel\n",
            row,
            &["a.csv: line 2", "no curve frames"],
        ),
        (
            good,
            "missing.wav,a.csv,s,25,JawOpen,MouthPucker",
            &[
                "MANIFEST.csv: line 2",
                "audio file",
                "missing.wav does not exist",
            ],
        ),
        (
            good,
            "a.wav,a.csv,s,25,JawOpen,",
            &["MANIFEST.csv: line 2", "no rounding columns"],
        ),
        (
            good,
            "a.wav,a.csv,s,25,JawOpen,MouthPucker;",
            &[
                "MANIFEST.csv: line 2",
                "an empty name among the rounding columns",
            ],
        ),
    ];
    for (curves, row, wants) in cases {
        let message = bad_manifest(curves, row).to_string();
        for want in wants {
            assert!(message.contains(want), "{message:?} should say {want:?}");
        }
    }
    // A manifest without the performance columns says which it needs.
    let dir = tempfile::tempdir().unwrap();
    let manifest = dir.path().join("m.csv");
    std::fs::write(&manifest, "audio,curves,set,jaw\nx.wav,x.csv,s,JawOpen\n").unwrap();
    let message = Performance::open_manifest(&manifest)
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("m.csv: line 1") && message.contains("no column \"rounding\""),
        "{message}"
    );
    // A take without the jaw column, and a take that is not a take.
    let (take, _) = write_take(dir.path(), 70);
    let text = std::fs::read_to_string(&take)
        .unwrap()
        .replace("JawOpen", "JawShut");
    std::fs::write(&take, text).unwrap();
    let message = Performance::open_take(&take, None).unwrap_err().to_string();
    assert!(
        message.contains("MySlate_7_iPhone.csv: line 1") && message.contains("\"JawOpen\""),
        "{message}"
    );
    std::fs::write(
        &take,
        "Timecode,BlendshapeCount,JawOpen\n00:00:00:00.000,1,zero\n",
    )
    .unwrap();
    let message = Performance::open_take(&take, None).unwrap_err().to_string();
    assert!(message.contains("line 2, column 3"), "{message}");
    // Audio at 8 kHz, whose band cannot hold the envelope's 300-4000 Hz.
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("a.wav");
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 8_000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(&wav, spec).unwrap();
    for i in 0..8_000 {
        w.write_sample(((i % 40) * 500) as i16).unwrap();
    }
    w.finalize().unwrap();
    std::fs::write(dir.path().join("a.csv"), good).unwrap();
    std::fs::write(
        dir.path().join("MANIFEST.csv"),
        format!(
            "audio,curves,set,jaw,rounding\n{}\n",
            "a.wav,a.csv,s,JawOpen,MouthPucker"
        ),
    )
    .unwrap();
    let data = Performance::open_manifest(&dir.path().join("MANIFEST.csv")).unwrap();
    // Telephone audio is measured all the same, without the baseline, in the clip and its set.
    assert_eq!(data.clips[0].envelope_r().unwrap(), None);
    let reports = lipsync::evaluate(&data, &[&AcousticEngine::default()], &mut |_, _| {}).unwrap();
    let (clip, set) = (&reports[0].clips[0], &reports[0].sets[0]);
    assert_eq!((clip.envelope_r, set.envelope_r), (None, None));
    assert!(
        clip.jaw_r.is_finite() && set.jaw_r == clip.jaw_r,
        "{clip:?}"
    );
}
