//! Savitzky-Golay smoothing along time, as `scipy.signal.savgol_filter(x, window, order, mode="nearest")`.
//!
//! Each output frame is the value at the centre of the least-squares polynomial of degree `order` fitted
//! to the `window` frames around it. Past the ends the clip is extended by repeating its first and last
//! values (scipy's "nearest"), so a clip shorter than the window is filtered too, as scipy does for that
//! mode (only scipy's default mode "interp" refuses such clips).

use serde::{Deserialize, Serialize};

use super::PostError;
use crate::animation::Animation;
use crate::rig::CONTROL_COUNT;

/// Largest smoothing window, frames (4.25 s at 60 fps): smoothing costs `window` operations per value,
/// and a wider window only flattens speech motion away.
pub const MAX_WINDOW: usize = 255;

/// Window and polynomial order of the smoothing filter.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SavgolSettings {
    /// Frames in the window: odd, larger than `order`, at most [`MAX_WINDOW`]. Default 15.
    pub window: usize,
    /// Degree of the fitted polynomial. Default 3.
    pub order: usize,
}

impl Default for SavgolSettings {
    fn default() -> Self {
        Self {
            window: 15,
            order: 3,
        }
    }
}

impl SavgolSettings {
    /// Check that the filter is defined: an odd window larger than the order, and not wider than
    /// [`MAX_WINDOW`].
    pub fn validate(&self) -> Result<(), PostError> {
        if self.window > MAX_WINDOW {
            return Err(PostError::WindowTooLarge {
                window: self.window,
            });
        }
        if self.window.is_multiple_of(2) {
            return Err(PostError::EvenWindow {
                window: self.window,
            });
        }
        if self.window <= self.order {
            return Err(PostError::WindowTooSmall {
                window: self.window,
                order: self.order,
            });
        }
        Ok(())
    }
}

/// The `window` smoothing weights (what `scipy.signal.savgol_coeffs(window, order)` returns); they are
/// symmetric and sum to 1.
///
/// # Panics
/// If `window` is even or not larger than `order`; check user settings with [`SavgolSettings::validate`].
pub fn savgol_coefficients(window: usize, order: usize) -> Vec<f64> {
    assert!(
        window % 2 == 1 && window > order,
        "Savitzky-Golay needs an odd window larger than the order, got window {window}, order {order}"
    );
    let centre = window / 2;
    // Positions scaled into [-1, 1] keep the polynomial basis well conditioned for wide windows; the
    // smoothing weights do not depend on the scale.
    let scale = centre.max(1) as f64;
    let xs: Vec<f64> = (0..window)
        .map(|i| (i as f64 - centre as f64) / scale)
        .collect();

    // Orthonormal basis of the polynomials of degree <= order sampled on the window. Each new vector is x
    // times the previous one (better conditioned than raw powers), orthogonalised twice by modified
    // Gram-Schmidt so that rounding leaves no component along the earlier ones.
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(order + 1);
    for _ in 0..=order {
        let mut v: Vec<f64> = match basis.last() {
            None => vec![1.0; window],
            Some(prev) => xs.iter().zip(prev).map(|(x, p)| x * p).collect(),
        };
        for _ in 0..2 {
            for q in &basis {
                let d = dot(q, &v);
                v.iter_mut().zip(q).for_each(|(a, b)| *a -= d * b);
            }
        }
        // Never zero: fewer degrees than points keep the sampled polynomials independent.
        let norm = dot(&v, &v).sqrt();
        v.iter_mut().for_each(|a| *a /= norm);
        basis.push(v);
    }

    // The fitted value at the centre is row `centre` of the projection Q Q^T onto that basis.
    (0..window)
        .map(|i| basis.iter().map(|q| q[centre] * q[i]).sum())
        .collect()
}

/// Smooth one signal like `scipy.signal.savgol_filter(x, window, order, mode="nearest")`, computed in f64.
///
/// # Panics
/// If `window` is even or not larger than `order`; check user settings with [`SavgolSettings::validate`].
pub fn savgol_filter(x: &[f32], window: usize, order: usize) -> Vec<f32> {
    convolve_nearest(x, &savgol_coefficients(window, order))
}

/// Smooth every one of the 174 channels of `anim` along time.
pub fn smooth(anim: &mut Animation, settings: &SavgolSettings) -> Result<(), PostError> {
    settings.validate()?;
    if anim.is_empty() {
        return Ok(());
    }
    let coefficients = savgol_coefficients(settings.window, settings.order);
    for column in 0..CONTROL_COUNT {
        let smoothed = convolve_nearest(&anim.channel(column), &coefficients);
        anim.set_channel(column, &smoothed);
    }
    Ok(())
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Weighted sum of the window around each frame, indices past the ends clamped to the edge frames. The
/// weights are symmetric, so convolution and correlation agree.
fn convolve_nearest(x: &[f32], coefficients: &[f64]) -> Vec<f32> {
    let Some(last) = x.len().checked_sub(1) else {
        return Vec::new();
    };
    let half = coefficients.len() / 2;
    (0..x.len())
        .map(|i| smooth_point(coefficients, |j| x[(i + j).saturating_sub(half).min(last)]))
        .collect()
}

/// One smoothed value: the weighted sum of the window, `x(j)` being its `j`-th value. Offline and
/// streaming smoothing both go through here, so they agree bit for bit.
pub(super) fn smooth_point(coefficients: &[f64], x: impl Fn(usize) -> f32) -> f32 {
    let sum: f64 = coefficients
        .iter()
        .enumerate()
        .map(|(j, c)| c * f64::from(x(j)))
        .sum();
    sum as f32
}
