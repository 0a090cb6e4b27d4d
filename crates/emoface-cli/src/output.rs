//! The output file that `-o` names, checked before any work and written at the end.

use std::io::Write as _;
use std::path::Path;

use anyhow::{Result, bail};
use emoface::Animation;
use emoface::audio::Speech;
use emoface::formats::{self, Format};
use emoface::output::{Output, PreviewOptions};
use emoface::preview::{self, Preview};

/// `--width` of a preview, checked before any work.
pub fn check_width(width: Option<u32>) -> Result<()> {
    match width {
        Some(w) if !(8..=4096).contains(&w) => {
            bail!("--width must be from 8 to 4096 pixels, got {w}")
        }
        _ => Ok(()),
    }
}

/// The output `-o` asks for (`-` is the reference format on standard output), checked before any work
/// so that a bad name, or an MP4 without ffmpeg, fails fast.
pub fn output_kind(path: &Path) -> Result<Output> {
    if path == Path::new("-") {
        return Ok(Output::Animation(Format::Reference));
    }
    let kind = Output::from_path(path)?;
    if kind == Output::Preview(Preview::FaceMp4) {
        preview::mp4::check_ffmpeg()?;
    }
    Ok(kind)
}

/// Write `anim` as `kind` to `path` (or the reference format to standard output for `-`).
pub fn write_output(
    anim: &Animation,
    speech: Option<&Speech>,
    path: &Path,
    kind: Output,
) -> Result<()> {
    if path == Path::new("-") {
        anim.check_finite()?;
        let format = match kind {
            Output::Animation(f) => f,
            _ => Format::Reference,
        };
        let mut out = std::io::stdout().lock();
        out.write_all(formats::to_string(anim, format).as_bytes())
            .and_then(|()| out.flush())
            .map_err(|e| anyhow::anyhow!("cannot write to standard output: {e}"))?;
    } else {
        kind.write(anim, speech, path, &PreviewOptions::default())?;
    }
    Ok(())
}
