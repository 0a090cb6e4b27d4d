//! `emoface export`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use emoface::exports::Export;
use emoface::formats;
use emoface::output::{Output, PreviewOptions};

#[derive(Args)]
pub struct ExportArgs {
    /// Animation file to export (.txt, .csv or .json).
    input: PathBuf,
    /// Export format: maya-anim, maya-atom, maya-py, unreal, arkit-csv or arkit-json (or their
    /// extensions); by default OUT's extension tells.
    #[arg(long, value_name = "FORMAT")]
    to: Option<String>,
    /// Output file: .anim or .atom (Maya), .py (Maya script), .ue.csv (Unreal CurveTable), .arkit.csv
    /// (a Live Link Face take) or .arkit.json (ARKit blendshapes).
    #[arg(short, long, value_name = "OUT")]
    output: PathBuf,
}

/// `emoface export IN [--to FORMAT] -o OUT`.
pub fn export(args: ExportArgs) -> Result<()> {
    let export = match &args.to {
        Some(name) => Export::from_name(name)?,
        None => Export::from_path(&args.output)?,
    };
    let anim = formats::read_file(&args.input)?;
    Output::Export(export).write(&anim, None, &args.output, &PreviewOptions::default())?;
    Ok(())
}
