//! Blink rates and the log-normal fit that the blink controller draws from.
//!
//! An interval of `n` frames at `fps` is a rate of `60 * fps / n` blinks per minute. Rates above the
//! maximum (the paper: 100) are dropped, not clamped: they are double detections or flutter, not an
//! unusually fast blinker. The fit is the maximum-likelihood log-normal: `mu` the mean and `sigma` the
//! population standard deviation of the log rates.

use std::path::Path;

use serde_json::Value;

use super::{BlinkStatsError, Result, parse_number, read_text};
use crate::post::{BlinkSettings, PostSettings};

/// Rates above this many blinks per minute are dropped before fitting (the paper's cut).
pub const DEFAULT_MAX_RATE: f64 = 100.0;

/// The fitted distribution and the rates it was fitted to.
#[derive(Clone, Debug, PartialEq)]
pub struct LogNormalFit {
    /// Mean of the log rate.
    pub mu: f64,
    /// Population standard deviation of the log rate.
    pub sigma: f64,
    /// The rates used, blinks per minute.
    pub rates: Vec<f64>,
    /// Rates dropped for being above `max_rate`.
    pub dropped: usize,
    pub max_rate: f64,
}

/// Blinks per minute of each interval (in frames, at `fps`).
pub fn rates_per_minute(intervals: &[f64], fps: f64) -> Result<Vec<f64>> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(BlinkStatsError::Input(format!(
            "the frame rate must be a positive number, got {fps}"
        )));
    }
    intervals
        .iter()
        .map(|&n| {
            if n.is_finite() && n > 0.0 {
                Ok(60.0 * fps / n)
            } else {
                Err(BlinkStatsError::Input(format!(
                    "an interval between blinks must be a positive number of frames, got {n}"
                )))
            }
        })
        .collect()
}

/// Fit the log-normal to the rates at or below `max_rate`; needs at least two different ones.
pub fn fit_log_normal(rates: &[f64], max_rate: f64) -> Result<LogNormalFit> {
    if !(max_rate.is_finite() && max_rate > 0.0) {
        return Err(BlinkStatsError::Input(format!(
            "the maximum rate must be a positive number, got {max_rate}"
        )));
    }
    if let Some(r) = rates.iter().find(|r| !(r.is_finite() && **r > 0.0)) {
        return Err(BlinkStatsError::Input(format!(
            "blink rates must be positive numbers, got {r}"
        )));
    }
    let kept: Vec<f64> = rates.iter().copied().filter(|&r| r <= max_rate).collect();
    if kept.len() < 2 {
        return Err(BlinkStatsError::Input(format!(
            "a fit needs at least 2 blink rates at or below {max_rate} per minute, got {} (of {})",
            kept.len(),
            rates.len()
        )));
    }
    let n = kept.len() as f64;
    let mu = kept.iter().map(|r| r.ln()).sum::<f64>() / n;
    let sigma = (kept.iter().map(|r| (r.ln() - mu).powi(2)).sum::<f64>() / n).sqrt();
    if sigma == 0.0 {
        return Err(BlinkStatsError::Input(format!(
            "all {} blink rates are equal ({} per minute): a log-normal needs some spread",
            kept.len(),
            kept[0]
        )));
    }
    Ok(LogNormalFit {
        mu,
        sigma,
        dropped: rates.len() - kept.len(),
        rates: kept,
        max_rate,
    })
}

/// Density of LogNormal(mu, sigma) at `x` (0 for `x <= 0`).
pub fn log_normal_pdf(x: f64, mu: f64, sigma: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let z = (x.ln() - mu) / sigma;
    (-0.5 * z * z).exp() / (x * sigma * (2.0 * std::f64::consts::PI).sqrt())
}

/// Read intervals between blinks, in frames: numbers separated by newlines, commas or whitespace;
/// blank lines and lines starting with `#` are skipped.
pub fn read_intervals(path: &Path) -> Result<Vec<f64>> {
    let text = read_text(path)?;
    let mut intervals = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        if raw.trim_start().starts_with('#') {
            continue;
        }
        let fields = raw
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|f| !f.is_empty());
        for (k, field) in fields.enumerate() {
            let n = parse_number(field, path, line, k + 1, "interval")?;
            if !(n.is_finite() && n > 0.0) {
                return Err(BlinkStatsError::Parse {
                    path: path.to_path_buf(),
                    line,
                    column: Some(k + 1),
                    problem: format!(
                        "interval: expected a positive number of frames, found '{}'",
                        field.trim()
                    ),
                });
            }
            intervals.push(n);
        }
    }
    if intervals.is_empty() {
        return Err(BlinkStatsError::Invalid {
            path: path.to_path_buf(),
            problem: "empty file: no intervals".into(),
        });
    }
    Ok(intervals)
}

/// Post-processing settings that draw blinks from the fit: the defaults, with the fit's mu and sigma and
/// its rate cap as the blink clamp's maximum.
pub fn post_settings(fit: &LogNormalFit) -> Result<PostSettings> {
    let settings = PostSettings {
        blink: Some(BlinkSettings {
            mu: fit.mu,
            sigma: fit.sigma,
            max_rate: fit.max_rate,
            ..BlinkSettings::default()
        }),
        ..PostSettings::default()
    };
    settings.validate()?;
    Ok(settings)
}

/// The settings file `emoface animate` and `emoface post` read with `--post-settings`. It names only what
/// differs from the defaults, `{"blink": {"mu": ..., "sigma": ...}}`, so that it keeps meaning "these
/// blinks" if other defaults change.
pub fn post_settings_json(fit: &LogNormalFit) -> Result<String> {
    let to_value = |s: &PostSettings| {
        serde_json::to_value(s).map_err(|e| BlinkStatsError::Input(format!("settings: {e}")))
    };
    let value = to_value(&post_settings(fit)?)?;
    let changed = changed_fields(value, &to_value(&PostSettings::default())?)
        .unwrap_or_else(|| Value::Object(Default::default()));
    // A tree of plain JSON values always prints.
    Ok(serde_json::to_string_pretty(&changed).unwrap_or_default() + "\n")
}

/// Write [`post_settings_json`] to `path`, atomically.
pub fn write_post_settings(path: &Path, fit: &LogNormalFit) -> Result<()> {
    crate::output::formats::write_atomically(path, post_settings_json(fit)?.as_bytes())?;
    Ok(())
}

/// The parts of `value` that differ from `default`: objects key by key, anything else as a whole.
fn changed_fields(value: Value, default: &Value) -> Option<Value> {
    match (value, default) {
        (Value::Object(map), Value::Object(defaults)) => {
            let diff: serde_json::Map<String, Value> = map
                .into_iter()
                .filter_map(|(k, v)| match defaults.get(&k) {
                    Some(d) => changed_fields(v, d).map(|v| (k, v)),
                    None => Some((k, v)),
                })
                .collect();
            (!diff.is_empty()).then_some(Value::Object(diff))
        }
        (v, d) => (v != *d).then_some(v),
    }
}
