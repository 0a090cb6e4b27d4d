//! Fresh parameters for an [`EmoFaceConfig`]: every tensor of the reference checkpoint's key tree,
//! initialised as the reference's PyTorch modules initialise themselves.
//!
//! - **wav2vec 2.0** (`audio_encoder.*`), as transformers' `Wav2Vec2PreTrainedModel._init_weights`
//!   leaves a fresh `Wav2Vec2Model`: conv feature extractor kaiming-normal (fan in), its GroupNorm
//!   and every LayerNorm ones/zeros, the feature projection uniform `±1/sqrt(in)` (weight and
//!   bias), the other linear layers normal(0, 0.02) with zero bias, the positional conv zero bias
//!   with the weight that its weight-norm wrapper keeps (the conv's default kaiming-uniform `v`,
//!   `g = ||v||`, so the effective weight is `v`), `masked_spec_embed` uniform [0, 1).
//! - **EmoFace's own modules**, torch's defaults: `in_fn`, `emotion.0`, `emotion.2`, `linear1`,
//!   `linear2` kaiming-uniform weight and uniform bias, both `±1/sqrt(in)`; `embed` normal(0, 1);
//!   attention `in_proj_weight` xavier-uniform with zero `in_proj_bias`, `out_proj` kaiming-uniform
//!   with zero bias; LayerNorms ones/zeros. `nn.TransformerEncoder` deep-copies one layer, so every
//!   Audio2Rig layer starts with the same values, as in torch. `out_fn` is zero (weight and bias),
//!   as the reference sets it before training. `pos_encoder.pe` is the sinusoidal buffer
//!   `(5000, 1, d_model)`. The ablation decoders as torch initialises them: `nn.LSTM`'s weights and
//!   biases uniform `±1/sqrt(hidden)`, the fully connected stack as `nn.Linear`.
//!
//! The positional conv is stored in the newer weight-norm layout
//! (`...conv.parametrizations.weight.original0` = g `(1, 1, k)`, `original1` = v), so a trained
//! checkpoint has the names a current PyTorch gives it. All values come from one ChaCha8 stream
//! seeded with the run's seed, drawn in a fixed order: the same seed gives the same parameters.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor};
use emoface_neural::checkpoint::Weights;
use emoface_neural::config::{CONTROLS, EMOTIONS};
use emoface_neural::{Decoder, EmoFaceConfig, Wav2Vec2Config};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::error::{Error, Result};

/// Rows of the stored positional table, as the reference's `PositionalEncoding(max_len=5000)`.
pub const PE_MAX_LEN: usize = 5000;
/// transformers' `initializer_range` default.
const INITIALIZER_RANGE: f32 = 0.02;
/// The frozen part: the conv feature extractor (its convs and layer 0's GroupNorm).
pub const FROZEN_PREFIX: &str = "audio_encoder.feature_extractor.";
/// Tensors in the checkpoint that are not trained: the positional buffer (a buffer, not a
/// parameter). SpecAugment's `masked_spec_embed` is a parameter of `Wav2Vec2Model` and is trained,
/// as in the reference, which freezes only the feature extractor.
pub const NOT_TRAINED: [&str; 1] = ["pos_encoder.pe"];
/// The positional conv's weight-norm pair in the newer layout.
const POS_CONV: &str = "audio_encoder.encoder.pos_conv_embed.conv";

/// A tiny network for tests and smoke runs: the sizes of the Hugging Face fixture in
/// `crates/emoface-neural/tests/fixtures/hf` (conv 16-32 channels, wav2vec 2.0 width 32, 2 layers
/// of 2 heads, FFN 64, positional conv 16 / 4 groups) and Audio2Rig width 32, 2 layers of 2 heads,
/// FFN 64, emotion embedding 16.
pub fn tiny_config(form: emoface_neural::Form) -> EmoFaceConfig {
    EmoFaceConfig {
        form,
        audio: Wav2Vec2Config {
            conv_dim: vec![16, 24, 24, 32, 32, 32, 24],
            conv_kernel: vec![10, 3, 3, 3, 3, 2, 2],
            conv_stride: vec![5, 2, 2, 2, 2, 2, 2],
            hidden_size: 32,
            num_hidden_layers: 2,
            num_attention_heads: 2,
            intermediate_size: 64,
            num_conv_pos_embeddings: 16,
            num_conv_pos_embedding_groups: 4,
            layer_norm_eps: 1e-5,
        },
        emotion_dim: 16,
        d_model: 32,
        heads: 2,
        ffn_dim: 64,
        layers: 2,
        layer_norm_eps: 1e-5,
        decoder: Decoder::Transformer,
        positional_encoding: true,
    }
}

/// A tensor on the host, row-major f32.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl HostTensor {
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        Self { shape, data }
    }

    fn filled(shape: &[usize], value: f32) -> Self {
        Self::new(shape.to_vec(), vec![value; shape.iter().product()])
    }

    /// As a candle tensor (a copy).
    pub fn to_tensor(&self) -> Result<Tensor> {
        Ok(Tensor::from_slice(
            &self.data,
            self.shape.as_slice(),
            &Device::Cpu,
        )?)
    }

    /// From a candle tensor of any float dtype.
    pub fn from_tensor(t: &Tensor) -> Result<Self> {
        let data = t
            .to_dtype(candle_core::DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        Ok(Self::new(t.dims().to_vec(), data))
    }
}

/// Every tensor of a network by its checkpoint name.
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    pub tensors: BTreeMap<String, HostTensor>,
}

/// True for the tensors the optimizer updates.
pub fn is_trained(name: &str) -> bool {
    !name.starts_with(FROZEN_PREFIX) && !NOT_TRAINED.contains(&name)
}

impl Params {
    /// Fresh parameters for `config`, from `seed` (see the module docs).
    pub fn fresh(config: &EmoFaceConfig, seed: u64) -> Result<Self> {
        let mut init = Init {
            rng: ChaCha8Rng::seed_from_u64(seed),
            tensors: BTreeMap::new(),
        };
        init.wav2vec2(&config.audio)?;
        init.emoface(config)?;
        Ok(Self {
            tensors: init.tensors,
        })
    }

    /// Candle tensors of every parameter, by name (copies).
    pub fn to_tensors(&self) -> Result<BTreeMap<String, Tensor>> {
        self.tensors
            .iter()
            .map(|(k, t)| Ok((k.clone(), t.to_tensor()?)))
            .collect()
    }

    /// As [`Weights`] for the inference path (the model's own checks apply when it is built).
    pub fn to_weights(&self, config: &EmoFaceConfig) -> Result<Weights> {
        let map = self.to_tensors()?.into_iter().collect();
        Ok(Weights::from_tensors(
            map,
            emoface_neural::checkpoint::Source::Safetensors,
            Some(config.clone()),
        )?)
    }

    /// Values in the network (the positional buffer left out, the weight-norm pair counted as
    /// stored).
    pub fn parameter_count(&self) -> usize {
        self.tensors
            .iter()
            .filter(|(k, _)| k.as_str() != "pos_encoder.pe")
            .map(|(_, t)| t.data.len())
            .sum()
    }

    /// Values the optimizer updates.
    pub fn trained_count(&self) -> usize {
        self.tensors
            .iter()
            .filter(|(k, _)| is_trained(k))
            .map(|(_, t)| t.data.len())
            .sum()
    }

    /// Replace the wav2vec 2.0 part with a Hugging Face checkpoint's (see
    /// [`emoface_neural::checkpoint::load_wav2vec2`]); its sizes must be `config.audio`'s.
    ///
    /// The loader folds the positional conv's weight norm into one weight `w`; it is stored back as
    /// `v = w`, `g = ||w||` (over dims 0 and 1), which gives the same effective weight. Returns the
    /// names of the tensors of this tree that the checkpoint did not have (they keep their fresh
    /// values; `masked_spec_embed` is absent from some checkpoints).
    pub fn load_wav2vec2(
        &mut self,
        weights: &Weights,
        hf: &Wav2Vec2Config,
        config: &EmoFaceConfig,
    ) -> Result<Vec<String>> {
        if hf != &config.audio {
            return Err(Error::Options(format!(
                "the wav2vec 2.0 checkpoint's sizes ({hf}) are not the model's ({})",
                config.audio
            )));
        }
        let mut seen = std::collections::BTreeSet::new();
        for (key, t) in weights.tensors()? {
            let name = format!("audio_encoder.{key}");
            if name == format!("{POS_CONV}.weight") {
                let (g, v) = weight_norm_split(&t)?;
                for (suffix, value) in [("original0", g), ("original1", v)] {
                    let n = format!("{POS_CONV}.parametrizations.weight.{suffix}");
                    self.replace(&n, value)?;
                    seen.insert(n);
                }
                continue;
            }
            self.replace(&name, HostTensor::from_tensor(&t)?)?;
            seen.insert(name);
        }
        Ok(self
            .tensors
            .keys()
            .filter(|k| k.starts_with("audio_encoder.") && !seen.contains(*k))
            .cloned()
            .collect())
    }

    fn replace(&mut self, name: &str, value: HostTensor) -> Result<()> {
        let Some(slot) = self.tensors.get_mut(name) else {
            return Err(Error::Options(format!(
                "the wav2vec 2.0 checkpoint has a tensor the model does not use: {name}"
            )));
        };
        if slot.shape != value.shape {
            return Err(Error::Options(format!(
                "the wav2vec 2.0 checkpoint's {name} has shape {:?}, the model's {:?}",
                value.shape, slot.shape
            )));
        }
        *slot = value;
        Ok(())
    }
}

/// `w` as weight norm over dim 2: `g = ||w||` over dims 0 and 1 (`(1, 1, k)`), `v = w`.
fn weight_norm_split(w: &Tensor) -> Result<(HostTensor, HostTensor)> {
    let v = HostTensor::from_tensor(w)?;
    let [c_out, c_in, k] = *v.shape.as_slice() else {
        return Err(Error::Options(format!(
            "the positional conv weight has shape {:?}, expected 3 dimensions",
            v.shape
        )));
    };
    let mut sq = vec![0f64; k];
    for (i, &x) in v.data.iter().enumerate() {
        sq[i % k] += f64::from(x) * f64::from(x);
    }
    debug_assert_eq!(v.data.len(), c_out * c_in * k);
    let g = sq.iter().map(|&s| s.sqrt() as f32).collect();
    Ok((HostTensor::new(vec![1, 1, k], g), v))
}

struct Init {
    rng: ChaCha8Rng,
    tensors: BTreeMap<String, HostTensor>,
}

impl Init {
    fn put(&mut self, name: String, t: HostTensor) {
        self.tensors.insert(name, t);
    }

    fn uniform(&mut self, shape: &[usize], lo: f32, hi: f32) -> HostTensor {
        let n = shape.iter().product();
        let data = (0..n).map(|_| self.rng.random_range(lo..hi)).collect();
        HostTensor::new(shape.to_vec(), data)
    }

    fn normal(&mut self, shape: &[usize], std: f32) -> Result<HostTensor> {
        let dist = Normal::new(0f32, std).map_err(|e| Error::Options(e.to_string()))?;
        let n = shape.iter().product();
        let data = (0..n).map(|_| dist.sample(&mut self.rng)).collect();
        Ok(HostTensor::new(shape.to_vec(), data))
    }

    fn ones_zeros(&mut self, prefix: &str, dim: usize) {
        self.put(format!("{prefix}.weight"), HostTensor::filled(&[dim], 1.0));
        self.put(format!("{prefix}.bias"), HostTensor::filled(&[dim], 0.0));
    }

    /// torch's `nn.Linear` default: weight and bias uniform `±1/sqrt(in)`.
    fn torch_linear(&mut self, prefix: &str, inp: usize, out: usize) {
        let b = 1.0 / (inp as f32).sqrt();
        let w = self.uniform(&[out, inp], -b, b);
        let bias = self.uniform(&[out], -b, b);
        self.put(format!("{prefix}.weight"), w);
        self.put(format!("{prefix}.bias"), bias);
    }

    /// transformers' linear init: normal(0, initializer_range), zero bias.
    fn hf_linear(&mut self, prefix: &str, inp: usize, out: usize) -> Result<()> {
        let w = self.normal(&[out, inp], INITIALIZER_RANGE)?;
        self.put(format!("{prefix}.weight"), w);
        self.put(format!("{prefix}.bias"), HostTensor::filled(&[out], 0.0));
        Ok(())
    }

    fn wav2vec2(&mut self, c: &Wav2Vec2Config) -> Result<()> {
        let fe = "audio_encoder.feature_extractor.conv_layers";
        let mut c_in = 1;
        for (i, (&c_out, &k)) in c.conv_dim.iter().zip(&c.conv_kernel).enumerate() {
            // kaiming_normal_: fan in, gain sqrt(2).
            let std = (2.0 / (c_in * k) as f32).sqrt();
            let w = self.normal(&[c_out, c_in, k], std)?;
            self.put(format!("{fe}.{i}.conv.weight"), w);
            c_in = c_out;
        }
        self.ones_zeros(&format!("{fe}.0.layer_norm"), c.conv_dim[0]);
        let conv_out = c_in;
        let h = c.hidden_size;
        self.ones_zeros("audio_encoder.feature_projection.layer_norm", conv_out);
        let b = 1.0 / (conv_out as f32).sqrt();
        let w = self.uniform(&[h, conv_out], -b, b);
        let bias = self.uniform(&[h], -b, b);
        self.put(
            "audio_encoder.feature_projection.projection.weight".into(),
            w,
        );
        self.put(
            "audio_encoder.feature_projection.projection.bias".into(),
            bias,
        );
        // The weight-norm wrapper keeps the conv's default init as v; g = ||v||.
        let (k, groups) = (c.num_conv_pos_embeddings, c.num_conv_pos_embedding_groups);
        let b = 1.0 / ((h / groups * k) as f32).sqrt();
        let v = self.uniform(&[h, h / groups, k], -b, b);
        let (g, v) = weight_norm_split(&v.to_tensor()?)?;
        self.put(format!("{POS_CONV}.parametrizations.weight.original0"), g);
        self.put(format!("{POS_CONV}.parametrizations.weight.original1"), v);
        self.put(format!("{POS_CONV}.bias"), HostTensor::filled(&[h], 0.0));
        self.ones_zeros("audio_encoder.encoder.layer_norm", h);
        for i in 0..c.num_hidden_layers {
            let l = format!("audio_encoder.encoder.layers.{i}");
            for p in ["q_proj", "k_proj", "v_proj", "out_proj"] {
                self.hf_linear(&format!("{l}.attention.{p}"), h, h)?;
            }
            self.ones_zeros(&format!("{l}.layer_norm"), h);
            self.hf_linear(
                &format!("{l}.feed_forward.intermediate_dense"),
                h,
                c.intermediate_size,
            )?;
            self.hf_linear(
                &format!("{l}.feed_forward.output_dense"),
                c.intermediate_size,
                h,
            )?;
            self.ones_zeros(&format!("{l}.final_layer_norm"), h);
        }
        let mask = self.uniform(&[h], 0.0, 1.0);
        self.put("audio_encoder.masked_spec_embed".into(), mask);
        Ok(())
    }

    fn emoface(&mut self, c: &EmoFaceConfig) -> Result<()> {
        let (h, d, e) = (c.audio.hidden_size, c.d_model, c.emotion_dim);
        self.torch_linear("in_fn", h, d);
        self.put("pos_encoder.pe".into(), sinusoid_buffer(PE_MAX_LEN, d));
        let embed = self.normal(&[EMOTIONS, e], 1.0)?;
        self.put("embed.weight".into(), embed);
        self.torch_linear("emotion.0", e, d);
        self.torch_linear("emotion.2", d, d);
        match c.decoder {
            Decoder::Transformer => self.transformer(c),
            Decoder::Lstm { layers } => {
                // torch's nn.LSTM: every weight and bias uniform ±1/sqrt(hidden).
                let b = 1.0 / (d as f32).sqrt();
                for k in 0..layers {
                    for (name, shape) in [
                        ("weight_ih", vec![4 * d, d]),
                        ("weight_hh", vec![4 * d, d]),
                        ("bias_ih", vec![4 * d]),
                        ("bias_hh", vec![4 * d]),
                    ] {
                        let t = self.uniform(&shape, -b, b);
                        self.put(format!("encoder.{name}_l{k}"), t);
                    }
                }
            }
            Decoder::Fc { layers } => {
                for i in 0..layers {
                    self.torch_linear(&format!("encoder.{}", 2 * i), d, d);
                }
            }
        }
        self.put(
            "out_fn.weight".into(),
            HostTensor::filled(&[CONTROLS, d], 0.0),
        );
        self.put("out_fn.bias".into(), HostTensor::filled(&[CONTROLS], 0.0));
        Ok(())
    }

    fn transformer(&mut self, c: &EmoFaceConfig) {
        let d = c.d_model;
        // One layer, deep-copied into every slot (nn.TransformerEncoder's _get_clones).
        let mut layer: Vec<(&str, HostTensor)> = Vec::new();
        let bound = (6.0 / (d + 3 * d) as f32).sqrt();
        layer.push((
            "self_attn.in_proj_weight",
            self.uniform(&[3 * d, d], -bound, bound),
        ));
        layer.push(("self_attn.in_proj_bias", HostTensor::filled(&[3 * d], 0.0)));
        let b = 1.0 / (d as f32).sqrt();
        layer.push(("self_attn.out_proj.weight", self.uniform(&[d, d], -b, b)));
        layer.push(("self_attn.out_proj.bias", HostTensor::filled(&[d], 0.0)));
        for (w, bias, inp, out) in [
            ("linear1.weight", "linear1.bias", d, c.ffn_dim),
            ("linear2.weight", "linear2.bias", c.ffn_dim, d),
        ] {
            let b = 1.0 / (inp as f32).sqrt();
            layer.push((w, self.uniform(&[out, inp], -b, b)));
            layer.push((bias, self.uniform(&[out], -b, b)));
        }
        for (w, b) in [
            ("norm1.weight", "norm1.bias"),
            ("norm2.weight", "norm2.bias"),
        ] {
            layer.push((w, HostTensor::filled(&[d], 1.0)));
            layer.push((b, HostTensor::filled(&[d], 0.0)));
        }
        for i in 0..c.layers {
            for (name, t) in &layer {
                self.put(format!("encoder.layers.{i}.{name}"), t.clone());
            }
        }
    }
}

/// The reference's `pe` buffer `(max_len, 1, d)`, in f32 as torch computes it.
fn sinusoid_buffer(max_len: usize, d: usize) -> HostTensor {
    let k = (-(10000f64.ln()) / d as f64) as f32;
    let div: Vec<f32> = (0..d).step_by(2).map(|i| (i as f32 * k).exp()).collect();
    let mut pe = vec![0f32; max_len * d];
    for (p, row) in pe.chunks_exact_mut(d).enumerate() {
        for (i, &dv) in div.iter().enumerate() {
            let a = p as f32 * dv;
            row[2 * i] = a.sin();
            if 2 * i + 1 < d {
                row[2 * i + 1] = a.cos();
            }
        }
    }
    HostTensor::new(vec![max_len, 1, d], pe)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weight_norm_split_keeps_the_weight() {
        let w = Tensor::from_vec(
            (0..24).map(|i| i as f32 - 7.5).collect::<Vec<_>>(),
            (4, 2, 3),
            &Device::Cpu,
        )
        .unwrap();
        let (g, v) = weight_norm_split(&w).unwrap();
        assert_eq!(g.shape, [1, 1, 3]);
        assert_eq!(v.data, w.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        let expect: f64 = (0..24)
            .filter(|i| i % 3 == 0)
            .map(|i| (f64::from(i) - 7.5).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!((f64::from(g.data[0]) - expect).abs() < 1e-5);
    }
}
