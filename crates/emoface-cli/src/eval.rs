//! `emoface eval`: mean absolute error of one or more models on a dataset, side by side.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow};
use clap::Args;
use emoface::Emotion;
use emoface::engine::{AcousticEngine, AcousticSettings, Engine};
use emoface_neural::LongAudio;
use emoface_train::{Dataset, EvalReport, Scores};
use serde::Serialize;

use crate::dataset::{clip_bar, duration};

/// `--model` value that names the weights-free engine.
const ACOUSTIC: &str = "acoustic";

#[derive(Args)]
pub struct EvalArgs {
    /// Model to evaluate: an EmoFace checkpoint (.pth or .safetensors), or `acoustic` for the
    /// weights-free engine (the default). Repeat to compare models side by side.
    #[arg(long, value_name = "MODEL")]
    model: Vec<PathBuf>,
    /// Dataset folder (WAV/ + VALID_CTR/) or manifest (.csv), as `emoface dataset check` takes.
    #[arg(long, value_name = "DATA")]
    data: PathBuf,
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
        args.model
    };
    // The listing is cheap and a model can take seconds to load: a bad data path fails first.
    let dataset = Dataset::open(&args.data)?;
    let engines = models
        .iter()
        .map(|m| engine(m))
        .collect::<Result<Vec<_>>>()?;
    let bar = clip_bar(
        dataset.clips.len(),
        format!("evaluating {} model(s)", engines.len()),
    );
    let engine_refs: Vec<&dyn Engine> = engines.iter().map(|e| e.as_ref()).collect();
    let result = emoface_train::evaluate(&dataset, &engine_refs, &mut |done, _| {
        bar.set_position(done as u64)
    });
    // Cleared before any error is printed, so the error line stands alone.
    bar.finish_and_clear();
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
    let to_stdout = args.json.as_deref() == Some(Path::new("-"));
    if let Some(path) = args.json.as_deref().filter(|_| !to_stdout) {
        let mut text = serde_json::to_string_pretty(&doc)?;
        text.push('\n');
        emoface::formats::write_atomically(path, text.as_bytes())?;
    }
    let mut out = std::io::stdout().lock();
    if to_stdout {
        serde_json::to_writer_pretty(&mut out, &doc)?;
        writeln!(out)?;
    } else {
        write_table(&mut out, &doc, &labels, &reports)?;
    }
    out.flush()?;
    Ok(())
}

/// The weights-free engine for `acoustic`, the neural engine of a checkpoint otherwise.
fn engine(model: &Path) -> Result<Box<dyn Engine>> {
    if model == Path::new(ACOUSTIC) {
        return Ok(Box::new(AcousticEngine::new(AcousticSettings::default())?));
    }
    crate::model::neural_engine(
        model,
        LongAudio::Auto,
        emoface_neural::Precision::F32,
        &emoface_neural::Device::Cpu,
    )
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
