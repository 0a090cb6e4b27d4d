//! The command line as a hostile user drives it (issue 18): bombs and absurd settings get one clear
//! error, never an abort; no output holds a NaN; files cut short are warned about; outputs honour
//! the umask; killed runs' temporary files are cleaned up; a training run killed at its start can
//! be resumed.

mod common;
#[path = "../../emoface/tests/support/flac.rs"]
mod flac;
#[path = "../../emoface-train/tests/common/mod.rs"]
mod synth;

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{emoface, fixture, saved, speech, stderr, temp_files};

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 temporary path")
}

/// A mono WAV at 16 kHz of `samples`, 32-bit float or 16-bit integer.
fn write_wav<S: hound::Sample + Copy>(path: &Path, float: bool, samples: impl Iterator<Item = S>) {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16_000,
        bits_per_sample: if float { 32 } else { 16 },
        sample_format: if float {
            hound::SampleFormat::Float
        } else {
            hound::SampleFormat::Int
        },
    };
    let mut w = hound::WavWriter::create(path, spec).unwrap();
    for s in samples {
        w.write_sample(s).unwrap();
    }
    w.finalize().unwrap();
}

/// One `error:` line naming `expect`, a failure exit, no panic, and no `output`.
fn assert_refused(args: &[&str], output: &Path, expect: &str) {
    let out = emoface(args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
    assert!(
        err.starts_with("error: ") && err.contains(expect),
        "{args:?}: {err}"
    );
    assert!(!output.exists(), "{args:?} wrote {}", output.display());
}

#[test]
fn bombs_and_absurd_values_get_one_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.txt");
    let o = s(&out);
    // 10 h at 8 kHz in 72 KB: refused at the clip limit, not decoded to the end.
    let bomb = dir.path().join("bomb.flac");
    std::fs::write(
        &bomb,
        flac::constant_flac(8_000, 36_000 * 8_000, 1000, 4096, 0),
    )
    .unwrap();
    assert_refused(
        &["animate", s(&bomb), "--max-clip-s", "60", "-o", o],
        &out,
        "longer than the limit of 60 s",
    );
    for bad in ["NaN", "0", "-5", "inf", "1e9"] {
        let flag = format!("--max-clip-s={bad}");
        assert_refused(&["animate", s(&bomb), &flag, "-o", o], &out, "--max-clip-s");
    }
    // A valid float WAV whose samples are near f32::MAX.
    let loud = dir.path().join("loud.wav");
    write_wav(
        &loud,
        true,
        (0..16_000).map(|i| if i % 2 == 0 { 3e38f32 } else { -3e38 }),
    );
    assert_refused(&["animate", s(&loud), "-o", o], &out, "must lie within");
    // Post-processing that would write inf or take without bound.
    let anim = dir.path().join("anim.txt");
    let r = emoface(&["animate", s(&speech("speech_16k.wav")), "-o", s(&anim)]);
    assert!(r.status.success(), "{}", stderr(&r));
    // Refused by the settings check, before any smoothing: the error names the setting.
    assert_refused(
        &["post", s(&anim), "--smooth-window", "100001", "-o", o],
        &out,
        "smooth.window",
    );
    assert_refused(
        &["post", s(&anim), "--gaze-max-radius", "1e308", "-o", o],
        &out,
        "max_radius",
    );
    let settings = dir.path().join("settings.json");
    std::fs::write(&settings, r#"{"smooth": {"window": 1000000001}}"#).unwrap();
    assert_refused(
        &["post", s(&anim), "--post-settings", s(&settings), "-o", o],
        &out,
        "smooth.window",
    );
    assert_refused(
        &[
            "preview",
            s(&anim),
            "--width",
            "4294967295",
            "-o",
            &format!("{o}.gif"),
        ],
        &dir.path().join("out.txt.gif"),
        "--width",
    );
}

#[test]
fn serve_refuses_limits_it_cannot_use_naming_the_flag() {
    for (args, flag) in [
        (vec!["--max-clip-s=NaN"], "--max-clip-s"),
        (vec!["--max-clip-s=-1"], "--max-clip-s"),
        (vec!["--max-body-mb", "17592186044416"], "--max-body-mb"),
        (vec!["--max-body-mb", "0"], "--max-body-mb"),
        (vec!["--max-jobs", "0"], "--max-jobs"),
        (vec!["--max-sessions", "0"], "--max-sessions"),
        (vec!["--request-timeout-s", "0"], "--request-timeout-s"),
        (vec!["--idle-timeout-s", "0"], "--idle-timeout-s"),
        (
            vec!["--header-timeout-s", "100000000"],
            "--header-timeout-s",
        ),
    ] {
        let mut all = vec!["serve", "--addr", "127.0.0.1:0"];
        all.extend(args.iter().copied());
        let out = emoface(&all);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.starts_with("error: ") && err.contains(flag),
            "{args:?}: {err}"
        );
    }
}

#[test]
fn a_file_cut_short_is_animated_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let whole = std::fs::read(speech("speech_16k.wav")).unwrap();
    let cut = dir.path().join("cut.wav");
    std::fs::write(&cut, &whole[..2000]).unwrap();
    let out = dir.path().join("out.txt");
    let r = emoface(&["animate", s(&cut), "-o", s(&out)]);
    assert!(r.status.success(), "{}", stderr(&r));
    let err = stderr(&r);
    assert!(
        err.starts_with("warning: ") && err.contains("cut.wav") && err.contains("cut short"),
        "{err}"
    );
    assert!(out.is_file());
    // An intact file: no warning.
    let r = emoface(&["animate", s(&speech("speech_16k.wav")), "-o", s(&out)]);
    assert!(stderr(&r).is_empty(), "{}", stderr(&r));
}

#[test]
fn outputs_honour_the_umask() {
    let dir = tempfile::tempdir().unwrap();
    let a = speech("speech_16k.wav");
    for (umask, mode) in [("077", 0o600), ("022", 0o644), ("002", 0o664)] {
        for ext in ["txt", "anim", "html"] {
            let out = dir.path().join(format!("u{umask}.{ext}"));
            let status = Command::new("sh")
                .arg("-c")
                .arg(format!(
                    "umask {umask} && exec \"$0\" animate \"$1\" -o \"$2\" --no-blink"
                ))
                .arg(env!("CARGO_BIN_EXE_emoface"))
                .arg(&a)
                .arg(&out)
                .status()
                .unwrap();
            assert!(status.success());
            let got = std::fs::metadata(&out).unwrap().permissions().mode() & 0o777;
            assert_eq!(got, mode, "umask {umask}, {ext}: {got:o}");
        }
    }
}

#[test]
fn a_command_cleans_the_temporary_files_of_killed_runs() {
    let dir = tempfile::tempdir().unwrap();
    // What `animate` killed while writing leaves: an unlocked temporary file of some megabytes.
    let stale = dir.path().join(".emoface-k1lled.tmp");
    std::fs::write(&stale, vec![0u8; 2 << 20]).unwrap();
    let out = dir.path().join("anim.txt");
    let r = emoface(&["animate", s(&speech("speech_16k.wav")), "-o", s(&out)]);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(!stale.exists(), "the killed run's file is gone");
    // The same for another command writing there.
    std::fs::write(&stale, b"partial").unwrap();
    let r = emoface(&["export", s(&out), "-o", s(&dir.path().join("face.anim"))]);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(!stale.exists());
    // Really killed: an animate stopped with SIGKILL while its temporary file exists leaves nothing
    // that the next run does not remove. The kill must land while the file is there: a run that
    // finished first is tried again on a longer clip, and a run never seen writing fails the test.
    let killed_out = dir.path().join("killed.html");
    let temp_exists = || !temp_files(dir.path()).is_empty();
    let killed_while_writing = [60, 240, 600].into_iter().any(|seconds| {
        let long = dir.path().join("long.wav");
        write_wav(
            &long,
            false,
            (0..16_000 * seconds).map(|i| ((i as f32 * 0.07).sin() * 8000.0) as i16),
        );
        let mut child = Command::new(env!("CARGO_BIN_EXE_emoface"))
            .args(["animate", s(&long), "-o", s(&killed_out)])
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let start = Instant::now();
        let seen = loop {
            if temp_exists() {
                break true;
            }
            if child.try_wait().unwrap().is_some() || start.elapsed() > Duration::from_secs(120) {
                break false;
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        let _ = child.kill();
        child.wait().unwrap();
        seen && temp_exists()
    });
    assert!(
        killed_while_writing,
        "no run was killed while its temporary file existed"
    );
    let r = emoface(&["animate", s(&speech("speech_16k.wav")), "-o", s(&out)]);
    assert!(r.status.success());
    let left = temp_files(dir.path());
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn a_training_run_killed_before_its_first_save_can_be_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    synth::synthetic_dataset(&data, 10, 4, 5);
    let out = dir.path().join("run");
    let mut child = Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args([
            "train",
            "--data",
            s(&data),
            "--out",
            s(&out),
            "--tiny",
            // So many that the run cannot end before the kill; the resume cuts them.
            "--epochs",
            "10000",
            "--seed",
            "1",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Killed as soon as the run has started writing its folder, before any epoch ends.
    let start = Instant::now();
    while !out.join("run.json").exists() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended first");
        assert!(start.elapsed() < Duration::from_secs(120), "no run.json");
        std::thread::sleep(Duration::from_millis(1));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    // Almost always nothing was saved yet; if the kill came late, the resume still has an epoch.
    let epochs = (saved(&out.join("train-state.safetensors")).epochs_done + 2).to_string();
    let r = emoface(&["train", "--resume", s(&out), "--epochs", &epochs]);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(out.join("last.safetensors").is_file());
}

/// Values a hostile user tries on a number.
const HOSTILE: [&str; 7] = [
    "NaN",
    "inf",
    "-1",
    "0",
    "1e308",
    "18446744073709551616",
    "99999999999",
];

#[test]
fn no_numeric_setting_aborts_or_writes_a_non_finite_value() {
    let dir = tempfile::tempdir().unwrap();
    let audio = fixture("audio/tone_s16_16k.wav");
    let anim = dir.path().join("in.txt");
    assert!(
        emoface(&["animate", s(&audio), "-o", s(&anim)])
            .status
            .success()
    );
    let out = dir.path().join("out.csv");
    let o = s(&out);
    let animate_flags = [
        "--transition",
        "--lead-frames",
        "--mouth-gain",
        "--max-clip-s",
    ];
    let post_flags = [
        "--seed",
        "--smooth-window",
        "--smooth-order",
        "--blink-mu",
        "--blink-sigma",
        "--blink-min-rate",
        "--blink-max-rate",
        "--gaze-min-interval",
        "--gaze-max-interval",
        "--gaze-move-frames",
        "--gaze-centre-probability",
        "--gaze-min-radius",
        "--gaze-max-radius",
    ];
    let mut cases: Vec<Vec<String>> = Vec::new();
    for flag in animate_flags.iter().chain(&post_flags) {
        for v in HOSTILE {
            cases.push(
                ["animate", s(&audio), "-o", o, &format!("{flag}={v}")]
                    .map(String::from)
                    .to_vec(),
            );
        }
    }
    for v in HOSTILE {
        cases.push(
            ["post", s(&anim), "-o", o, &format!("--smooth-order={v}")]
                .map(String::from)
                .to_vec(),
        );
    }
    for args in cases {
        let _ = std::fs::remove_file(&out);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let r = emoface(&args);
        let err = stderr(&r);
        match r.status.code() {
            Some(0) => {
                let text = std::fs::read_to_string(&out).unwrap();
                assert!(
                    !text.contains("NaN") && !text.contains("inf"),
                    "{args:?} wrote a non-finite value"
                );
            }
            Some(1) => {
                assert!(
                    err.starts_with("error: ") && err.lines().count() == 1,
                    "{args:?}: {err}"
                );
                assert!(!out.exists(), "{args:?} left {o}");
            }
            // clap's own refusals of what is not a number of the flag's type.
            Some(2) => assert!(err.starts_with("error: "), "{args:?}: {err}"),
            other => panic!("{args:?} ended with {other:?}: {err}"),
        }
    }
}
