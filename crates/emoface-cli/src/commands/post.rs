//! `emoface post`: the post-processing on an animation file.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use emoface::formats;

use crate::output::{output_kind, write_output};
use crate::post_args::PostArgs;

#[derive(Args)]
pub struct PostCommandArgs {
    /// Animation file to process (.txt, .csv or .json).
    input: PathBuf,
    /// Output file: .txt, .csv, .json (animation), .anim, .atom, .py, .ue.csv, .arkit.csv,
    /// .arkit.json (exports), .png, .gif, .mp4, .html (previews), or - for the reference format on
    /// standard output.
    #[arg(short, long, value_name = "OUT")]
    output: PathBuf,
    #[command(flatten)]
    post: PostArgs,
}

pub fn run(args: PostCommandArgs) -> Result<()> {
    let format = output_kind(&args.output)?;
    let settings = args.post.settings()?;
    let mut anim = formats::read_file(&args.input)?;
    emoface::post::apply(&mut anim, &settings)?;
    write_output(&anim, None, &args.output, format)
}
