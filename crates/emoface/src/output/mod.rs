//! Every kind of file emoface writes, chosen by the output file's name:
//!
//! | extension | [`Output`] |
//! |---|---|
//! | `.txt`, `.csv`, `.json` | animation formats ([`formats`]) |
//! | `.anim`, `.atom`, `.py`, `.ue.csv`, `.arkit.csv`, `.arkit.json` | exports ([`crate::exports`]) |
//! | `.png`, `.gif`, `.mp4`, `.html` | previews ([`crate::preview`]) |
//!
//! Double extensions are matched first, so `out.ue.csv` is the Unreal export and `out.csv` the CSV
//! animation format. Every file is written whole or not at all, through [`atomic`].

pub mod atomic;
pub mod formats;

use std::path::{Path, PathBuf};

use thiserror::Error;

use self::formats::Format;
use crate::animation::Animation;
use crate::audio::Speech;
use crate::error::Result;
use crate::exports::{self, Export};
#[cfg(feature = "preview")]
use crate::preview::{self, Preview};

/// What to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Output {
    /// An animation file.
    Animation(Format),
    /// A file for another tool.
    Export(Export),
    /// A picture, video or player.
    #[cfg(feature = "preview")]
    Preview(Preview),
}

/// Settings of the pictures ([`crate::output::Output`]'s previews; unused without the `preview`
/// feature).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PreviewOptions {
    /// Width of the face in GIF and MP4 previews, pixels (the height follows the face's proportions);
    /// `None` picks 360 for GIF, 720 for MP4.
    pub face_width: Option<u32>,
}

/// A file name whose extension names no output.
#[derive(Debug, Error)]
#[error(
    "{0}: cannot tell the output format from the file name; use .txt, .csv or .json (animation), .anim, .atom, .py, .ue.csv, .arkit.csv or .arkit.json (exports), or .png, .gif, .mp4 or .html (previews)"
)]
pub struct UnknownOutput(pub PathBuf);

impl Output {
    /// Every output extension, without dots, in documentation order.
    pub fn extensions() -> Vec<&'static str> {
        let formats = Format::ALL.iter().map(|f| f.extension());
        let exports = Export::ALL.iter().map(|e| e.extension());
        #[cfg(feature = "preview")]
        let previews = Preview::ALL.iter().map(|p| p.extension());
        #[cfg(not(feature = "preview"))]
        let previews = std::iter::empty();
        formats.chain(exports).chain(previews).collect()
    }

    /// The output a file name asks for.
    pub fn from_path(path: &Path) -> Result<Output, UnknownOutput> {
        if let Some(e) = Export::from_extension(path) {
            return Ok(Output::Export(e));
        }
        #[cfg(feature = "preview")]
        if let Some(p) = Preview::from_extension(path) {
            return Ok(Output::Preview(p));
        }
        Format::from_path(path)
            .map(Output::Animation)
            .map_err(|_| UnknownOutput(path.to_path_buf()))
    }

    /// The output's usual extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            Output::Animation(f) => f.extension(),
            Output::Export(e) => e.extension(),
            #[cfg(feature = "preview")]
            Output::Preview(p) => p.extension(),
        }
    }

    /// Write `anim` to `path`, atomically; previews show and play `speech` when given. A NaN or
    /// infinite value is refused, and nothing is written.
    pub fn write(
        self,
        anim: &Animation,
        speech: Option<&Speech>,
        path: &Path,
        options: &PreviewOptions,
    ) -> Result<()> {
        anim.check_finite()?;
        #[cfg(not(feature = "preview"))]
        let _ = (speech, options);
        match self {
            Output::Animation(f) => {
                formats::write_atomically(path, formats::to_string(anim, f).as_bytes())?
            }
            Output::Export(e) => {
                formats::write_atomically(path, exports::to_string(anim, e)?.as_bytes())?
            }
            #[cfg(feature = "preview")]
            Output::Preview(p) => preview::write_file(anim, speech, path, p, options)?,
        }
        Ok(())
    }
}
