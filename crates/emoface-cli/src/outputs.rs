//! `emoface export`, `emoface preview` and `emoface batch`, and the output-file choice that `animate`
//! and `post` share with them.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Result, bail};
use clap::Args;
use emoface::Animation;
use emoface::audio::Speech;
use emoface::batch::{self, EngineSource, Manifest, RunOptions, Shard, Summary};
use emoface::engine::Engine;
use emoface::exports::Export;
use emoface::formats::{self, Format};
use emoface::output::Output;
use emoface::preview::{self, Preview, PreviewOptions};
use indicatif::{ProgressBar, ProgressStyle};

use crate::engine::EngineSpec;
use crate::post_args::PostArgs;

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

/// `--width` of a preview, checked before any work.
fn check_width(width: Option<u32>) -> Result<()> {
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
    #[arg(long, value_name = "I/N")]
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
    print_summary(&summary);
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
