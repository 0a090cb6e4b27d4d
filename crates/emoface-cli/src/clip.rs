//! `--max-clip-s` and reading a clip, for the commands that read speech.

use std::path::Path;

use anyhow::{Result, bail};
use clap::Args;
use emoface::audio::Speech;

/// How long a clip may be: reading stops there, with an error, before the rest is decoded.
#[derive(Args)]
pub struct ClipArgs {
    /// Longest clip accepted, in seconds; longer audio is refused as soon as that much has been
    /// decoded (an hour of animation takes about 1 GB while it is made).
    #[arg(long, default_value_t = emoface::audio::DEFAULT_MAX_CLIP_S, value_name = "SECONDS")]
    pub max_clip_s: f64,
}

/// Largest `--max-clip-s`: a day of audio.
const MAX_CLIP_S: f64 = 86_400.0;

impl ClipArgs {
    /// `--max-clip-s`, checked.
    pub fn limits(&self) -> Result<emoface::audio::DecodeLimits> {
        if !(self.max_clip_s > 0.0 && self.max_clip_s <= MAX_CLIP_S) {
            bail!(
                "--max-clip-s must be a number of seconds above 0 and at most {MAX_CLIP_S}, got {}",
                self.max_clip_s
            );
        }
        Ok(emoface::audio::DecodeLimits::max_s(self.max_clip_s))
    }

    /// Read a clip within `--max-clip-s`, warning on standard error when it was cut short.
    pub fn load(&self, path: &Path) -> Result<Speech> {
        load_warning(path, &self.limits()?)
    }
}

/// Read a clip, warning on standard error when it holds less than its header declares.
pub fn load_warning(path: &Path, limits: &emoface::audio::DecodeLimits) -> Result<Speech> {
    let speech = emoface::audio::load_with(path, limits)?;
    if let Some(t) = speech.truncation() {
        eprintln!("warning: {}: {t}", path.display());
    }
    Ok(speech)
}
