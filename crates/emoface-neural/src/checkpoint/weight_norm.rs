//! The positional conv's weight norm, folded into one weight at load.

use std::collections::HashMap;

use candle_core::{DType, Tensor};

use super::Stored;
use crate::error::NeuralError;

/// `w = g * v / ||v||`, the norm over dims 0 and 1: weight norm with `dim=2`, as wav2vec 2.0's
/// positional conv uses it. Both stored layouts become one `<module>.weight`.
pub(super) fn fold_weight_norm(tensors: &mut HashMap<String, Stored>) -> Result<(), NeuralError> {
    let pairs: Vec<(String, String, String)> = tensors
        .keys()
        .filter_map(|k| {
            if let Some(m) = k.strip_suffix(".weight_g") {
                Some((m.to_string(), k.clone(), format!("{m}.weight_v")))
            } else {
                k.strip_suffix(".parametrizations.weight.original0")
                    .map(|m| {
                        (
                            m.to_string(),
                            k.clone(),
                            format!("{m}.parametrizations.weight.original1"),
                        )
                    })
            }
        })
        .collect();
    for (module, g_name, v_name) in pairs {
        let Some(v) = tensors.remove(&v_name) else {
            return Err(NeuralError::Missing(v_name));
        };
        let g = tensors
            .remove(&g_name)
            .ok_or_else(|| NeuralError::Missing(g_name.clone()))?;
        let [_, _, k] = *v.dims() else {
            return Err(NeuralError::Shape {
                name: v_name,
                expected: "3 dimensions (out, in / groups, kernel)".into(),
                found: v.dims().to_vec(),
            });
        };
        if g.dims() != [1, 1, k] {
            return Err(NeuralError::Shape {
                name: g_name,
                expected: format!("[1, 1, {k}] (weight norm over dim 2)"),
                found: g.dims().to_vec(),
            });
        }
        let (v, g) = (v.tensor()?, g.tensor()?);
        let w = if v.track_op() || g.track_op() {
            weight_norm_differentiable(&v, &g)?
        } else {
            weight_norm(&v, &g)?
        };
        tensors.insert(format!("{module}.weight"), Stored::Tensor(w));
    }
    Ok(())
}

/// `g * v / ||v||` on candle's ops, so that gradients reach `g` and `v` in training. The norm in
/// f64: closer to the exact value than torch's f32 sum, and well within 1e-7.
fn weight_norm_differentiable(v: &Tensor, g: &Tensor) -> candle_core::Result<Tensor> {
    let v64 = v.to_dtype(DType::F64)?;
    let norm = v64.sqr()?.sum_keepdim(0)?.sum_keepdim(1)?.sqrt()?;
    v64.broadcast_div(&norm)?
        .broadcast_mul(&g.to_dtype(DType::F64)?)?
        .to_dtype(DType::F32)
}

/// [`weight_norm_differentiable`] for loading, the same sums in plain loops: candle's f64 ops
/// took a seventh of a second on the base model's positional conv.
fn weight_norm(v: &Tensor, g: &Tensor) -> candle_core::Result<Tensor> {
    let k = v.dim(2)?;
    let v_values = v.flatten_all()?.to_vec1::<f32>()?;
    let mut sq = vec![0f64; k];
    for row in v_values.chunks_exact(k) {
        for (s, &x) in sq.iter_mut().zip(row) {
            *s += f64::from(x) * f64::from(x);
        }
    }
    let scale: Vec<f64> = sq
        .iter()
        .zip(g.flatten_all()?.to_vec1::<f32>()?)
        .map(|(s, g)| f64::from(g) / s.sqrt())
        .collect();
    let w: Vec<f32> = v_values
        .chunks_exact(k)
        .flat_map(|row| {
            row.iter()
                .zip(&scale)
                .map(|(&x, s)| (f64::from(x) * s) as f32)
        })
        .collect();
    Tensor::from_vec(w, v.dims(), v.device())
}

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;

    /// Loading folds the weight norm in loops, training on candle's ops: the same weight.
    #[test]
    fn both_weight_norm_folds_agree() {
        let (o, i, k) = (6, 4, 5);
        let v: Vec<f32> = (0..o * i * k)
            .map(|x| ((x * 37 % 23) as f32 - 11.0) / 7.0)
            .collect();
        let g: Vec<f32> = (0..k).map(|x| 0.5 + x as f32).collect();
        let v = Tensor::from_vec(v, (o, i, k), &Device::Cpu).unwrap();
        let g = Tensor::from_vec(g, (1, 1, k), &Device::Cpu).unwrap();
        let loops = weight_norm(&v, &g).unwrap().flatten_all().unwrap();
        let ops = weight_norm_differentiable(&v, &g)
            .unwrap()
            .flatten_all()
            .unwrap();
        for (a, b) in loops
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .zip(ops.to_vec1::<f32>().unwrap())
        {
            assert!((a - b).abs() <= f32::EPSILON * b.abs(), "{a} vs {b}");
        }
        // Each of the k columns has the norm g.
        let w = weight_norm(&v, &g).unwrap().to_dtype(DType::F64).unwrap();
        let norms = w.sqr().unwrap().sum((0, 1)).unwrap().sqrt().unwrap();
        for (n, g) in norms.to_vec1::<f64>().unwrap().iter().zip(0..k) {
            assert!((n - (0.5 + g as f64)).abs() < 1e-6, "column {g}: norm {n}");
        }
    }
}
