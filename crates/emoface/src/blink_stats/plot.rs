//! The paper's blink-rate figure ([`rate_histogram_png`]), drawn through [`crate::plot`].

use std::path::Path;

use plotters::prelude::*;

use super::Result;
use super::fit::{LogNormalFit, log_normal_pdf};
use crate::plot::{self, FONT};

/// Width of a histogram bin, blinks per minute...
const BIN_WIDTH: f64 = 5.0;
/// ...unless a high rate cap would make more bins than this; then they are wider.
const MAX_BINS: usize = 100;

/// Size of the blink-rate figure, pixels.
const HISTOGRAM_SIZE: (u32, u32) = (900, 560);

/// The paper's figure: histogram of the fitted rates, normalised to a density, with the fitted
/// log-normal's density over it.
pub fn rate_histogram_png(fit: &LogNormalFit) -> Result<Vec<u8>> {
    let bins = (fit.max_rate / BIN_WIDTH)
        .ceil()
        .clamp(1.0, MAX_BINS as f64) as usize;
    let bin_width = (fit.max_rate / bins as f64).max(BIN_WIDTH);
    let mut counts = vec![0usize; bins];
    for r in &fit.rates {
        // The top bin is closed on the right, so a rate of exactly max_rate is counted.
        counts[((r / bin_width) as usize).min(bins - 1)] += 1;
    }
    let scale = 1.0 / (fit.rates.len() as f64 * bin_width);
    let x_max = bins as f64 * bin_width;
    let curve: Vec<(f64, f64)> = (1..=400)
        .map(|k| {
            let x = x_max * k as f64 / 400.0;
            (x, log_normal_pdf(x, fit.mu, fit.sigma))
        })
        .collect();
    let y_max = counts
        .iter()
        .map(|&c| c as f64 * scale)
        .chain(curve.iter().map(|p| p.1))
        .fold(0.0, f64::max)
        * 1.12;

    let (width, height) = HISTOGRAM_SIZE;
    Ok(plot::render_png(width, height, |root| {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "Blink rate, log-normal fit: μ = {:.3}, σ = {:.3}",
                    fit.mu, fit.sigma
                ),
                (FONT, 26),
            )
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(0.0..x_max, 0.0..y_max)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_label_formatter(&|x| format!("{x:.0}"))
            .x_desc("blinks per minute")
            .y_desc("density")
            .axis_desc_style((FONT, 18))
            .label_style((FONT, 14))
            .draw()?;
        let bar = RGBColor(70, 130, 180);
        let bar_corners = |b: usize, c: usize| {
            let x0 = b as f64 * bin_width;
            [(x0, 0.0), (x0 + bin_width, c as f64 * scale)]
        };
        chart
            .draw_series(
                counts
                    .iter()
                    .enumerate()
                    .map(|(b, &c)| Rectangle::new(bar_corners(b, c), bar.mix(0.75).filled())),
            )?
            .label(format!(
                "rates (n = {}, {} above {} dropped)",
                fit.rates.len(),
                fit.dropped,
                fit.max_rate
            ))
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 16, y + 6)], bar.filled()));
        // White edges keep neighbouring bars apart.
        chart.draw_series(
            counts
                .iter()
                .enumerate()
                .map(|(b, &c)| Rectangle::new(bar_corners(b, c), WHITE.stroke_width(1))),
        )?;
        let line = RGBColor(200, 30, 30);
        chart
            .draw_series(LineSeries::new(curve, line.stroke_width(3)))?
            .label("log-normal density")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], line.stroke_width(3)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK.mix(0.4))
            .label_font((FONT, 15))
            .draw()?;
        Ok(())
    })?)
}

/// Write [`rate_histogram_png`] to `path`, atomically.
pub fn write_rate_histogram(path: &Path, fit: &LogNormalFit) -> Result<()> {
    crate::output::formats::write_atomically(path, &rate_histogram_png(fit)?)?;
    Ok(())
}
