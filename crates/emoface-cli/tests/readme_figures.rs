//! Figures the README states that no other test pinned (issue 24): defaults, limits, latencies and
//! documented coefficients. Each check names the README's words it holds; a figure the README marks
//! as measured once is not here (measured figures are not asserted, and speeds never are).

mod common;
#[path = "../../emoface/tests/support/tools.rs"]
mod tools;

use std::path::Path;
use std::process::Command;

use common::{help_default, speech, stderr};
use emoface::audio::{self, Speech};
use emoface::engine::{AcousticEngine, Engine};
use emoface::exports::arkit::mapping::{self as arkit, NAMES};
use emoface::live::LiveStream;
use emoface::output::PreviewOptions;
use emoface::post::PostSettings;
use emoface::preview::{self, Preview, PreviewError};
use emoface::{Animation, CONTROL_COUNT, Emotion, EmotionTrack, Frame, Rig};
use emoface_neural::stream::StreamSettings;
use emoface_neural::{EmoFace, Form, Precision, Regularisation};
use emoface_server::Limits;
use emoface_train::train::TrainOptions;

#[test]
fn the_flags_default_to_the_readmes_values() {
    for (command, flag, want) in [
        // "`--max-clip-s` (an hour by default)"
        ("animate", "max-clip-s", "3600"),
        ("batch", "max-clip-s", "3600"),
        // "each change fades in over `--transition` seconds (0.5 by default)"
        ("animate", "transition", "0.5"),
        // batch: "`formats` ... default `--formats`, which defaults to `txt`"
        ("batch", "formats", "txt"),
        // serve: "`--header-timeout-s` (10)", "`--max-connections` (1024)", "`--max-body-mb` (64)",
        // "`--body-timeout-s` (60)", "`--max-clip-s` (600; 413)", "`--request-timeout-s` (120; 408)",
        // "`--max-sessions` (64)", "`--idle-timeout-s` (30)"
        ("serve", "header-timeout-s", "10"),
        ("serve", "max-connections", "1024"),
        ("serve", "max-body-mb", "64"),
        ("serve", "body-timeout-s", "60"),
        ("serve", "max-clip-s", "600"),
        ("serve", "request-timeout-s", "120"),
        ("serve", "max-sessions", "64"),
        ("serve", "idle-timeout-s", "30"),
        // "the subject is `emoface` (`--live-link-subject NAME` on both commands)"
        ("live", "live-link-subject", "emoface"),
        ("animate", "live-link-subject", "emoface"),
    ] {
        assert_eq!(help_default(command, flag), want, "{command} --{flag}");
    }
}

#[test]
fn the_library_defaults_are_the_readmes() {
    // serve's limits as a library (`emoface_server::Limits`), the same as the flags above; "one of
    // `--max-jobs` slots (twice the cores)".
    let l = Limits::default();
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    assert_eq!(l.max_body_bytes, 64 << 20);
    assert_eq!(l.max_clip_s, 600.0);
    assert_eq!(l.max_jobs, 2 * cores);
    assert_eq!(l.max_sessions, 64);
    assert_eq!(l.max_connections, 1024);
    assert_eq!(l.header_timeout.as_secs_f64(), 10.0);
    assert_eq!(l.body_timeout.as_secs_f64(), 60.0);
    assert_eq!(l.request_timeout.as_secs_f64(), 120.0);
    assert_eq!(l.idle_timeout.as_secs_f64(), 30.0);
    assert_eq!(audio::DEFAULT_MAX_CLIP_S, 3600.0);
}

#[test]
fn training_defaults_are_the_papers_and_the_references() {
    // "Adam ... at `--lr` 1e-5, StepLR (`--step-size` 100 epochs, `--gamma` 0.995 ...), 3000
    // `--epochs`"; "`--val-fraction` (0.05) ... every `--val-every` (10) epochs".
    let o = TrainOptions::paper(
        "data".into(),
        emoface_train::init::tiny_config(Form::Reference),
    );
    assert_eq!(
        (o.lr, o.step_size, o.gamma, o.epochs),
        (1e-5, 100, 0.995, 3000)
    );
    assert_eq!((o.val_fraction, o.val_every, o.accumulate), (0.05, 10, 1));
    // "all 0.1 as in facebook/wav2vec2-base-960h's `config.json`; ... (`--mask-time-prob` 0.05,
    // `--mask-time-length` 10, `--mask-time-min-masks` 2 ...); `--pos-encoder-dropout` 0.1 and
    // `--audio2rig-dropout` 0.1", and the run's default is the reference's.
    let r = Regularisation::reference();
    assert_eq!(o.regularisation, r);
    for (name, p) in [
        ("feat_proj_dropout", r.feat_proj_dropout),
        ("attention_dropout", r.attention_dropout),
        ("hidden_dropout", r.hidden_dropout),
        ("activation_dropout", r.activation_dropout),
        ("layerdrop", r.layerdrop),
        ("pos_encoder_dropout", r.pos_encoder_dropout),
        ("audio2rig_dropout", r.audio2rig_dropout),
    ] {
        assert_eq!(p, 0.1, "{name}");
    }
    assert_eq!(
        (r.mask_time_prob, r.mask_time_length, r.mask_time_min_masks),
        (0.05, 10, 2)
    );
}

/// The weights-free stream's algorithmic latency with these post-processing settings, in ms.
fn live_latency_ms(post: &PostSettings) -> f64 {
    let engine = AcousticEngine::default();
    let live = LiveStream::new(&engine, Emotion::Neutral.into(), post).unwrap();
    live.latency_s() * 1000.0
}

#[test]
fn the_weights_free_streams_latency_is_the_readmes() {
    // "a frame waits for the 100 ms of later audio ... plus half an analysis window (16 ms), and the
    // smoothing holds back half its window (7 frames, 117 ms at the paper's 15): 233 ms of
    // algorithmic latency by default, 149 ms with `--smooth-window 5` and 116 ms with `--no-smooth`".
    let default = PostSettings::default();
    assert_eq!(default.smooth.as_ref().unwrap().window, 15);
    let mut window_5 = default.clone();
    window_5.smooth.as_mut().unwrap().window = 5;
    let no_smooth = PostSettings {
        smooth: None,
        ..default.clone()
    };
    for (post, want) in [(&default, 233.0), (&window_5, 149.0), (&no_smooth, 116.0)] {
        let got = live_latency_ms(post);
        assert!((got - want).abs() < 0.5, "{got} ms, the README says {want}");
    }
}

#[test]
fn the_neural_streams_defaults_and_latencies_are_the_readmes() {
    // "Defaults: 1 s windows, no look-ahead, hop 6 (100 ms) with `--precision bf16`, hop 15 (250 ms)
    // in f32"; "75 ms of algorithmic latency at hop 3, 125 ms at hop 6" and 275 ms at hop 15 (the
    // tables): the hop, and 25 ms for the conv frame's field.
    let f32 = StreamSettings::for_precision(Precision::F32);
    let bf16 = StreamSettings::for_precision(Precision::Bf16);
    assert_eq!(
        (f32.context_s, f32.hop_frames, f32.lookahead_s),
        (1.0, 15, 0.0)
    );
    assert_eq!(
        (bf16.context_s, bf16.hop_frames, bf16.lookahead_s),
        (1.0, 6, 0.0)
    );
    assert_eq!(StreamSettings::default(), f32);
    let model = EmoFace::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../emoface-neural/tests/fixtures/tiny_a.pth"),
    )
    .unwrap();
    for (hop, want_ms) in [(3, 75.0), (6, 125.0), (15, 275.0)] {
        let s = StreamSettings {
            hop_frames: hop,
            ..f32.clone()
        };
        let got = s.latency_s(&model).unwrap() * 1000.0;
        assert!((got - want_ms).abs() < 1e-6, "hop {hop}: {got} ms");
    }
}

#[test]
fn a_cut_file_warns_with_both_durations() {
    // The README's example: "warning: cut.wav: the header declares 4.63 s of audio but the file
    // holds 0.06 s", for the committed sentence cut after 2000 bytes. Both figures from the WAV
    // itself: its data chunk's declared size, and the 16-bit samples the first 2000 bytes hold.
    let whole = std::fs::read(speech("speech_16k.wav")).unwrap();
    let data = whole.windows(4).position(|w| w == b"data").unwrap();
    let declared = u32::from_le_bytes(whole[data + 4..data + 8].try_into().unwrap());
    let declared_s = f64::from(declared) / 2.0 / 16_000.0;
    let held_s = (2000 - (data + 8)) as f64 / 2.0 / 16_000.0;
    let want = format!(
        "warning: cut.wav: the header declares {declared_s:.2} s of audio but the file holds {held_s:.2} s"
    );
    assert_eq!(
        want,
        "warning: cut.wav: the header declares 4.63 s of audio but the file holds 0.06 s"
    );
    // Run in the file's folder, so that the warning names it as the README's example does.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("cut.wav"), &whole[..2000]).unwrap();
    let r = Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args(["animate", "cut.wav", "-o", "out.txt"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(stderr(&r).starts_with(&want), "{}", stderr(&r));
}

#[test]
fn samples_up_to_two_to_the_24_are_accepted_and_beyond_refused() {
    // "Samples that no recording holds (NaN, inf, beyond +-2^24 where full scale is 1) are refused
    // with their position".
    let limit = 2f32.powi(24);
    let mut samples = vec![0.0f32; 16_000];
    samples[100] = -limit;
    samples[200] = limit;
    assert!(Speech::from_samples_16k(samples.clone()).is_ok());
    samples[300] = limit.next_up();
    let e = Speech::from_samples_16k(samples).unwrap_err().to_string();
    assert!(e.contains("sample 300"), "{e}");
}

#[test]
fn emotion_ids_intensity_and_the_fade_are_the_readmes() {
    // "0 angry, 1 disgust, 2 fear, 3 happy, 4 neutral, 5 sad, 6 surprise".
    let names = [
        "angry", "disgust", "fear", "happy", "neutral", "sad", "surprise",
    ];
    for (id, name) in names.iter().enumerate() {
        assert_eq!(Emotion::from_id(id).unwrap().name(), *name);
        assert_eq!(name.parse::<Emotion>().unwrap().id(), id);
    }
    assert!(Emotion::from_id(7).is_none());
    // "intensity `a` is `a` of the emotion and `1 - a` of neutral".
    let w = "happy:0.6"
        .parse::<emoface::EmotionLevel>()
        .unwrap()
        .weights();
    assert!(
        (w[3] - 0.6).abs() < 1e-6 && (w[4] - 0.4).abs() < 1e-6,
        "{w:?}"
    );
    // "each change fades in over `--transition` seconds (0.5 by default) from its key's time".
    let track = EmotionTrack::parse_timeline("0:neutral,1:happy").unwrap();
    assert_eq!(track.transition_s(), 0.5);
    assert_eq!(track.weights_at(1.0)[4], 1.0);
    let mid = track.weights_at(1.25)[3];
    assert!(mid > 0.05 && mid < 0.95, "{mid}");
    assert!((track.weights_at(1.5)[3] - 1.0).abs() < 1e-6);
}

#[test]
fn the_angry_jaw_is_the_neutral_one_times_1_15() {
    // "(tested: the angry jaw curve is the neutral one times 1.15)".
    let speech = audio::load(&speech("speech_16k.wav")).unwrap();
    let jaw = Rig::metahuman().column("CTRL_C_jaw-translateY");
    let curve = |e: Emotion| {
        AcousticEngine::default()
            .animate(&speech, &EmotionTrack::from(e))
            .unwrap()
            .channel(jaw)
    };
    let (neutral, angry) = (curve(Emotion::Neutral), curve(Emotion::Angry));
    let mut opened = 0;
    for (n, a) in neutral.iter().zip(&angry).filter(|(n, _)| **n > 0.05) {
        assert!((a / n - 1.15).abs() < 0.01, "angry {a} against neutral {n}");
        opened += 1;
    }
    assert!(opened > 20, "{opened} frames with the jaw open");
}

/// A frame at rest but for the named controls.
fn frame_with(values: &[(&str, f32)]) -> Frame {
    let rig = Rig::metahuman();
    std::array::from_fn(|column| {
        values
            .iter()
            .find(|(name, _)| rig.column(name) == column)
            .map_or(0.0, |&(_, v)| v)
    })
}

fn blendshape(frame: &Frame, name: &str) -> f32 {
    arkit::weights(frame)[NAMES.iter().position(|n| *n == name).unwrap()]
}

#[test]
fn the_arkit_examples_are_the_mappings() {
    // "`JawOpen` = jaw + 0.25 jaw-open-extreme".
    let jaw = frame_with(&[
        ("CTRL_C_jaw-translateY", 0.4),
        ("CTRL_C_jaw_openExtreme-translateY", 0.8),
    ]);
    assert!((blendshape(&jaw, "JawOpen") - 0.6).abs() < 1e-6);
    // "`MouthSmileLeft` = corner pull + 0.5 sharp corner pull + the corner's upward part".
    let smile = |corner: f32| {
        blendshape(
            &frame_with(&[
                ("CTRL_L_mouth_cornerPull-translateY", 0.2),
                ("CTRL_L_mouth_sharpCornerPull-translateY", 0.4),
                ("CTRL_L_mouth_corner-translateY", corner),
            ]),
            "MouthSmileLeft",
        )
    };
    assert!((smile(0.3) - 0.7).abs() < 1e-6, "{}", smile(0.3));
    assert!((smile(-0.3) - 0.4).abs() < 1e-6, "{}", smile(-0.3));
    // "0.59 rad per unit of look (`LeftEyeYaw` = 0.59 (`EyeLookInLeft` - `EyeLookOutLeft`)), pitch
    // positive looking down, 0.61 rad per unit": gaze toward the character's left and down.
    let gaze = frame_with(&[
        ("CTRL_C_eye-translateX", 0.5),
        ("CTRL_C_eye-translateY", -0.2),
    ]);
    let look = |name| blendshape(&gaze, name);
    let (left, _) = arkit::eye_rotations(&gaze);
    let yaw = 0.59 * (look("EyeLookInLeft") - look("EyeLookOutLeft"));
    let pitch = 0.61 * (look("EyeLookDownLeft") - look("EyeLookUpLeft"));
    assert!((left.yaw - yaw).abs() < 1e-6 && yaw != 0.0, "{}", left.yaw);
    assert!(
        (left.pitch - pitch).abs() < 1e-6 && pitch != 0.0,
        "{}",
        left.pitch
    );
}

#[test]
fn the_face_previews_are_360_and_720_px_wide_by_default() {
    // "`--width` sets its size (360 px for GIF, 720 for MP4)".
    let anim = Animation::new(60, vec![[0.0; CONTROL_COUNT]; 4]);
    let dir = tempfile::tempdir().unwrap();
    let gif = dir.path().join("face.gif");
    preview::write_file(
        &anim,
        None,
        &gif,
        Preview::FaceGif,
        &PreviewOptions::default(),
    )
    .unwrap();
    let bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
    assert_eq!(u16::from_le_bytes([bytes[6], bytes[7]]), 360);
    let mp4 = dir.path().join("face.mp4");
    match preview::write_file(
        &anim,
        None,
        &mp4,
        Preview::FaceMp4,
        &PreviewOptions::default(),
    ) {
        Err(PreviewError::NoFfmpeg) => {
            return tools::missing("ffmpeg is not installed (apt-get install -y ffmpeg)");
        }
        other => other.unwrap(),
    }
    let Ok(probe) = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0"])
        .args(["-show_entries", "stream=width", "-of", "csv=p=0"])
        .arg(&mp4)
        .output()
    else {
        return tools::missing("ffprobe is not installed (apt-get install -y ffmpeg)");
    };
    assert_eq!(String::from_utf8_lossy(&probe.stdout).trim(), "720");
}

#[test]
fn the_deploy_files_hold_the_readmes_settings() {
    // "At scale": "user 65532", "(`backoffLimitPerIndex: 3`)", "`--drain-s 10` keeps serving for
    // 10 s", "scales on CPU (70 %), with a 10-minute scale-down window".
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let read = |name: &str| std::fs::read_to_string(root.join(name)).unwrap();
    let has_line = |name: &str, line: &str| {
        assert!(
            read(name).lines().any(|l| l.trim() == line),
            "{name} has no line {line:?}"
        );
    };
    has_line("Dockerfile", "USER 65532:65532");
    has_line("deploy/batch-job.yaml", "backoffLimitPerIndex: 3");
    has_line("deploy/service.yaml", "averageUtilization: 70");
    has_line("deploy/service.yaml", "stabilizationWindowSeconds: 600");
    assert!(read("deploy/service.yaml").contains(r#""--drain-s", "10"]"#));
}

#[test]
fn gaze_radii_and_blink_multipliers_are_bounded_as_the_readme_says() {
    // "gaze radii at most 1 (the eye control's range), blink profile multipliers from 0 to 1".
    let with = |edit: &dyn Fn(&mut PostSettings)| {
        let mut s = PostSettings::default();
        edit(&mut s);
        s.validate()
    };
    assert!(with(&|s| s.gaze.as_mut().unwrap().max_radius = 1.0).is_ok());
    assert!(with(&|s| s.gaze.as_mut().unwrap().max_radius = 1.01).is_err());
    for (p, ok) in [(0.0, true), (1.0, true), (-0.01, false), (1.01, false)] {
        let r = with(&|s| s.blink.as_mut().unwrap().profile[3] = p);
        assert_eq!(r.is_ok(), ok, "blink profile value {p}: {r:?}");
    }
}

#[test]
fn the_maya_exports_have_159_nodes_and_172_curves() {
    // "one `dagNode` block per face-board node (159)"; "one curve per real attribute (172: for the
    // duplicated tongue-tip names the later column wins)"; `.anim` rows "0-158".
    let anim = Animation::new(60, vec![[0.0; CONTROL_COUNT]; 2]);
    let atom = emoface::exports::to_string(&anim, emoface::exports::Export::MayaAtom).unwrap();
    let nodes = atom
        .lines()
        .filter(|l| l.trim_start().starts_with("dagNode"))
        .count();
    assert_eq!(nodes, 159);
    let text = emoface::exports::to_string(&anim, emoface::exports::Export::MayaAnim).unwrap();
    let curves: Vec<Vec<&str>> = text
        .lines()
        .filter(|l| l.starts_with("anim "))
        .map(|l| l.split_whitespace().collect())
        .collect();
    assert_eq!(curves.len(), 172);
    let last_row: usize = curves.last().unwrap()[4].parse().unwrap();
    assert_eq!(last_row, 158);
}

#[test]
fn a_request_head_may_hold_16_kib_and_no_more() {
    // "a connection has `--header-timeout-s` (10) to send its request head, of at most 16 KiB (408,
    // 431, 414 otherwise)".
    use std::io::{Read, Write};
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let addr = listener.local_addr().unwrap();
    runtime.spawn(emoface_server::serve_listener(
        listener,
        emoface_server::default_engine(),
        Limits::default(),
        std::future::pending(),
    ));
    for (size, status) in [(16 << 10, "200"), ((16 << 10) + 1, "431")] {
        let start = "GET /health HTTP/1.1\r\nHost: x\r\nX-Pad: ";
        let end = "\r\n\r\n";
        let head = format!("{start}{}{end}", "a".repeat(size - start.len() - end.len()));
        assert_eq!(head.len(), size);
        let mut socket = std::net::TcpStream::connect(addr).unwrap();
        socket
            .set_read_timeout(Some(std::time::Duration::from_secs(30)))
            .unwrap();
        socket.write_all(head.as_bytes()).unwrap();
        let mut answer = String::new();
        socket.read_to_string(&mut answer).unwrap();
        assert_eq!(
            answer.split_whitespace().nth(1),
            Some(status),
            "a head of {size} bytes: {answer}"
        );
    }
}
