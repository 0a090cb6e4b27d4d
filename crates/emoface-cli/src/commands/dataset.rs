//! `emoface dataset check`: validate a training/evaluation dataset and summarise it per emotion.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use emoface_train::{CheckReport, Dataset, EmotionSummary, SourceKind};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Check every clip of a dataset and print clips, duration and frames per emotion.
    ///
    /// DATA is a folder in the reference layout (DATA/WAV/<name>.wav with DATA/VALID_CTR/<name>.txt,
    /// the emotion from the first three letters of the name: ang, dis, fea, hap, neu, sad, sur) or a
    /// CSV manifest with a header and the columns audio, controls and (optionally) emotion. Every
    /// problem is listed with its file (and line): clips without their other file, unknown emotion
    /// prefixes, audio that does not decode, control files with wrong column counts, non-numbers or
    /// NaN, labels and audio more than one frame apart. The exit status is non-zero when there are
    /// problems.
    Check(CheckArgs),
}

#[derive(Args)]
pub struct CheckArgs {
    /// Dataset folder (WAV/ + VALID_CTR/) or manifest (.csv).
    data: PathBuf,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: DatasetCommand) -> Result<()> {
    match cmd {
        DatasetCommand::Check(args) => check(args),
    }
}

/// A progress bar over clips on standard error (hidden when it is not a terminal).
pub fn clip_bar(clips: usize, message: String) -> ProgressBar {
    let bar = ProgressBar::new(clips as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} clips ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(message);
    bar
}

fn check(args: CheckArgs) -> Result<()> {
    let dataset = Dataset::open(&args.data)?;
    let bar = clip_bar(dataset.clips.len(), "checking".into());
    let report = dataset.check_with_progress(&mut |done, _| bar.set_position(done as u64));
    bar.finish_and_clear();
    let mut out = std::io::stdout().lock();
    if args.json {
        serde_json::to_writer_pretty(&mut out, &report)?;
        writeln!(out)?;
    } else {
        write_table(&mut out, &report)?;
    }
    out.flush()?;
    if !report.is_ok() {
        bail!(
            "{}: {} problem(s) in {} clip(s) listed",
            report.path.display(),
            report.problems.len(),
            report.clips_listed
        );
    }
    Ok(())
}

/// `h:mm:ss.s`, as durations of recordings are usually given.
pub fn duration(seconds: f64) -> String {
    let tenths = (seconds * 10.0).round() as u64;
    let (h, rest) = (tenths / 36_000, tenths % 36_000);
    format!("{h}:{:02}:{:02}.{}", rest / 600, rest % 600 / 10, rest % 10)
}

fn write_table(out: &mut dyn std::io::Write, report: &CheckReport) -> Result<()> {
    let kind = match report.kind {
        SourceKind::Layout => "reference layout",
        SourceKind::Manifest => "manifest",
    };
    writeln!(out, "dataset {} ({kind})", report.path.display())?;
    writeln!(
        out,
        "{} clip(s) listed, {} without problems\n",
        report.clips_listed, report.total.clips
    )?;
    writeln!(
        out,
        "{:<10} {:>6} {:>12} {:>10}",
        "emotion", "clips", "duration", "frames"
    )?;
    let row = |out: &mut dyn std::io::Write, name: &str, s: &EmotionSummary| {
        writeln!(
            out,
            "{name:<10} {:>6} {:>12} {:>10}",
            s.clips,
            duration(s.duration_s),
            s.frames
        )
    };
    for s in &report.per_emotion {
        row(out, s.emotion.map_or("", |e| e.name()), s)?;
    }
    row(out, "total", &report.total)?;
    if !report.problems.is_empty() {
        writeln!(out, "\n{} problem(s):", report.problems.len())?;
        for p in &report.problems {
            writeln!(out, "  {}", p.message)?;
        }
    }
    Ok(())
}
