//! Weighted ridge regression on standardised inputs with an unpenalised intercept.
//!
//! With frame weights `w`, inputs standardised by their weighted mean and standard deviation
//! (`z = (x - mean) / sd`), the fit minimises `sum w (y - b - z . beta)^2 + lambda (sum w) |beta|^2`:
//! the penalty grows with the data, so `lambda` means the same for a short fit as for a long one.
//! The result is mapped back to the raw inputs (`y = x . weights + intercept`).

use nalgebra::{Cholesky, DMatrix, DVector};

/// Rows of inputs sharing one weight, with their targets.
pub struct Block<'a> {
    /// Row-major, `dims` values a row.
    pub inputs: &'a [f32],
    pub weight: f64,
    /// One slice per output, a value per row.
    pub targets: Vec<&'a [f64]>,
}

/// A fitted linear map of the raw inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear {
    pub weights: Vec<f64>,
    pub intercept: f64,
}

impl Linear {
    /// The prediction for one row of inputs.
    pub fn apply(&self, row: &[f32]) -> f64 {
        self.weights
            .iter()
            .zip(row)
            .map(|(w, &x)| w * f64::from(x))
            .sum::<f64>()
            + self.intercept
    }
}

/// Added to each standard deviation, so that an input that never varies gets a weight of 0.
const SD_FLOOR: f64 = 1e-6;

/// Why a fit has no solution.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RidgeError {
    #[error("nothing to fit: no rows with a positive weight")]
    Empty,
    #[error("the inputs or targets hold a value that is not a finite number")]
    NotFinite,
}

/// Fit one [`Linear`] per output on `blocks`, each row `dims` inputs wide.
pub fn fit(blocks: &[Block<'_>], dims: usize, lambda: f64) -> Result<Vec<Linear>, RidgeError> {
    let outputs = blocks.first().map_or(0, |b| b.targets.len());
    let rows = |b: &Block<'_>| b.inputs.len() / dims.max(1);
    let total: f64 = blocks.iter().map(|b| b.weight * rows(b) as f64).sum();
    if total.is_nan() || total <= 0.0 || dims == 0 {
        return Err(RidgeError::Empty);
    }
    // Weighted means of the inputs and the targets.
    let mut mean = DVector::<f64>::zeros(dims);
    let mut target_mean = vec![0.0; outputs];
    for b in blocks {
        for row in b.inputs.chunks_exact(dims) {
            for (m, &x) in mean.iter_mut().zip(row) {
                *m += b.weight * f64::from(x);
            }
        }
        for (m, t) in target_mean.iter_mut().zip(&b.targets) {
            *m += b.weight * t.iter().sum::<f64>();
        }
    }
    mean /= total;
    target_mean.iter_mut().for_each(|m| *m /= total);
    // Weighted Gram matrix of the centred inputs, and their products with the centred targets.
    let mut gram = DMatrix::<f64>::zeros(dims, dims);
    let mut cross = DMatrix::<f64>::zeros(dims, outputs);
    for b in blocks {
        let n = rows(b);
        let x = DMatrix::from_fn(n, dims, |i, j| f64::from(b.inputs[i * dims + j]) - mean[j]);
        let y = DMatrix::from_fn(n, outputs, |i, k| b.targets[k][i] - target_mean[k]);
        gram += b.weight * x.tr_mul(&x);
        cross += b.weight * x.tr_mul(&y);
    }
    if gram.iter().chain(cross.iter()).any(|v| !v.is_finite()) {
        return Err(RidgeError::NotFinite);
    }
    let sd = DVector::from_fn(dims, |j, _| (gram[(j, j)] / total).sqrt() + SD_FLOOR);
    // In standardised units: (Z'WZ + lambda W I) beta = Z'W y.
    let mut system = DMatrix::from_fn(dims, dims, |i, j| gram[(i, j)] / (sd[i] * sd[j]));
    for i in 0..dims {
        system[(i, i)] += lambda * total;
    }
    let rhs = DMatrix::from_fn(dims, outputs, |i, k| cross[(i, k)] / sd[i]);
    let beta = Cholesky::new(system)
        .ok_or(RidgeError::NotFinite)?
        .solve(&rhs);
    Ok((0..outputs)
        .map(|k| {
            let weights: Vec<f64> = (0..dims).map(|j| beta[(j, k)] / sd[j]).collect();
            let intercept = target_mean[k]
                - weights
                    .iter()
                    .zip(mean.iter())
                    .map(|(w, m)| w * m)
                    .sum::<f64>();
            Linear { weights, intercept }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_exact_linear_relation_comes_back_with_little_penalty() {
        // y = 2 x0 - x1 + 3, on rows where the inputs vary independently.
        let inputs: Vec<f32> = (0..200)
            .flat_map(|i| [(i % 7) as f32, (i % 11) as f32 * 0.5])
            .collect();
        let y: Vec<f64> = inputs
            .chunks(2)
            .map(|r| 2.0 * f64::from(r[0]) - f64::from(r[1]) + 3.0)
            .collect();
        let fit = fit(
            &[Block {
                inputs: &inputs,
                weight: 1.0,
                targets: vec![&y],
            }],
            2,
            1e-9,
        )
        .unwrap();
        let [w0, w1] = [fit[0].weights[0], fit[0].weights[1]];
        assert!(
            (w0 - 2.0).abs() < 1e-6 && (w1 + 1.0).abs() < 1e-6,
            "{fit:?}"
        );
        assert!((fit[0].intercept - 3.0).abs() < 1e-6);
    }

    /// scikit-learn's Ridge on the same weighted, standardised problem
    /// (scripts/make_ridge_fixtures.py).
    #[test]
    fn the_fit_is_scikit_learns() {
        #[derive(serde::Deserialize)]
        struct Fixture {
            dims: usize,
            lambda: f64,
            blocks: Vec<FixtureBlock>,
            outputs: Vec<FixtureOutput>,
        }
        #[derive(serde::Deserialize)]
        struct FixtureBlock {
            inputs: Vec<f32>,
            weight: f64,
            targets: Vec<Vec<f64>>,
        }
        #[derive(serde::Deserialize)]
        struct FixtureOutput {
            weights: Vec<f64>,
            intercept: f64,
        }
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/ridge.json");
        let text = std::fs::read_to_string(path).expect("tests/fixtures/ridge.json");
        let f: Fixture = serde_json::from_str(&text).expect("the ridge fixture parses");
        let blocks: Vec<Block<'_>> = f
            .blocks
            .iter()
            .map(|b| Block {
                inputs: &b.inputs,
                weight: b.weight,
                targets: b.targets.iter().map(Vec::as_slice).collect(),
            })
            .collect();
        let fitted = fit(&blocks, f.dims, f.lambda).unwrap();
        for (got, want) in fitted.iter().zip(&f.outputs) {
            for (a, b) in got.weights.iter().zip(&want.weights) {
                assert!(
                    (a - b).abs() <= 1e-7 * b.abs().max(1.0),
                    "{a} vs sklearn's {b}"
                );
            }
            assert!((got.intercept - want.intercept).abs() < 1e-7, "{got:?}");
        }
    }

    #[test]
    fn nothing_to_fit_is_an_error() {
        assert_eq!(fit(&[], 3, 0.1), Err(RidgeError::Empty));
        let inputs = [f32::NAN, 1.0];
        let y = [1.0];
        let blocks = [Block {
            inputs: &inputs,
            weight: 1.0,
            targets: vec![&y],
        }];
        assert_eq!(fit(&blocks, 2, 0.1), Err(RidgeError::NotFinite));
    }
}
