//! `emoface batch`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use emoface::batch::{self, EngineSource, Manifest, RunOptions, Shard, Summary};
use emoface::engine::Engine;
use emoface::output::{Output, PreviewOptions};
use emoface::preview::{self, Preview};
use indicatif::{ProgressBar, ProgressStyle};

use crate::clip::ClipArgs;
use crate::engine::EngineSpec;
use crate::output::check_width;
use crate::post_args::PostArgs;

#[derive(Args)]
pub struct BatchArgs {
    /// Manifest: .csv with a header row (columns audio, emotion, timeline, output, model, formats,
    /// seed; only audio is required) or .jsonl with one object a line.
    manifest: PathBuf,
    /// Output folder; item outputs go to DIR/<output>.<extension>.
    #[arg(short, long, value_name = "DIR")]
    output: PathBuf,
    /// Worker threads [default: the available cores].
    #[arg(short, long, value_name = "N")]
    jobs: Option<usize>,
    /// Make only shard I of N (0-based: 0/4 .. 3/4); manifest item k belongs to shard k % N.
    /// `auto` takes I from JOB_COMPLETION_INDEX and N from JOB_COMPLETIONS: a pod of a Kubernetes
    /// Indexed Job (deploy/batch-job.yaml).
    #[arg(long, value_name = "I/N|auto")]
    shard: Option<String>,
    /// Formats of items whose manifest row names none: extensions, e.g. txt,anim,arkit.json.
    #[arg(long, default_value = "txt", value_name = "EXTS")]
    formats: String,
    /// Width of the face in GIF and MP4 outputs, pixels.
    #[arg(long, value_name = "PIXELS")]
    width: Option<u32>,
    /// Where the neural engine runs for rows with a model: cpu, or cuda (cuda:N for device N) in
    /// a build with `--features cuda`; each worker holds its own copy of a model there.
    #[arg(long, default_value = "cpu", value_name = "DEVICE")]
    device: String,
    #[command(flatten)]
    clip: ClipArgs,
    #[command(flatten)]
    post: PostArgs,
}

impl BatchArgs {
    /// `--device`, checked before any item runs.
    pub fn device(&self) -> Result<emoface_neural::Device> {
        Ok(emoface_neural::parse_device(&self.device)?)
    }
}

/// `emoface batch MANIFEST -o DIR`: runs the manifest, prints the summary, fails when an item failed.
pub fn batch(args: BatchArgs, engines: EngineSource<'_>) -> Result<()> {
    let default_formats = batch::parse_formats(&args.formats).map_err(anyhow::Error::msg)?;
    check_width(args.width)?;
    let max_clip_s = args.clip.limits()?.max_s;
    if default_formats.is_empty() {
        bail!("--formats names no format");
    }
    let shard = match &args.shard {
        Some(s) if s == "auto" => Shard::from_job(|name| std::env::var(name).ok())?,
        Some(s) => s.parse::<Shard>()?,
        None => Shard::ALL,
    };
    let jobs = match args.jobs {
        Some(0) => bail!("--jobs must be at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let manifest = Manifest::read(&args.manifest, &default_formats)?;
    let plan = batch::plan(&manifest, &args.output, shard)?;
    if plan.items.iter().any(|p| {
        p.outputs
            .iter()
            .any(|(k, _)| *k == Output::Preview(Preview::FaceMp4))
    }) {
        preview::mp4::check_ffmpeg()?;
    }
    let options = RunOptions {
        jobs,
        max_clip_s,
        post: args.post.settings()?,
        preview: PreviewOptions {
            face_width: args.width,
        },
    };
    let to_make = plan.items.iter().filter(|p| !p.is_done()).count();
    let bar = ProgressBar::new(to_make as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg} [{bar:40}] {pos}/{len} items, {elapsed} elapsed, ETA {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message("batch");
    bar.enable_steady_tick(Duration::from_millis(250));
    let progress = |p: batch::Progress| {
        bar.set_position(p.finished as u64);
        bar.set_message(format!(
            "{:.2} h of speech{}",
            p.audio_s / 3600.0,
            if p.failed > 0 {
                format!(", {} failed", p.failed)
            } else {
                String::new()
            }
        ));
    };
    let (summary, _) = batch::run(&plan, &options, engines, &progress)?;
    bar.finish_and_clear();
    report(&summary)
}

#[derive(Args)]
pub struct BatchSummaryArgs {
    /// The output folder the shards of a run wrote into (`emoface batch -o DIR --shard I/N`).
    #[arg(value_name = "DIR")]
    dir: PathBuf,
}

/// `emoface batch-summary DIR`: joins the shards' summaries into DIR/batch-summary.json and prints
/// it; fails when a shard's summary is missing or an item failed.
pub fn batch_summary(args: BatchSummaryArgs) -> Result<()> {
    let summary = Summary::merge_shards(&args.dir)?;
    let path = args.dir.join(Summary::file_name(Shard::ALL));
    let json = serde_json::to_string_pretty(&summary)?;
    emoface::output::atomic::write(&path, json.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    report(&summary)
}

/// Print a run's summary, and fail when an item failed.
fn report(summary: &Summary) -> Result<()> {
    print_summary(summary);
    if !summary.failed.is_empty() {
        bail!(
            "{} of {} items failed; the reasons are above and in {}",
            summary.failed.len(),
            summary.items,
            summary
                .out_dir
                .join(Summary::file_name(summary.shard))
                .display()
        );
    }
    Ok(())
}

fn print_summary(s: &Summary) {
    let shard = if s.shard == Shard::ALL {
        String::new()
    } else {
        format!(", shard {}/{}", s.shard.index, s.shard.count)
    };
    println!(
        "batch {} -> {} ({} of {} items{shard})",
        s.manifest.display(),
        s.out_dir.display(),
        s.items,
        s.manifest_items
    );
    println!("  done        {:>6}", s.done);
    println!("  skipped     {:>6}  (already complete)", s.skipped);
    println!("  failed      {:>6}", s.failed.len());
    println!(
        "  speech      {:>9.4} h ({:.1} s)",
        s.audio_hours,
        s.audio_hours * 3600.0
    );
    let plural = if s.jobs == 1 { "" } else { "s" };
    println!(
        "  wall time   {:>9.2} s on {} job{plural}",
        s.wall_s, s.jobs
    );
    println!(
        "  throughput  {:>9.1} audio hours per hour ({:.1}x real time), {:.2} items/s",
        s.audio_hours_per_hour, s.audio_hours_per_hour, s.items_per_s
    );
    if s.stale_files_removed > 0 {
        println!(
            "  cleaned     {:>6}  temporary files of runs that were killed",
            s.stale_files_removed
        );
    }
    for w in &s.warnings {
        println!("  warning: line {} ({}): {}", w.line, w.output, w.reason);
    }
    for f in &s.failed {
        println!("  failed: line {} ({}): {}", f.line, f.output, f.reason);
    }
    println!(
        "  summary:    {}",
        s.out_dir.join(Summary::file_name(s.shard)).display()
    );
}

/// Engines for `emoface batch`: the weights-free engine, or the neural one on `device` for rows
/// with a model (each worker loads a checkpoint once and keeps it for the rows that name it).
pub fn batch_engine(
    model: Option<&Path>,
    device: emoface_neural::Device,
) -> std::result::Result<Box<dyn Engine>, String> {
    match EngineSpec::new(model, device).build() {
        Ok(engine) => Ok(engine),
        Err(e) => Err(match model {
            None => e.to_string(),
            Some(path) => format!("{}: cannot load the neural engine: {e:#}", path.display()),
        }),
    }
}
