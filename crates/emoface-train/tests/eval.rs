//! Evaluation: MAE over full face, mouth and eye, per emotion and pooled, checked against values
//! worked out by hand from constructed labels; the regions come from the spec's rule, applied here
//! to the control names independently of the library's own classification.

mod common;

use common::{add_clip, layout};
use emoface::animation::Animation;
use emoface::audio::Speech;
use emoface::engine::{AcousticEngine, AcousticSettings, Engine, EngineError, Progress};
use emoface::{CONTROL_COUNT, Emotion, EmotionTrack, Rig};
use emoface_train::{Dataset, Error, eval, evaluate};

/// An engine that predicts zeros, so the error is the labels' magnitude.
struct Zeros;

impl Engine for Zeros {
    fn name(&self) -> &str {
        "zeros"
    }

    fn animate_with_progress(
        &self,
        speech: &Speech,
        _: &EmotionTrack,
        _: Progress<'_>,
    ) -> Result<Animation, EngineError> {
        Ok(Animation::zeros(speech.frame_count()))
    }
}

/// An engine that predicts the emotion's id in every column, to see that each clip gets its own.
struct EmotionId;

impl Engine for EmotionId {
    fn name(&self) -> &str {
        "emotion-id"
    }

    fn animate_with_progress(
        &self,
        speech: &Speech,
        emotion: &EmotionTrack,
        _: Progress<'_>,
    ) -> Result<Animation, EngineError> {
        let w = emotion.weights_at(0.0);
        let id = w.iter().position(|&x| x == 1.0).expect("full intensity") as f32;
        Ok(Animation::new(
            60,
            vec![[id; CONTROL_COUNT]; speech.frame_count()],
        ))
    }
}

/// The spec's region rule: a regular expression on the control name before `-`.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Area {
    Mouth,
    Eye,
    Other,
}

fn area(column: usize) -> Area {
    let name = Rig::metahuman().controls()[column].name;
    let base = name.split('-').next().expect("a name");
    let has = |keys: &[&str]| keys.iter().any(|k| base.contains(k));
    if has(&["jaw", "mouth", "lip", "teeth", "tongue", "chin"]) {
        Area::Mouth
    } else if has(&["eye", "brow", "blink", "squint", "lid", "lash", "pupil"]) {
        Area::Eye
    } else {
        Area::Other
    }
}

/// Labels with one value per area.
fn by_area(mouth: f32, eye: f32, other: f32) -> impl Fn(usize, usize) -> f32 {
    move |_, c| match area(c) {
        Area::Mouth => mouth,
        Area::Eye => eye,
        Area::Other => other,
    }
}

fn close(a: f64, b: f64) -> bool {
    // The labels are written with 6 decimals and read as f32.
    (a - b).abs() < 1e-6
}

#[test]
fn the_spec_rule_gives_117_mouth_and_35_eye_columns() {
    let count = |a: Area| (0..CONTROL_COUNT).filter(|&c| area(c) == a).count();
    assert_eq!(
        (count(Area::Mouth), count(Area::Eye), count(Area::Other)),
        (117, 35, 22)
    );
}

#[test]
fn mae_is_pooled_over_frames_and_columns_per_emotion_and_overall() {
    let (dir, _, _) = layout();
    let root = dir.path();
    // angry A: 60 frames, mouth 0.1, eye 0.2, other 0.3.
    add_clip(root, "ang_a", 16_000, 60, by_area(0.1, 0.2, 0.3));
    // angry B: 120 frames, mouth 0.4, eye -0.2 (errors are absolute), other 0.
    add_clip(root, "ang_b", 32_000, 120, by_area(0.4, -0.2, 0.0));
    // happy C: 30 frames, mouth -0.05, eye 0.5, other 1; a 31st row of 100s lies past the clip's
    // 30 frames and must be cut before it counts.
    add_clip(root, "hap_c", 8_000, 31, |r, c| {
        if r == 30 {
            100.0
        } else {
            by_area(-0.05, 0.5, 1.0)(r, c)
        }
    });
    let dataset = Dataset::open(root).expect("opens");
    let reports = evaluate(&dataset, &[&Zeros], &mut |_, _| {}).expect("evaluates");
    let r = &reports[0];
    assert_eq!(r.engine, "zeros");

    // Per frame, the summed error of A is 117 * 0.1 + 35 * 0.2 + 22 * 0.3 = 25.3, of B
    // 117 * 0.4 + 35 * 0.2 = 53.8, of C 117 * 0.05 + 35 * 0.5 + 22 * 1 = 45.35.
    let angry = r.emotion(Emotion::Angry).expect("angry");
    assert_eq!((angry.clips, angry.frames), (2, 180));
    let m = angry.mae.expect("frames");
    assert!(close(m.mouth, (60.0 * 0.1 + 120.0 * 0.4) / 180.0), "{m:?}"); // 0.3
    assert!(close(m.eye, 0.2), "{m:?}");
    assert!(
        close(m.full, (60.0 * 25.3 + 120.0 * 53.8) / (180.0 * 174.0)),
        "{m:?}"
    );
    // Pooled, not the mean of the two clips' means (0.25 for the mouth).
    assert!((m.mouth - 0.25).abs() > 0.01);

    let happy = r.emotion(Emotion::Happy).expect("happy");
    assert_eq!((happy.clips, happy.frames), (1, 30));
    let m = happy.mae.expect("frames");
    assert!(close(m.mouth, 0.05) && close(m.eye, 0.5), "{m:?}");
    assert!(close(m.full, 45.35 / 174.0), "{m:?}");
    assert!(r.emotion(Emotion::Sad).is_none());

    let all = r.overall;
    assert_eq!((all.clips, all.frames), (3, 210));
    let m = all.mae.expect("frames");
    assert!(
        close(m.mouth, (60.0 * 0.1 + 120.0 * 0.4 + 30.0 * 0.05) / 210.0),
        "{m:?}"
    );
    assert!(
        close(m.eye, (60.0 * 0.2 + 120.0 * 0.2 + 30.0 * 0.5) / 210.0),
        "{m:?}"
    );
    assert!(
        close(
            m.full,
            (60.0 * 25.3 + 120.0 * 53.8 + 30.0 * 45.35) / (210.0 * 174.0)
        ),
        "{m:?}"
    );

    // Per clip, in the dataset's order.
    let names: Vec<&str> = r.clips.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["ang_a", "ang_b", "hap_c"]);
    assert!(close(r.clips[0].mae.full, 25.3 / 174.0));
    assert_eq!(r.clips[2].frames, 30);

    let json = serde_json::to_value(r).expect("serialises");
    assert_eq!(json["overall"]["frames"], 210);
    assert!(json["overall"]["mouth"].as_f64().is_some());
    assert_eq!(json["per_emotion"][1]["emotion"], "happy");
}

#[test]
fn each_clip_runs_with_its_own_emotion_and_engines_share_the_pass() {
    let (dir, _, _) = layout();
    let root = dir.path();
    add_clip(root, "sad_a", 16_000, 60, |_, _| 5.0);
    add_clip(root, "sur_a", 16_000, 59, |_, _| 6.0);
    let dataset = Dataset::open(root).expect("opens");
    let mut calls = Vec::new();
    let reports = evaluate(&dataset, &[&EmotionId, &Zeros], &mut |done, all| {
        calls.push((done, all))
    })
    .expect("evaluates");
    assert_eq!(calls, [(1, 2), (2, 2)]);
    // The engine predicts exactly the label: sad is 5, surprise 6.
    let m = reports[0].overall.mae.expect("frames");
    assert!(m.full < 1e-9 && m.mouth < 1e-9 && m.eye < 1e-9, "{m:?}");
    // One row short: 59 labelled frames are compared.
    assert_eq!(reports[0].overall.frames, 119);
    let z = reports[1].overall.mae.expect("frames");
    assert!(close(z.full, (60.0 * 5.0 + 59.0 * 6.0) / 119.0), "{z:?}");
}

/// Labels written by hand (a pattern of values in 0..1, not any engine's output): the acoustic
/// engine's MAE is the mean absolute difference of its raw output (before post-processing) from
/// them, per area as the spec's rule splits the columns, computed here.
#[test]
fn the_acoustic_engine_scores_its_raw_distance_from_hand_written_labels() {
    let (dir, wav, ctr) = layout();
    let speech_file = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface/tests/fixtures/speech/speech_16k.wav");
    std::fs::copy(&speech_file, wav.join("hap_speech.wav")).expect("copy");
    let engine = AcousticEngine::new(AcousticSettings::default()).expect("engine");
    let speech = emoface::audio::load(&speech_file).expect("speech");
    let frames = speech.frame_count();
    let label = |r: usize, c: usize| ((r * 7 + c * 3) % 11) as f32 / 10.0;
    common::write_controls(&ctr.join("hap_speech.txt"), frames, label);
    let raw = engine
        .animate(&speech, &EmotionTrack::from(Emotion::Happy))
        .expect("animates");
    let expected = |keep: &dyn Fn(usize) -> bool| {
        let (mut sum, mut n) = (0f64, 0usize);
        for (r, f) in raw.frames().iter().enumerate() {
            for (c, &v) in f.iter().enumerate().filter(|(c, _)| keep(*c)) {
                sum += (f64::from(v) - f64::from(label(r, c))).abs();
                n += 1;
            }
        }
        sum / n as f64
    };
    let dataset = Dataset::open(dir.path()).expect("opens");
    let reports = evaluate(&dataset, &[&engine], &mut |_, _| {}).expect("evaluates");
    let m = reports[0].overall.mae.expect("frames");
    assert_eq!(reports[0].overall.frames, frames);
    let want = (
        expected(&|_| true),
        expected(&|c| area(c) == Area::Mouth),
        expected(&|c| area(c) == Area::Eye),
    );
    // The labels are exact in 6 decimals; the sums run in f32 or f64.
    for (got, want, what) in [
        (m.full, want.0, "full"),
        (m.mouth, want.1, "mouth"),
        (m.eye, want.2, "eye"),
    ] {
        assert!((got - want).abs() < 1e-6, "{what}: {got}, by hand {want}");
    }
    assert!(want.0 > 0.1, "{want:?}");
}

#[test]
fn mae_of_one_clip_and_its_guards() {
    let labels = vec![[0.5_f32; CONTROL_COUNT]; 4];
    let predicted = vec![[0.25_f32; CONTROL_COUNT]; 5];
    let m = eval::mae(&predicted, &labels).expect("enough frames");
    assert!(close(m.full, 0.25) && close(m.mouth, 0.25) && close(m.eye, 0.25));
    assert!(eval::mae(&predicted[..3], &labels).is_none());
}

/// An engine that gives one frame fewer than the audio has, or fails.
struct Broken {
    fail: bool,
}

impl Engine for Broken {
    fn name(&self) -> &str {
        "broken"
    }

    fn animate_with_progress(
        &self,
        speech: &Speech,
        _: &EmotionTrack,
        _: Progress<'_>,
    ) -> Result<Animation, EngineError> {
        if self.fail {
            return Err(EngineError::Run("out of luck".into()));
        }
        Ok(Animation::zeros(speech.frame_count() - 1))
    }
}

#[test]
fn engine_failures_and_bad_datasets_are_errors_naming_the_file() {
    let (dir, wav, _) = layout();
    let root = dir.path();
    add_clip(root, "neu_a", 16_000, 60, |_, _| 0.0);
    let dataset = Dataset::open(root).expect("opens");

    let e = evaluate(&dataset, &[&Broken { fail: false }], &mut |_, _| {}).expect_err("short");
    assert!(matches!(e, Error::EngineFrames { .. }), "{e}");
    assert!(e.to_string().contains("neu_a.wav"), "{e}");
    assert!(e.to_string().contains("59 frames for 60"), "{e}");

    let e = evaluate(&dataset, &[&Broken { fail: true }], &mut |_, _| {}).expect_err("fails");
    assert!(matches!(e, Error::Engine { .. }), "{e}");
    assert!(e.to_string().contains("out of luck"), "{e}");

    common::write_wav(&wav.join("ang_lonely.wav"), 16_000, 16_000);
    let dataset = Dataset::open(root).expect("opens");
    let e = evaluate(&dataset, &[&Zeros], &mut |_, _| {}).expect_err("problems");
    assert!(matches!(e, Error::Invalid { count: 1, .. }), "{e}");
    assert!(e.to_string().contains("ang_lonely.wav"), "{e}");
}
