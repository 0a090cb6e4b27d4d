//! The drawn face as an MP4 video, through an `ffmpeg` subprocess.
//!
//! Frames are rendered here at the animation's rate and piped to ffmpeg as raw RGBA; the speech, when
//! there is some, goes in as a 16 kHz WAV and comes out as AAC. H.264 (libx264, yuv420p, playable
//! everywhere) when ffmpeg has it, MPEG-4 part 2 otherwise. ffmpeg writes a temporary file next to the
//! output, which is renamed over it only when ffmpeg succeeded.

use std::io::{Read as _, Write as _};
use std::path::Path;
use std::process::{Command, Stdio};

use super::face;
use super::{PreviewError, face_size, wav_bytes};
use crate::animation::Animation;
use crate::audio::Speech;
use crate::output::atomic::TempOutput;
use crate::output::formats::FormatError;

/// Fail with [`PreviewError::NoFfmpeg`] unless ffmpeg can be run: a caller can check before long work.
pub fn check_ffmpeg() -> Result<(), PreviewError> {
    video_codec().map(|_| ())
}

/// The video encoder arguments ffmpeg supports best: H.264 if it has libx264.
fn video_codec() -> Result<&'static [&'static str], PreviewError> {
    let out = Command::new("ffmpeg")
        .args(["-hide_banner", "-encoders"])
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .map_err(|_| PreviewError::NoFfmpeg)?;
    let list = String::from_utf8_lossy(&out.stdout);
    if list.contains(" libx264 ") {
        Ok(&["-c:v", "libx264", "-preset", "veryfast", "-crf", "20"])
    } else {
        Ok(&["-c:v", "mpeg4", "-q:v", "3"])
    }
}

fn write_error(path: &Path, e: std::io::Error) -> PreviewError {
    PreviewError::Write(FormatError::Write {
        path: path.to_path_buf(),
        source: e,
    })
}

/// Write the MP4 of an animation with at least one frame to `path`, the face `width` pixels wide.
pub fn write_mp4(
    anim: &Animation,
    speech: Option<&Speech>,
    path: &Path,
    width: u32,
) -> Result<(), PreviewError> {
    let codec = video_codec()?;
    // Even sizes: yuv420p halves both dimensions for colour.
    let (w, h) = face_size(width + width % 2)?;
    let tmp = TempOutput::beside(path, ".tmp").map_err(|e| write_error(path, e))?;
    let wav = match speech {
        Some(s) => {
            let mut f = TempOutput::beside(path, ".wav.tmp").map_err(|e| write_error(path, e))?;
            let file = f.file();
            file.write_all(&wav_bytes(s))
                .and_then(|()| file.flush())
                .map_err(|e| write_error(path, e))?;
            Some(f)
        }
        None => None,
    };

    let mut cmd = Command::new("ffmpeg");
    cmd.args(["-hide_banner", "-loglevel", "error", "-nostdin", "-y"]);
    cmd.args(["-f", "rawvideo", "-pix_fmt", "rgba", "-s"])
        .arg(format!("{w}x{h}"))
        .arg("-framerate")
        .arg(anim.fps().to_string())
        .args(["-i", "pipe:0"]);
    if let Some(wav) = &wav {
        cmd.arg("-i").arg(wav.path());
        cmd.args(["-map", "0:v", "-map", "1:a", "-c:a", "aac", "-b:a", "128k"]);
    }
    cmd.args(codec)
        .args(["-pix_fmt", "yuv420p", "-movflags", "+faststart"]);
    // Video length is the animation's; the audio may run a fraction of a frame longer.
    cmd.arg("-t").arg(format!("{:.6}", anim.duration_s()));
    cmd.args(["-f", "mp4"]).arg(tmp.path());
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => PreviewError::NoFfmpeg,
            _ => PreviewError::Ffmpeg(e.to_string()),
        })?;
    // Read ffmpeg's messages on another thread, so that a full stderr pipe cannot stall it.
    let mut stderr = child.stderr.take();
    let messages = std::thread::spawn(move || {
        let mut text = String::new();
        if let Some(s) = stderr.as_mut() {
            let _ = s.read_to_string(&mut text);
        }
        text
    });
    let program = face::program();
    let fed = match child.stdin.take() {
        Some(mut stdin) => anim.frames().iter().try_for_each(|frame| {
            let rgba = face::render(&program, &face::face_frame(frame), w, h)
                .ok_or_else(|| std::io::Error::other("cannot allocate a frame"))?;
            stdin.write_all(&rgba)
        }),
        None => Err(std::io::Error::other("no pipe to ffmpeg")),
    };
    let status = child
        .wait()
        .map_err(|e| PreviewError::Ffmpeg(e.to_string()))?;
    let messages = messages.join().unwrap_or_default();
    if !status.success() || fed.is_err() {
        let detail = messages.trim();
        return Err(PreviewError::Ffmpeg(if detail.is_empty() {
            match fed {
                Err(e) => e.to_string(),
                Ok(()) => format!("exit status {status}"),
            }
        } else {
            detail.lines().last().unwrap_or(detail).to_string()
        }));
    }
    tmp.persist(path).map_err(|e| write_error(path, e))?;
    Ok(())
}
