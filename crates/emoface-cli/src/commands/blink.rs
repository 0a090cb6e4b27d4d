//! `emoface blink`: measure blinks in face-landmark tracks and fit the blink controller's distribution.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use emoface::blink_stats::{
    self, DEFAULT_MAX_RATE, DEFAULT_MIN_CLOSED, DEFAULT_MIN_CONFIDENCE, DEFAULT_THRESHOLD,
    EyeClosure, LandmarkFormat, LandmarkTrack, ReadOptions, SvmModel, SvmParams,
};

/// Blink statistics, as in the EmoFace paper: eye aspect ratio (EAR) from 68-point face landmarks, a
/// linear SVM (or a plain threshold) for closed frames, blinks of at least 3 closed frames, and a
/// log-normal fit of blinks per minute.
#[derive(Subcommand, Debug)]
pub enum BlinkCommand {
    /// Train the closed-eye classifier: a linear SVM over 7-frame EAR windows.
    ///
    /// Each input has one bracketed list of 7 EARs (frames t-3..t+3, labelling frame t) a line, e.g.
    /// `[0.28, 0.29, 0.27, 0.12, 0.25, 0.3, 0.31]`. The result equals scikit-learn's
    /// SVC(kernel="linear", C) and is written as a small JSON model for `fit --svm` and `detect --svm`:
    /// `emoface blink train --open open.txt --closed closed.txt -o model.json`.
    Train(TrainArgs),
    /// Fit the blink-rate log-normal from landmark tracks, or from intervals between blinks.
    ///
    /// Intervals (frames between blink onsets) become rates, 60 * fps / n blinks per minute; rates
    /// above --max-rate are dropped; mu and sigma are the mean and population standard deviation of
    /// the log rates. `-o` writes them as a post-processing settings file for
    /// `emoface animate --post-settings FILE`; `--plot` draws the histogram with the fitted density.
    /// `emoface blink fit video1.csv video2.csv --svm model.json -o blink.json --plot hist.png`, or
    /// `emoface blink fit --intervals intervals.txt --fps 30`.
    Fit(FitArgs),
    /// Per-frame table of one landmark track: EAR of each eye and their mean, the classifier score
    /// (positive for closed), closed (1/0) and the blink number, as CSV.
    ///
    /// Empty fields are values a frame does not have (no face, too near a gap or an end for the SVM's
    /// window, not in a blink).
    Detect(DetectArgs),
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Windows of open eyes.
    #[arg(long, value_name = "FILE")]
    open: PathBuf,
    /// Windows of closed eyes.
    #[arg(long, value_name = "FILE")]
    closed: PathBuf,
    /// Model file to write (JSON).
    #[arg(short, long, value_name = "MODEL")]
    output: PathBuf,
    /// Penalty of margin violations (scikit-learn's C).
    #[arg(short = 'C', long = "c", default_value_t = SvmParams::default().c, value_name = "C")]
    c: f64,
    /// Solver stopping tolerance (scikit-learn's tol).
    #[arg(long, default_value_t = SvmParams::default().tol)]
    tol: f64,
}

#[derive(Args, Debug)]
pub struct FitArgs {
    /// Landmark tracks, one file per video (OpenFace 2.x CSV, or 136 numbers a line in dlib order).
    #[arg(value_name = "LANDMARKS", required_unless_present = "intervals")]
    landmarks: Vec<PathBuf>,
    /// Fit a list of intervals between blinks, in frames (one a line), instead of landmark tracks.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["landmarks", "svm", "threshold"])]
    intervals: Option<PathBuf>,
    /// Frame rate of the tracks or intervals; for OpenFace tracks it defaults to what the timestamps
    /// say.
    #[arg(long)]
    fps: Option<f64>,
    /// Drop rates above this many blinks per minute before fitting; also the settings' rate clamp.
    #[arg(long, default_value_t = DEFAULT_MAX_RATE, value_name = "RATE")]
    max_rate: f64,
    /// Write the fit as a post-processing settings file (JSON); - writes it to standard output (and the
    /// summary to standard error).
    #[arg(short, long, value_name = "SETTINGS")]
    output: Option<PathBuf>,
    /// Draw the rate histogram with the fitted density (PNG).
    #[arg(long, value_name = "PNG")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    detector: DetectorArgs,
}

#[derive(Args, Debug)]
pub struct DetectArgs {
    /// Landmark track (OpenFace 2.x CSV, or 136 numbers a line in dlib order).
    #[arg(value_name = "LANDMARKS")]
    landmarks: PathBuf,
    /// Frame rate, for the time column when the file has no timestamps.
    #[arg(long)]
    fps: Option<f64>,
    /// Table file to write (CSV); standard output without it or with -.
    #[arg(short, long, value_name = "CSV")]
    output: Option<PathBuf>,
    #[command(flatten)]
    detector: DetectorArgs,
}

/// How landmark files are read and closed frames found.
#[derive(Args, Debug)]
#[command(next_help_heading = "Detection")]
pub struct DetectorArgs {
    /// Closed-eye SVM model from `emoface blink train`; without it, the --threshold rule is used.
    #[arg(long, value_name = "MODEL", conflicts_with = "threshold")]
    svm: Option<PathBuf>,
    /// EAR below which a frame is closed, when no --svm is given [default: 0.2].
    #[arg(long, value_name = "EAR")]
    threshold: Option<f64>,
    /// Consecutive closed frames that make a blink.
    #[arg(long, default_value_t = DEFAULT_MIN_CLOSED, value_name = "FRAMES")]
    min_closed: usize,
    /// Landmark file format.
    #[arg(long, value_enum, default_value_t = FormatArg::Auto)]
    format: FormatArg,
    /// OpenFace rows with a lower confidence are frames without a face.
    #[arg(long, default_value_t = DEFAULT_MIN_CONFIDENCE, value_name = "C")]
    min_confidence: f64,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum FormatArg {
    /// OpenFace when the first row names OpenFace columns (x_0, frame, confidence, success, AU01_r,
    /// ...), plain otherwise.
    Auto,
    /// OpenFace 2.x CSV (header with frame, timestamp, confidence, success, x_0..x_67, y_0..y_67).
    Openface,
    /// No header; 136 numbers a line: x0,y0,x1,y1,...,x67,y67 (dlib order); a row of nan is no face.
    Plain,
}

impl DetectorArgs {
    fn read_options(&self) -> ReadOptions {
        ReadOptions {
            format: match self.format {
                FormatArg::Auto => LandmarkFormat::Auto,
                FormatArg::Openface => LandmarkFormat::OpenFace,
                FormatArg::Plain => LandmarkFormat::Plain,
            },
            min_confidence: self.min_confidence,
        }
    }

    fn closure(&self) -> Result<EyeClosure> {
        Ok(match &self.svm {
            Some(path) => EyeClosure::Svm(SvmModel::load(path)?.svm()),
            None => EyeClosure::Threshold(self.threshold.unwrap_or(DEFAULT_THRESHOLD)),
        })
    }
}

/// Run one `emoface blink` command.
pub fn run(cmd: BlinkCommand) -> Result<()> {
    match cmd {
        BlinkCommand::Train(args) => train(args),
        BlinkCommand::Fit(args) => fit(args),
        BlinkCommand::Detect(args) => detect(args),
    }
}

fn train(args: TrainArgs) -> Result<()> {
    let open = blink_stats::read_windows(&args.open)?;
    let closed = blink_stats::read_windows(&args.closed)?;
    let params = SvmParams {
        c: args.c,
        tol: args.tol,
        ..SvmParams::default()
    };
    let (model, report) = blink_stats::train(&open, &closed, &params)?;
    if !report.converged {
        eprintln!(
            "warning: the solver stopped at its iteration limit ({}) before reaching tol {}",
            report.iterations, args.tol
        );
    }
    model.save(&args.output)?;
    let coef: Vec<String> = model.coef.iter().map(|c| format!("{c:.4}")).collect();
    println!(
        "trained on {} open and {} closed windows (C = {}): training accuracy {:.4}",
        open.len(),
        closed.len(),
        args.c,
        model.training_accuracy
    );
    println!("coef {}; intercept {:.4}", coef.join(", "), model.intercept);
    println!(
        "{} iterations, {} + {} support vectors (open + closed)",
        report.iterations, report.support_vectors[0], report.support_vectors[1]
    );
    eprintln!("wrote {}", args.output.display());
    Ok(())
}

/// `-` names standard output.
fn is_stdout(path: &Path) -> bool {
    path == Path::new("-")
}

fn print_stdout(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())
        .and_then(|()| out.flush())
        .context("cannot write to standard output")
}

/// Frame rate of a track: --fps, else its timestamps. Warns when the two disagree.
fn track_fps(track: &LandmarkTrack, path: &Path, fps: Option<f64>) -> Result<f64> {
    let from_file = track.fps_from_timestamps();
    match (fps, from_file) {
        (Some(given), Some(found)) => {
            if (given - found).abs() > 0.01 * given {
                eprintln!(
                    "warning: {}: timestamps say {found:.3} fps, using --fps {given}",
                    path.display()
                );
            }
            Ok(given)
        }
        (Some(given), None) => Ok(given),
        (None, Some(found)) => Ok(found),
        (None, None) => bail!(
            "{}: the file has no timestamps: give the frame rate with --fps",
            path.display()
        ),
    }
}

fn fit(args: FitArgs) -> Result<()> {
    // With the settings on standard output, the summary must not mix into them.
    let settings_to_stdout = args.output.as_deref().is_some_and(is_stdout);
    let say = |line: String| {
        if settings_to_stdout {
            eprintln!("{line}");
        } else {
            println!("{line}");
        }
    };
    let rates = match &args.intervals {
        Some(path) => {
            let Some(fps) = args.fps else {
                bail!("--intervals needs the frame rate they were counted at: give --fps");
            };
            let intervals = blink_stats::read_intervals(path)?;
            println!(
                "{}: {} intervals at {fps} fps",
                path.display(),
                intervals.len()
            );
            blink_stats::rates_per_minute(&intervals, fps)?
        }
        None => {
            let options = args.detector.read_options();
            let closure = args.detector.closure()?;
            let mut rates = Vec::new();
            for path in &args.landmarks {
                let track = blink_stats::read_landmarks(path, &options)?;
                let fps = track_fps(&track, path, args.fps)?;
                let found = blink_stats::detect_blinks(&track, &closure, args.detector.min_closed)
                    .with_context(|| path.display().to_string())?;
                say(format!(
                    "{}: {} frames ({} with a face, {} classified) at {fps:.3} fps: {} blinks, {} \
                     intervals",
                    path.display(),
                    track.frames.len(),
                    track.face_frames(),
                    found.classified_frames(),
                    found.blinks.len(),
                    found.intervals.len()
                ));
                let intervals: Vec<f64> = found.intervals.iter().map(|&n| n as f64).collect();
                rates.extend(blink_stats::rates_per_minute(&intervals, fps)?);
            }
            rates
        }
    };
    let fit = blink_stats::fit_log_normal(&rates, args.max_rate)?;
    say(format!(
        "log-normal fit of blinks per minute: mu = {:.4}, sigma = {:.4} ({} rates, {} above {} \
         dropped; median rate {:.1} per minute)",
        fit.mu,
        fit.sigma,
        fit.rates.len(),
        fit.dropped,
        fit.max_rate,
        fit.mu.exp()
    ));
    if let Some(path) = &args.output {
        if settings_to_stdout {
            print_stdout(&blink_stats::post_settings_json(&fit)?)?;
        } else {
            blink_stats::write_post_settings(path, &fit)?;
            eprintln!("wrote {}", path.display());
        }
    }
    if let Some(path) = &args.plot {
        blink_stats::write_rate_histogram(path, &fit)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

fn detect(args: DetectArgs) -> Result<()> {
    let track = blink_stats::read_landmarks(&args.landmarks, &args.detector.read_options())?;
    let closure = args.detector.closure()?;
    let found = blink_stats::detect_blinks(&track, &closure, args.detector.min_closed)
        .with_context(|| args.landmarks.display().to_string())?;
    let fps = args.fps.or_else(|| track.fps_from_timestamps());
    let table = found.to_csv(&track, fps);
    match &args.output {
        Some(path) if !is_stdout(path) => {
            emoface::formats::write_atomically(path, table.as_bytes())?
        }
        _ => print_stdout(&table)?,
    }
    eprintln!(
        "{}: {} frames, {} classified, {} blinks, {} intervals",
        args.landmarks.display(),
        track.frames.len(),
        found.classified_frames(),
        found.blinks.len(),
        found.intervals.len()
    );
    Ok(())
}
