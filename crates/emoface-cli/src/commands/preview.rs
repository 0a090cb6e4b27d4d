//! `emoface preview`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use emoface::formats;
use emoface::output::{Output, PreviewOptions};
use emoface::preview::{self, Preview};

use crate::clip::load_warning;
use crate::output::check_width;

#[derive(Args)]
pub struct PreviewArgs {
    /// Animation file (.txt, .csv or .json).
    input: PathBuf,
    /// The speech the animation was made from: shown as a waveform, and played by MP4 and HTML.
    #[arg(long, value_name = "AUDIO")]
    audio: Option<PathBuf>,
    /// Output: .png (curves over time), .gif or .mp4 (the animated face), .html (player).
    #[arg(short, long, value_name = "OUT")]
    output: PathBuf,
    /// Width of the face in GIF and MP4 previews, pixels [default: 360 for GIF, 720 for MP4].
    #[arg(long, value_name = "PIXELS")]
    width: Option<u32>,
}

/// `emoface preview IN [--audio A] -o OUT`.
pub fn preview(args: PreviewArgs) -> Result<()> {
    let kind = Preview::from_path(&args.output)?;
    check_width(args.width)?;
    if kind == Preview::FaceMp4 {
        preview::mp4::check_ffmpeg()?;
    }
    let anim = formats::read_file(&args.input)?;
    let speech = args
        .audio
        .as_deref()
        .map(|path| load_warning(path, &emoface::audio::DecodeLimits::default()))
        .transpose()?;
    if let Some(s) = &speech {
        let gap = s.duration_s() - anim.duration_s();
        if gap.abs() > 0.5 {
            eprintln!(
                "note: the audio is {:.2} s and the animation {:.2} s long; are they the same clip?",
                s.duration_s(),
                anim.duration_s()
            );
        }
    }
    let options = PreviewOptions {
        face_width: args.width,
    };
    Output::Preview(kind).write(&anim, speech.as_ref(), &args.output, &options)?;
    Ok(())
}
