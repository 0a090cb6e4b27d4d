//! `animate`/`post` writing every export and preview by extension, `emoface export` and
//! `emoface preview`, and their errors.

mod common;
#[path = "../../emoface/tests/support/tools.rs"]
mod tools;

use common::{emoface, speech};

use std::process::{Command, Output};

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn ffmpeg_installed() -> bool {
    Command::new("ffmpeg").arg("-version").output().is_ok()
}

#[test]
fn animate_writes_every_export_and_preview_by_extension() {
    let dir = tempfile::tempdir().unwrap();
    let audio = speech("speech_16k.wav");
    let mut exts = vec![
        "anim",
        "atom",
        "py",
        "ue.csv",
        "arkit.csv",
        "arkit.json",
        "png",
        "gif",
        "html",
    ];
    if ffmpeg_installed() {
        exts.push("mp4");
    } else {
        tools::missing("ffmpeg is not installed, so the .mp4 output is not made");
    }
    for ext in &exts {
        let path = dir.path().join(format!("out.{ext}"));
        ok(&emoface(&[
            "animate",
            audio.to_str().unwrap(),
            "--emotion",
            "happy",
            "-o",
            path.to_str().unwrap(),
        ]));
        let bytes = std::fs::read(&path).unwrap();
        let text = String::from_utf8_lossy(&bytes[..bytes.len().min(64)]).into_owned();
        let looks_right = match *ext {
            "anim" => text.starts_with("animVersion 1.1;"),
            "atom" => text.starts_with("atomVersion 1.0;"),
            "py" => text.starts_with("\"\"\"Keys a MetaHuman face board"),
            "ue.csv" => text.starts_with(",0,0.016667,"),
            "arkit.csv" => text.starts_with("Timecode,BlendshapeCount,EyeBlinkLeft,"),
            "arkit.json" => text.starts_with("{\"fps\":60,"),
            "png" => bytes.starts_with(b"\x89PNG"),
            "gif" => bytes.starts_with(b"GIF89a"),
            "html" => text.starts_with("<!doctype html>"),
            "mp4" => &bytes[4..8] == b"ftyp",
            _ => false,
        };
        assert!(looks_right, "{ext}: {text:?}");
    }
    // The HTML from `animate` carries the speech.
    let html = std::fs::read_to_string(dir.path().join("out.html")).unwrap();
    assert!(html.contains("data:audio/wav;base64,"));
    // The plain formats are unchanged: .csv is still the CSV animation, not the Unreal table.
    let csv = dir.path().join("plain.csv");
    ok(&emoface(&[
        "animate",
        audio.to_str().unwrap(),
        "-o",
        csv.to_str().unwrap(),
    ]));
    assert!(
        std::fs::read_to_string(&csv)
            .unwrap()
            .starts_with("time,CTRL_C_eye-translateX,")
    );
}

#[test]
fn export_and_preview_read_an_animation_file() {
    let dir = tempfile::tempdir().unwrap();
    let audio = speech("speech_16k.wav");
    let anim = dir.path().join("anim.txt");
    ok(&emoface(&[
        "animate",
        audio.to_str().unwrap(),
        "-o",
        anim.to_str().unwrap(),
    ]));
    let frames = std::fs::read_to_string(&anim).unwrap().lines().count();

    let anim_file = dir.path().join("face.anim");
    ok(&emoface(&[
        "export",
        anim.to_str().unwrap(),
        "-o",
        anim_file.to_str().unwrap(),
    ]));
    let text = std::fs::read_to_string(&anim_file).unwrap();
    assert!(text.contains(&format!("endTime {};", frames - 1)));
    // --to wins over the extension.
    let table = dir.path().join("table.csv");
    ok(&emoface(&[
        "export",
        anim.to_str().unwrap(),
        "--to",
        "unreal",
        "-o",
        table.to_str().unwrap(),
    ]));
    assert!(std::fs::read_to_string(&table).unwrap().starts_with(",0,"));
    // post writes exports too.
    let posted = dir.path().join("posted.arkit.json");
    ok(&emoface(&[
        "post",
        anim.to_str().unwrap(),
        "--no-gaze",
        "-o",
        posted.to_str().unwrap(),
    ]));
    assert!(
        std::fs::read_to_string(&posted)
            .unwrap()
            .contains("\"JawOpen\"")
    );

    let png = dir.path().join("curves.png");
    ok(&emoface(&[
        "preview",
        anim.to_str().unwrap(),
        "--audio",
        audio.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
    ]));
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    let gif = dir.path().join("face.gif");
    ok(&emoface(&[
        "preview",
        anim.to_str().unwrap(),
        "--width",
        "120",
        "-o",
        gif.to_str().unwrap(),
    ]));
    let g = std::fs::read(&gif).unwrap();
    assert_eq!(u16::from_le_bytes([g[6], g[7]]), 120);
}

fn fails_with(args: &[&str], message: &str) {
    let out = emoface(args);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    assert!(
        stderr.starts_with("error: ") && stderr.contains(message),
        "{stderr}"
    );
}

#[test]
fn bad_outputs_fail_with_one_line_and_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let audio = speech("speech_16k.wav");
    let anim = dir.path().join("anim.txt");
    ok(&emoface(&[
        "animate",
        audio.to_str().unwrap(),
        "-o",
        anim.to_str().unwrap(),
    ]));
    let before: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();

    let doc = dir.path().join("out.doc");
    fails_with(
        &[
            "animate",
            audio.to_str().unwrap(),
            "-o",
            doc.to_str().unwrap(),
        ],
        ".ue.csv, .arkit.csv or .arkit.json (exports), or .png, .gif, .mp4 or .html (previews)",
    );
    fails_with(
        &[
            "export",
            anim.to_str().unwrap(),
            "-o",
            dir.path().join("x.html").to_str().unwrap(),
        ],
        "cannot tell the export format",
    );
    fails_with(
        &[
            "export",
            anim.to_str().unwrap(),
            "--to",
            "fbx",
            "-o",
            dir.path().join("x.fbx").to_str().unwrap(),
        ],
        "unknown export format \"fbx\"",
    );
    fails_with(
        &[
            "preview",
            anim.to_str().unwrap(),
            "-o",
            dir.path().join("x.anim").to_str().unwrap(),
        ],
        "use .png, .gif, .mp4 or .html",
    );
    fails_with(
        &[
            "preview",
            dir.path().join("none.txt").to_str().unwrap(),
            "-o",
            dir.path().join("x.png").to_str().unwrap(),
        ],
        "cannot read",
    );
    // Without ffmpeg on PATH, an MP4 is refused before any work, pointing to the GIF.
    let mp4 = dir.path().join("x.mp4");
    let out = Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args([
            "preview",
            anim.to_str().unwrap(),
            "-o",
            mp4.to_str().unwrap(),
        ])
        .env("PATH", dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.starts_with("error: MP4 previews need ffmpeg") && stderr.contains(".gif"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        before.len(),
        "no file written"
    );
}
