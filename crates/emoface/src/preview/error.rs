//! The preview error, a leaf: the folder's modules import it, and it imports none of them.

use std::path::PathBuf;

use thiserror::Error;

use crate::output::formats::FormatError;

/// A problem making a preview.
#[derive(Debug, Error)]
pub enum PreviewError {
    #[error(
        "{0}: cannot tell the preview format from the file name; use .png, .gif, .mp4 or .html"
    )]
    UnknownExtension(PathBuf),
    #[error("the animation has no frames; there is nothing to preview")]
    Empty,
    #[error("a picture {width}x{height} pixels is out of range (8 to 4096 pixels wide)")]
    Size { width: u32, height: u32 },
    #[error("cannot draw the curves: {0}")]
    Plot(String),
    #[error("cannot encode the GIF: {0}")]
    Gif(String),
    #[error(
        "MP4 previews need ffmpeg, which is not installed or not on PATH; install it (e.g. `apt-get install ffmpeg`) or write a .gif or .html preview instead"
    )]
    NoFfmpeg,
    #[error("ffmpeg failed: {0}")]
    Ffmpeg(String),
    #[error(transparent)]
    Write(#[from] FormatError),
}
