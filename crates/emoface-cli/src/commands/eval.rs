//! `emoface eval`: one or more models side by side, on a dataset of the 174 controls (mean absolute
//! error) or on performance data with real curves (lip sync: jaw r, rounding r, lag, against the
//! loudness envelope's baseline).

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow, bail};
use clap::Args;
use emoface::Emotion;
use emoface::engine::Engine;
use emoface_train::lipsync::{self, DataKind};
use emoface_train::{Dataset, EvalReport, LipSyncReport, Performance, Scores};
use serde::Serialize;

use super::dataset::{clip_bar, duration};
use crate::engine::EngineSpec;

/// `--model` value that names the weights-free engine.
const ACOUSTIC: &str = "acoustic";

#[derive(Args)]
pub struct EvalArgs {
    /// Model to evaluate: an EmoFace checkpoint (.pth or .safetensors), a readout of the
    /// weights-free engine (.json, from `emoface fit-acoustic`), or `acoustic` for the weights-free
    /// engine as shipped (the default). Repeat to compare models side by side.
    #[arg(long, value_name = "MODEL")]
    model: Vec<PathBuf>,
    /// A dataset of the 174 controls: folder (WAV/ + VALID_CTR/) or manifest (.csv with audio,
    /// controls, emotion), as `emoface dataset check` takes. Or performance data, for lip sync: a
    /// performance manifest (.csv with audio, curves, set, jaw, rounding, or a folder with such a
    /// MANIFEST.csv) or a Live Link Face take (the app's .csv, which starts with `Timecode,`).
    #[arg(long, value_name = "DATA")]
    data: PathBuf,
    /// The audio of a Live Link Face take (default: the file beside the take with its name and the
    /// extension .wav, .mov, .m4a, .mp4, .flac, .mp3 or .ogg).
    #[arg(long, value_name = "AUDIO")]
    audio: Option<PathBuf>,
    /// Also write the results as JSON to this file (`-` for standard output instead of the table).
    #[arg(long, value_name = "OUT.json")]
    json: Option<PathBuf>,
}

/// The JSON document `--json` writes.
#[derive(Serialize)]
struct EvalJson<'a> {
    data: &'a Path,
    clips: usize,
    /// Labelled frames (the same for every model).
    frames: usize,
    /// How the figures are computed, so the file says it without the README.
    metric: &'static str,
    models: Vec<ModelJson<'a>>,
}

#[derive(Serialize)]
struct ModelJson<'a> {
    model: String,
    #[serde(flatten)]
    report: &'a EvalReport,
}

const METRIC: &str = "mean absolute error of the engine's raw output (before smoothing, blinks and \
                      gaze) against the labels, pooled over all labelled frames of all clips and all \
                      columns of the region (full 174, mouth 117, eye 35)";

pub fn eval(args: EvalArgs) -> Result<()> {
    let models = if args.model.is_empty() {
        vec![PathBuf::from(ACOUSTIC)]
    } else {
        args.model.clone()
    };
    let kind = lipsync::detect(&args.data)?;
    if args.audio.is_some() && kind != DataKind::Take {
        bail!(
            "{}: --audio is for a Live Link Face take, and this is not one (a take's CSV starts \
             with Timecode,)",
            args.data.display()
        );
    }
    match kind {
        DataKind::Dataset => eval_dataset(&args, &models),
        DataKind::Performance(manifest) => eval_lip_sync(
            &args,
            &models,
            Performance::open_manifest(&manifest)?,
            "manifest",
        ),
        DataKind::Take => {
            let take =
                Performance::open_take(&args.data, args.audio.as_deref()).map_err(|e| match e {
                    emoface_train::Error::TakeAudio { .. } => anyhow!("{e} with --audio"),
                    e => e.into(),
                })?;
            eval_lip_sync(&args, &models, take, "take")
        }
    }
}

/// The engines of the `--model`s, in order.
/// Load `models`, then run `evaluate` on them over `clips` clips under a progress bar `doing`,
/// which is cleared before any error is printed, so that the error line stands alone.
fn measure<T>(
    models: &[PathBuf],
    clips: usize,
    doing: &str,
    evaluate: impl FnOnce(&[&dyn Engine], &mut dyn FnMut(usize, usize)) -> T,
) -> Result<T> {
    let engines: Vec<Box<dyn Engine>> = models.iter().map(|m| engine(m)).collect::<Result<_>>()?;
    let bar = clip_bar(clips, format!("{doing} {} model(s)", engines.len()));
    let engine_refs: Vec<&dyn Engine> = engines.iter().map(|e| e.as_ref()).collect();
    let result = evaluate(&engine_refs, &mut |done, _| bar.set_position(done as u64));
    bar.finish_and_clear();
    Ok(result)
}

/// Write `doc` as JSON to `--json`'s file, and either the table or (for `--json -`) the JSON to
/// standard output.
fn emit<T: Serialize>(
    json: Option<&Path>,
    doc: &T,
    table: impl FnOnce(&mut dyn std::io::Write) -> Result<()>,
) -> Result<()> {
    let to_stdout = json == Some(Path::new("-"));
    if let Some(path) = json.filter(|_| !to_stdout) {
        let mut text = serde_json::to_string_pretty(doc)?;
        text.push('\n');
        emoface::formats::write_atomically(path, text.as_bytes())?;
    }
    let mut out = std::io::stdout().lock();
    if to_stdout {
        serde_json::to_writer_pretty(&mut out, doc)?;
        writeln!(out)?;
    } else {
        table(&mut out)?;
    }
    out.flush()?;
    Ok(())
}

/// MAE against a dataset's 174 controls.
fn eval_dataset(args: &EvalArgs, models: &[PathBuf]) -> Result<()> {
    // The listing is cheap and a model can take seconds to load: a bad data path fails first.
    let dataset = Dataset::open(&args.data)?;
    let result = measure(
        models,
        dataset.clips.len(),
        "evaluating",
        |engines, progress| emoface_train::evaluate(&dataset, engines, progress),
    )?;
    let reports = result.map_err(|e| match e {
        emoface_train::Error::Invalid { .. } => anyhow!(
            "{e}; `emoface dataset check {}` lists them all",
            args.data.display()
        ),
        e => e.into(),
    })?;
    let labels: Vec<String> = models.iter().map(|m| m.display().to_string()).collect();
    let frames = reports.first().map_or(0, |r| r.overall.frames);
    let doc = EvalJson {
        data: &args.data,
        clips: dataset.clips.len(),
        frames,
        metric: METRIC,
        models: labels
            .iter()
            .zip(&reports)
            .map(|(model, report)| ModelJson {
                model: model.clone(),
                report,
            })
            .collect(),
    };
    emit(args.json.as_deref(), &doc, |out| {
        write_table(out, &doc, &labels, &reports)
    })
}

/// The weights-free engine for `acoustic`, the neural engine of a checkpoint otherwise.
fn engine(model: &Path) -> Result<Box<dyn Engine>> {
    let checkpoint = (model != Path::new(ACOUSTIC)).then_some(model);
    Ok(EngineSpec::new(checkpoint, emoface_neural::Device::Cpu).build()?)
}

fn write_table(
    out: &mut dyn std::io::Write,
    doc: &EvalJson<'_>,
    labels: &[String],
    reports: &[EvalReport],
) -> Result<()> {
    const CELL: usize = 9;
    const GROUP: usize = 3 * CELL + 2;
    writeln!(
        out,
        "data {} ({} clips, {} labelled frames, {})",
        doc.data.display(),
        doc.clips,
        doc.frames,
        duration(doc.frames as f64 / f64::from(emoface::FPS))
    )?;
    writeln!(
        out,
        "MAE before post-processing, pooled over every labelled frame and column of a region\n"
    )?;
    write!(out, "{:<10} {:>6}", "", "")?;
    for label in labels {
        write!(out, " | {:<GROUP$}", shorten(label, GROUP))?;
    }
    writeln!(out)?;
    write!(out, "{:<10} {:>6}", "emotion", "clips")?;
    for _ in labels {
        write!(
            out,
            " | {:>CELL$} {:>CELL$} {:>CELL$}",
            "full", "mouth", "eye"
        )?;
    }
    writeln!(out)?;
    let row = |out: &mut dyn std::io::Write, name: &str, scores: &[&Scores]| -> Result<()> {
        write!(
            out,
            "{name:<10} {:>6}",
            scores.first().map_or(0, |s| s.clips)
        )?;
        for s in scores {
            match s.mae {
                Some(m) => write!(
                    out,
                    " | {:>CELL$.5} {:>CELL$.5} {:>CELL$.5}",
                    m.full, m.mouth, m.eye
                )?,
                None => write!(out, " | {:>CELL$} {:>CELL$} {:>CELL$}", "-", "-", "-")?,
            }
        }
        writeln!(out)?;
        Ok(())
    };
    for emotion in Emotion::ALL {
        let scores: Option<Vec<&Scores>> = reports.iter().map(|r| r.emotion(emotion)).collect();
        if let Some(scores) = scores {
            row(out, emotion.name(), &scores)?;
        }
    }
    let overall: Vec<&Scores> = reports.iter().map(|r| &r.overall).collect();
    row(out, "all", &overall)?;
    Ok(())
}

/// A label cut from the left to fit a column, keeping the file name.
fn shorten(label: &str, width: usize) -> String {
    let chars: Vec<char> = label.chars().collect();
    if chars.len() <= width {
        return label.to_string();
    }
    let keep = width.saturating_sub(3);
    format!(
        "...{}",
        chars[chars.len() - keep..].iter().collect::<String>()
    )
}

/// The JSON document `--json` writes for performance data.
#[derive(Serialize)]
struct LipSyncJson<'a> {
    data: &'a Path,
    /// `manifest` or `take`.
    kind: &'static str,
    clips: usize,
    /// Curve frames of all clips.
    frames: usize,
    metric: &'static str,
    models: Vec<LipSyncModelJson<'a>>,
}

#[derive(Serialize)]
struct LipSyncModelJson<'a> {
    model: String,
    #[serde(flatten)]
    report: &'a LipSyncReport,
}

const LIP_SYNC_METRIC: &str = "each model's output for the clip's audio as `emoface animate AUDIO \
    --emotion neutral --no-blink --no-gaze` writes it (Savitzky-Golay smoothing on), interpolated \
    linearly from 60 fps to the curves' frame times: jaw_r is the Pearson r of \
    CTRL_C_jaw-translateY with the clip's jaw column; rounding_r that of the mean of the purse and \
    funnel controls with the mean of the clip's rounding columns; lag_ms the shift of the prediction \
    (-200..200 ms in 10 ms steps, positive: the prediction is early) that maximises jaw r, and \
    jaw_r_at_lag that r; envelope_r a baseline without any engine, the jaw r of the speech's \
    300-4000 Hz RMS level in dB (null where the audio is at 8 kHz or less, and then in its set). \
    An r is 0 where either signal is constant. Sets: means over their \
    clips weighted by curve frames. As the dev set's score.py";

/// Lip sync against performance data's real curves.
fn eval_lip_sync(
    args: &EvalArgs,
    models: &[PathBuf],
    data: Performance,
    kind: &'static str,
) -> Result<()> {
    let reports = measure(
        models,
        data.clips.len(),
        "measuring lip sync of",
        |engines, progress| lipsync::evaluate(&data, engines, progress),
    )??;
    let labels: Vec<String> = models.iter().map(|m| m.display().to_string()).collect();
    let doc = LipSyncJson {
        data: &args.data,
        kind,
        clips: data.clips.len(),
        frames: data.frames(),
        metric: LIP_SYNC_METRIC,
        models: labels
            .iter()
            .zip(&reports)
            .map(|(model, report)| LipSyncModelJson {
                model: model.clone(),
                report,
            })
            .collect(),
    };
    emit(args.json.as_deref(), &doc, |out| {
        write_lip_sync_table(out, &data, kind, &labels, &reports)
    })
}

/// One row of the lip-sync table: the envelope's jaw r, then each model's figures.
struct LipSyncRow<'a> {
    set: &'a str,
    clip: String,
    frames: usize,
    /// `None` where the audio's rate cannot hold the envelope's band.
    envelope_r: Option<f64>,
    /// Per model: jaw r, rounding r, lag in ms, r at lag.
    models: Vec<(f64, f64, f64, f64)>,
}

fn write_lip_sync_table(
    out: &mut dyn std::io::Write,
    data: &Performance,
    kind: &str,
    labels: &[String],
    reports: &[LipSyncReport],
) -> Result<()> {
    let seconds: f64 = data.clips.iter().map(|c| c.duration_s()).sum();
    writeln!(
        out,
        "data {} (performance {kind}: {} clips in {} sets, {} curve frames, {})",
        data.path.display(),
        data.clips.len(),
        data.sets().len(),
        data.frames(),
        duration(seconds)
    )?;
    writeln!(
        out,
        "lip sync against the real curves, each model as `animate --emotion neutral --no-blink --no-gaze`\n\
         envelope  jaw r of the speech's 300-4000 Hz loudness: a baseline that needs no model\n\
         jaw r     Pearson r of the model's jaw (CTRL_C_jaw-translateY) with the real jaw\n\
         vs env    jaw r minus the envelope's: above 0, the model follows the jaw better than loudness\n\
         rounding  Pearson r of the purse and funnel controls with the real lip rounding\n\
         lag ms    the delay of the model that maximises jaw r (+: its mouth moves too early)\n\
         r at lag  jaw r with that delay\n"
    )?;
    let mut rows: Vec<LipSyncRow> = Vec::new();
    for (i, clip) in reports
        .first()
        .map_or(&[][..], |r| &r.clips)
        .iter()
        .enumerate()
    {
        rows.push(LipSyncRow {
            set: &clip.set,
            clip: clip.clip.clone(),
            frames: clip.frames,
            envelope_r: clip.envelope_r,
            models: reports
                .iter()
                .map(|r| {
                    let c = &r.clips[i];
                    (c.jaw_r, c.rounding_r, f64::from(c.lag_ms), c.jaw_r_at_lag)
                })
                .collect(),
        });
    }
    let clip_rows = rows.len();
    for (i, set) in reports
        .first()
        .map_or(&[][..], |r| &r.sets)
        .iter()
        .enumerate()
    {
        rows.push(LipSyncRow {
            set: &set.set,
            clip: match set.clips {
                1 => "(1 clip)".to_string(),
                n => format!("({n} clips)"),
            },
            frames: set.frames,
            envelope_r: set.envelope_r,
            models: reports
                .iter()
                .map(|r| {
                    let s = &r.sets[i];
                    (s.jaw_r, s.rounding_r, s.lag_ms, s.jaw_r_at_lag)
                })
                .collect(),
        });
    }
    let set_w = rows.iter().map(|r| r.set.len()).max().unwrap_or(0).max(3);
    let clip_w = rows.iter().map(|r| r.clip.len()).max().unwrap_or(0).max(4);
    const GROUP: usize = 6 + 2 + 6 + 2 + 8 + 2 + 6 + 2 + 8;
    // The columns before the models': set, clip, frames, envelope.
    let lead = |set: &str, clip: &str, frames: &str, envelope: &str| {
        format!("{set:<set_w$}  {clip:<clip_w$}  {frames:>6}  {envelope:>8}")
    };
    let mut line = lead("", "", "", "envelope");
    for label in labels {
        line += &format!(" | {:<GROUP$}", shorten(label, GROUP));
    }
    writeln!(out, "{}", line.trim_end())?;
    let mut line = lead("set", "clip", "frames", "jaw r");
    for _ in labels {
        line += &format!(
            " | {:>6}  {:>6}  {:>8}  {:>6}  {:>8}",
            "jaw r", "vs env", "rounding", "lag ms", "r at lag"
        );
    }
    writeln!(out, "{line}")?;
    for (i, row) in rows.iter().enumerate() {
        if i == clip_rows {
            writeln!(out)?;
        }
        let mut line = lead(
            row.set,
            &row.clip,
            &row.frames.to_string(),
            &row.envelope_r
                .map_or("-".to_string(), |r| format!("{r:.3}")),
        );
        for &(jaw_r, rounding_r, lag_ms, at_lag) in &row.models {
            let vs_env = row
                .envelope_r
                .map_or("-".to_string(), |r| format!("{:+.3}", jaw_r - r));
            line += &format!(
                " | {jaw_r:>6.3}  {vs_env:>6}  {rounding_r:>8.3}  {lag_ms:>+6.0}  {at_lag:>8.3}"
            );
        }
        writeln!(out, "{line}")?;
    }
    if rows.iter().any(|r| r.envelope_r.is_none()) {
        let top_hz = lipsync::ENVELOPE_BAND_HZ[1];
        writeln!(
            out,
            "\n-: no envelope where the audio is at {} Hz or less (its band reaches {top_hz} Hz)",
            2.0 * top_hz
        )?;
    }
    Ok(())
}
