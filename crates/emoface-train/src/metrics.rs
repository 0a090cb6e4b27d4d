//! What a training run reports: one JSON line per epoch (`metrics.jsonl`) and the loss curves as a
//! PNG (`loss.png`).
//!
//! A line: `{"epoch": 12, "steps": 288, "lr": 1e-05, "train_loss": 0.0123, "val_full": 0.041,
//! "val_mouth": 0.037, "val_eye": 0.057, "best": true, "elapsed_s": 81.2}` (the `val_*` fields only on
//! the epochs that were validated; `train_loss` is the mean MSE of the epoch's clips, each taken
//! before the optimizer step it contributed to). After a resume, the lines of epochs that were
//! redone are dropped first, so that every epoch has one line.

use std::io::Write as _;
use std::path::Path;

use emoface::plot::FONT;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::eval::Mae;

/// Size of the loss-curve figure, pixels.
const SIZE: (u32, u32) = (1000, 760);

/// A validation curve: its name, colour and the region it shows.
type Curve = (&'static str, RGBColor, fn(&Mae) -> f64);

/// One epoch of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 1-based.
    pub epoch: usize,
    /// Optimizer steps so far.
    pub steps: u64,
    /// The epoch's learning rate.
    pub lr: f64,
    pub train_loss: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_full: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_mouth: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_eye: Option<f64>,
    /// This epoch's validation was the best so far (and `best.safetensors` holds it).
    pub best: bool,
    /// Seconds since this process started (a resumed run starts again from 0).
    pub elapsed_s: f64,
}

impl EpochRecord {
    pub fn val(&self) -> Option<Mae> {
        Some(Mae {
            full: self.val_full?,
            mouth: self.val_mouth?,
            eye: self.val_eye?,
        })
    }
}

/// Append one line to the log.
pub fn append(path: &Path, record: &EpochRecord) -> Result<()> {
    let err = |source| Error::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut line = serde_json::to_string(record).map_err(|e| err(std::io::Error::other(e)))?;
    line.push('\n');
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(err)?;
    f.write_all(line.as_bytes()).map_err(err)?;
    f.flush().map_err(err)
}

/// The log's records of epochs `1..=epochs` (a line cut by a kill, or of a later epoch that a
/// resume redoes, is dropped), and the file rewritten to hold just those.
pub fn keep_until(path: &Path, epochs: usize) -> Result<Vec<EpochRecord>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(source) => {
            return Err(Error::Read {
                path: path.to_path_buf(),
                source,
            });
        }
    };
    let records: Vec<EpochRecord> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<EpochRecord>(l).ok())
        .filter(|r| r.epoch <= epochs)
        .collect();
    let mut out = String::new();
    for r in &records {
        out.push_str(&serde_json::to_string(r).unwrap_or_default());
        out.push('\n');
    }
    emoface::formats::write_atomically(path, out.as_bytes())?;
    Ok(records)
}

/// The loss curves: training MSE per epoch (log scale) above, validation MAE (full, mouth, eye) with
/// the trivial baseline's full-face MAE below.
pub fn loss_curve_png(history: &[EpochRecord], baseline: Option<&Mae>) -> Result<Vec<u8>> {
    let plot_err =
        |e: emoface::plot::PlotError| Error::Options(format!("cannot draw the plot: {e}"));
    let last = history.last().map_or(1, |r| r.epoch).max(2) as f64;
    let first = history.first().map_or(1, |r| r.epoch) as f64;
    let x_range = first..last;
    let losses: Vec<(f64, f64)> = history
        .iter()
        .filter(|r| r.train_loss.is_finite() && r.train_loss > 0.0)
        .map(|r| (r.epoch as f64, r.train_loss))
        .collect();
    let (lo, hi) = losses.iter().fold((f64::INFINITY, 0f64), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    let (lo, hi) = if losses.is_empty() {
        (1e-4, 1.0)
    } else {
        (lo / 1.5, (hi * 1.5).max(lo * 3.0))
    };
    let vals: Vec<(f64, Mae)> = history
        .iter()
        .filter_map(|r| Some((r.epoch as f64, r.val()?)))
        .collect();
    let v_max = vals
        .iter()
        .map(|(_, m)| m.full.max(m.mouth).max(m.eye))
        .chain(baseline.map(|b| b.full))
        .fold(0f64, f64::max)
        .max(1e-6)
        * 1.1;
    let (w, h) = SIZE;
    emoface::plot::render_png(w, h, |root| {
        root.fill(&WHITE)?;
        let (top, bottom) = root.split_vertically(h / 2);
        let mut chart = ChartBuilder::on(&top)
            .caption("Training loss (MSE over the 174 controls)", (FONT, 22))
            .margin(14)
            .x_label_area_size(36)
            .y_label_area_size(80)
            .build_cartesian_2d(x_range.clone(), (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.1e}"))
            .axis_desc_style((FONT, 15))
            .label_style((FONT, 13))
            .draw()?;
        let blue = RGBColor(40, 90, 180);
        chart.draw_series(LineSeries::new(losses, blue.stroke_width(2)))?;

        let mut chart = ChartBuilder::on(&bottom)
            .caption("Validation MAE", (FONT, 22))
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(x_range, 0.0..v_max)?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.3}"))
            .axis_desc_style((FONT, 15))
            .label_style((FONT, 13))
            .draw()?;
        let series: [Curve; 3] = [
            ("full face", RGBColor(30, 30, 30), |m| m.full),
            ("mouth", RGBColor(200, 60, 40), |m| m.mouth),
            ("eye", RGBColor(40, 140, 70), |m| m.eye),
        ];
        for (name, color, pick) in series {
            chart
                .draw_series(LineSeries::new(
                    vals.iter().map(|(e, m)| (*e, pick(m))),
                    color.stroke_width(2),
                ))?
                .label(name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        if let Some(b) = baseline {
            let grey = RGBColor(130, 130, 130);
            let (x0, x1) = (first, last);
            chart
                .draw_series(DashedLineSeries::new(
                    [(x0, b.full), (x1, b.full)],
                    8,
                    6,
                    grey.stroke_width(2),
                ))?
                .label("baseline (training-label mean), full face")
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], grey.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK.mix(0.4))
            .label_font((FONT, 14))
            .draw()?;
        Ok(())
    })
    .map_err(plot_err)
}

/// [`loss_curve_png`] written to `path`, atomically.
pub fn write_loss_curve(
    path: &Path,
    history: &[EpochRecord],
    baseline: Option<&Mae>,
) -> Result<()> {
    let png = loss_curve_png(history, baseline)?;
    emoface::formats::write_atomically(path, &png)?;
    Ok(())
}
