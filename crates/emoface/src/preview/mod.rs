//! Previews a person can look at, from one [`Animation`] and, optionally, its speech:
//!
//! | [`Preview`] | extension | what it is |
//! |---|---|---|
//! | curves | `.png` | the main control curves over time (jaw, mouth corners, brows, blinks, gaze) under the waveform |
//! | face GIF | `.gif` | the drawn face of [`face`] at 30 frames a second, looping, silent |
//! | face MP4 | `.mp4` | the drawn face at the animation's 60 fps, H.264, with the speech as AAC; needs `ffmpeg` |
//! | player | `.html` | one self-contained page: the face and the curves, in sync with the embedded speech |
//!
//! Every file is written atomically (a temporary file in the same directory, renamed when complete).

pub mod curves;
mod error;
pub mod face;
pub mod gif;
pub mod html;
pub mod mp4;

use std::path::Path;

use crate::animation::Animation;
use crate::audio::{SAMPLE_RATE, Speech};
use crate::exports::has_extension;
use crate::output::formats::{self};

pub use face::{DESIGN_HEIGHT, DESIGN_WIDTH};

/// A preview format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preview {
    /// PNG plot of the main control curves (`.png`).
    CurvesPng,
    /// Animated GIF of the drawn face (`.gif`).
    FaceGif,
    /// MP4 video of the drawn face, with the speech when there is some (`.mp4`).
    FaceMp4,
    /// Self-contained HTML player (`.html`).
    Html,
}

pub use crate::output::PreviewOptions;

pub use error::PreviewError;

impl Preview {
    /// Every preview, in documentation order.
    pub const ALL: [Preview; 4] = [
        Preview::CurvesPng,
        Preview::FaceGif,
        Preview::FaceMp4,
        Preview::Html,
    ];

    /// The file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            Preview::CurvesPng => "png",
            Preview::FaceGif => "gif",
            Preview::FaceMp4 => "mp4",
            Preview::Html => "html",
        }
    }

    /// The preview a file name's extension asks for (`.htm` too), if any.
    pub fn from_extension(path: &Path) -> Option<Preview> {
        if has_extension(path, "htm") {
            return Some(Preview::Html);
        }
        Preview::ALL
            .into_iter()
            .find(|p| has_extension(path, p.extension()))
    }

    /// [`Preview::from_extension`], or an error naming the path.
    pub fn from_path(path: &Path) -> Result<Preview, PreviewError> {
        Preview::from_extension(path)
            .ok_or_else(|| PreviewError::UnknownExtension(path.to_path_buf()))
    }
}

/// Write a preview of `anim` (and its `speech`, when given) to `path`, atomically.
pub fn write_file(
    anim: &Animation,
    speech: Option<&Speech>,
    path: &Path,
    preview: Preview,
    options: &PreviewOptions,
) -> Result<(), PreviewError> {
    if anim.is_empty() {
        return Err(PreviewError::Empty);
    }
    let bytes = match preview {
        Preview::CurvesPng => curves::png_bytes(anim, speech)?,
        Preview::FaceGif => gif::gif_bytes(anim, options.face_width.unwrap_or(360))?,
        Preview::Html => html::html_string(anim, speech).into_bytes(),
        Preview::FaceMp4 => {
            return mp4::write_mp4(anim, speech, path, options.face_width.unwrap_or(720));
        }
    };
    formats::write_atomically(path, &bytes)?;
    Ok(())
}

/// Pixel height of a face picture `width` pixels wide; even, as video encoders need.
pub(crate) fn face_size(width: u32) -> Result<(u32, u32), PreviewError> {
    let height = ((width as f32 * DESIGN_HEIGHT / DESIGN_WIDTH / 2.0).round() as u32) * 2;
    if !(8..=4096).contains(&width) {
        return Err(PreviewError::Size { width, height });
    }
    Ok((width, height))
}

/// The speech as a 16-bit PCM mono WAV file at 16 kHz, for players and muxers.
pub(crate) fn wav_bytes(speech: &Speech) -> Vec<u8> {
    let samples = speech.samples();
    let data_len = (samples.len() * 2) as u32;
    let mut out = Vec::with_capacity(44 + samples.len() * 2);
    out.extend_from_slice(b"RIFF");
    out.extend_from_slice(&(36 + data_len).to_le_bytes());
    out.extend_from_slice(b"WAVEfmt ");
    out.extend_from_slice(&16u32.to_le_bytes());
    out.extend_from_slice(&1u16.to_le_bytes()); // PCM
    out.extend_from_slice(&1u16.to_le_bytes()); // mono
    out.extend_from_slice(&SAMPLE_RATE.to_le_bytes());
    out.extend_from_slice(&(SAMPLE_RATE * 2).to_le_bytes());
    out.extend_from_slice(&2u16.to_le_bytes());
    out.extend_from_slice(&16u16.to_le_bytes());
    out.extend_from_slice(b"data");
    out.extend_from_slice(&data_len.to_le_bytes());
    for &s in samples {
        let v = (s.clamp(-1.0, 1.0) * 32767.0).round() as i16;
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Animation frame shown at `seconds`, clamped to the clip.
pub(crate) fn frame_at(anim: &Animation, seconds: f64) -> usize {
    ((seconds * f64::from(anim.fps())).floor().max(0.0) as usize).min(anim.len() - 1)
}
