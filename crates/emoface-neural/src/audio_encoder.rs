//! `audio_encoder.*`: wav2vec 2.0 BASE, as transformers' `Wav2Vec2Model` with `feat_extract_norm =
//! "group"` and post-LN layers (`do_stable_layer_norm = false`).
//!
//! EmoFace splits its forward in two: [`FeatureExtractor`] gives the 512-d conv features at ~50 Hz,
//! the model interpolates them to 60 fps, and [`Wav2Vec2::encode`] projects and encodes those.

use candle_core::{Device, Tensor};

use crate::NeuralError;
use crate::checkpoint::Scope;
use crate::config::Wav2Vec2Config;
use crate::nn::{LayerNorm, Linear, attention};

type Result<T> = std::result::Result<T, NeuralError>;

/// `feature_extractor.conv_layers.{i}`: Conv1d without bias, GELU; layer 0 with GroupNorm (one
/// group per channel, i.e. each channel normalised over time) before its GELU.
pub struct FeatureExtractor {
    convs: Vec<(Tensor, usize)>,
    norm_w: Tensor,
    norm_b: Tensor,
}

impl FeatureExtractor {
    pub fn load(s: &Scope, c: &Wav2Vec2Config) -> Result<Self> {
        let mut c_in = 1;
        let mut convs = Vec::with_capacity(c.conv_dim.len());
        for (i, ((&c_out, &k), &stride)) in c
            .conv_dim
            .iter()
            .zip(&c.conv_kernel)
            .zip(&c.conv_stride)
            .enumerate()
        {
            convs.push((
                s.pp("conv_layers")
                    .pp(i)
                    .get("conv.weight", &[c_out, c_in, k])?,
                stride,
            ));
            c_in = c_out;
        }
        let norm = s.pp("conv_layers.0.layer_norm");
        let c0 = c.conv_dim[0];
        Ok(Self {
            convs,
            norm_w: norm.get("weight", &[c0])?,
            norm_b: norm.get("bias", &[c0])?,
        })
    }

    /// Normalised samples in, `(L, C)` features out, `L = (N - receptive field) / hop + 1`.
    ///
    /// The convs have no padding, so the stack runs in chunks of output frames, each with the samples
    /// its receptive field needs: memory stays bounded for any length. Layer 0's GroupNorm
    /// normalises each channel over the whole clip, so a first pass gathers those statistics.
    pub fn forward(&self, samples: &[f32]) -> Result<Tensor> {
        let (field, hop) = (self.receptive_field(), self.hop());
        let frames = (samples.len() - field) / hop + 1;
        let (w0, s0) = &self.convs[0];
        let chunk_samples = |j0: usize, j1: usize| &samples[j0 * hop..(j1 - 1) * hop + field];
        let chunks: Vec<(usize, usize)> = (0..frames)
            .step_by(CONV_CHUNK)
            .map(|j0| (j0, (j0 + CONV_CHUNK).min(frames)))
            .collect();
        // Layer 0 over exactly the samples the reference's layer 0 sees (its output frames start at
        // every multiple of the stride, the last one ending at or before the end of the clip).
        let l0_len = (samples.len() - w0.dim(2)?) / s0 + 1;
        let mut sum = vec![0f64; w0.dim(0)?];
        let mut sq = vec![0f64; w0.dim(0)?];
        let mut at = 0;
        while at < l0_len {
            let n = (l0_len - at).min(LAYER0_CHUNK);
            let span = &samples[at * s0..(at + n - 1) * s0 + w0.dim(2)?];
            let y = conv(span, w0, *s0)?.squeeze(0)?;
            let ys: Vec<Vec<f32>> = y.to_vec2()?;
            for (c, row) in ys.iter().enumerate() {
                for &v in row {
                    sum[c] += f64::from(v);
                    sq[c] += f64::from(v) * f64::from(v);
                }
            }
            at += n;
        }
        let n = l0_len as f64;
        let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
        let inv_std: Vec<f32> = sum
            .iter()
            .zip(&sq)
            .map(|(s, q)| (1.0 / ((q / n - (s / n).powi(2)).max(0.0) + 1e-5).sqrt()) as f32)
            .collect();
        let c0 = mean.len();
        let mean = Tensor::from_vec(mean, (1, c0, 1), &Device::Cpu)?;
        let scale = (Tensor::from_vec(inv_std, (1, c0, 1), &Device::Cpu)?
            .broadcast_mul(&self.norm_w.reshape((1, c0, 1))?))?;
        let shift = self.norm_b.reshape((1, c0, 1))?;
        let mut out = Vec::with_capacity(chunks.len());
        for &(j0, j1) in &chunks {
            let mut x = conv(chunk_samples(j0, j1), w0, *s0)?;
            x = x
                .broadcast_sub(&mean)?
                .broadcast_mul(&scale)?
                .broadcast_add(&shift)?
                .gelu_erf()?;
            for (w, stride) in &self.convs[1..] {
                x = x.conv1d(w, 0, *stride, 1, 1)?.gelu_erf()?;
            }
            out.push(x.squeeze(0)?.t()?);
        }
        Ok(Tensor::cat(&out, 0)?.contiguous()?)
    }

    /// Samples one output frame sees.
    pub fn receptive_field(&self) -> usize {
        self.convs
            .iter()
            .rev()
            .fold(1, |rf, (w, s)| (rf - 1) * s + w.dims()[2])
    }

    /// Samples between output frames.
    pub fn hop(&self) -> usize {
        self.convs.iter().map(|(_, s)| s).product()
    }
}

/// Output frames of the conv stack per chunk (20 s): large GEMMs, bounded memory.
const CONV_CHUNK: usize = 1000;
/// Layer-0 frames per chunk of the statistics pass.
const LAYER0_CHUNK: usize = 64_000;

fn conv(samples: &[f32], w: &Tensor, stride: usize) -> Result<Tensor> {
    let x = Tensor::from_slice(samples, (1, 1, samples.len()), &Device::Cpu)?;
    Ok(x.conv1d(w, 0, stride, 1, 1)?)
}

/// `encoder.layers.{i}`: post-LN self-attention and feed-forward.
struct EncoderLayer {
    q: Linear,
    k: Linear,
    v: Linear,
    out: Linear,
    norm: LayerNorm,
    ff_in: Linear,
    ff_out: Linear,
    final_norm: LayerNorm,
    heads: usize,
    scale: f64,
}

impl EncoderLayer {
    fn load(s: &Scope, c: &Wav2Vec2Config) -> Result<Self> {
        let h = c.hidden_size;
        let a = s.pp("attention");
        Ok(Self {
            q: Linear::load(&a.pp("q_proj"), h, h)?,
            k: Linear::load(&a.pp("k_proj"), h, h)?,
            v: Linear::load(&a.pp("v_proj"), h, h)?,
            out: Linear::load(&a.pp("out_proj"), h, h)?,
            norm: LayerNorm::load(&s.pp("layer_norm"), h, c.layer_norm_eps)?,
            ff_in: Linear::load(
                &s.pp("feed_forward.intermediate_dense"),
                h,
                c.intermediate_size,
            )?,
            ff_out: Linear::load(&s.pp("feed_forward.output_dense"), c.intermediate_size, h)?,
            final_norm: LayerNorm::load(&s.pp("final_layer_norm"), h, c.layer_norm_eps)?,
            heads: c.num_attention_heads,
            scale: ((h / c.num_attention_heads) as f64).powf(-0.5),
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let q = (self.q.forward(x)? * self.scale)?;
        let a = attention(&q, &self.k.forward(x)?, &self.v.forward(x)?, self.heads)?;
        let x = self.norm.forward(&(x + self.out.forward(&a)?)?)?;
        let f = self.ff_out.forward(&self.ff_in.forward(&x)?.gelu_erf()?)?;
        self.final_norm.forward(&(x + f)?)
    }
}

/// `feature_projection` and `encoder`: 60 fps conv features in, hidden states out.
pub struct Wav2Vec2 {
    pub feature_extractor: FeatureExtractor,
    proj_norm: LayerNorm,
    proj: Linear,
    pos_conv_w: Tensor,
    pos_conv_b: Tensor,
    pos_groups: usize,
    pos_kernel: usize,
    norm: LayerNorm,
    layers: Vec<EncoderLayer>,
}

impl Wav2Vec2 {
    pub fn load(s: &Scope, c: &Wav2Vec2Config) -> Result<Self> {
        let h = c.hidden_size;
        let conv_out = c.conv_dim.last().copied().unwrap_or(0);
        let fp = s.pp("feature_projection");
        let pos = s.pp("encoder.pos_conv_embed.conv");
        let g = c.num_conv_pos_embedding_groups;
        Ok(Self {
            feature_extractor: FeatureExtractor::load(&s.pp("feature_extractor"), c)?,
            proj_norm: LayerNorm::load(&fp.pp("layer_norm"), conv_out, c.layer_norm_eps)?,
            proj: Linear::load(&fp.pp("projection"), conv_out, h)?,
            pos_conv_w: pos.get("weight", &[h, h / g, c.num_conv_pos_embeddings])?,
            pos_conv_b: pos.get("bias", &[h])?,
            pos_groups: g,
            pos_kernel: c.num_conv_pos_embeddings,
            norm: LayerNorm::load(&s.pp("encoder.layer_norm"), h, c.layer_norm_eps)?,
            layers: (0..c.num_hidden_layers)
                .map(|i| EncoderLayer::load(&s.pp("encoder.layers").pp(i), c))
                .collect::<Result<_>>()?,
        })
    }

    /// `(T, C)` conv features (already at 60 fps) in, `(T, hidden)` last hidden state out.
    pub fn encode(&self, features: &Tensor) -> Result<Tensor> {
        let x = self.proj.forward(&self.proj_norm.forward(features)?)?;
        let x = (&x + self.positional(&x)?)?;
        let mut x = self.norm.forward(&x)?;
        for layer in &self.layers {
            x = layer.forward(&x)?;
        }
        Ok(x)
    }

    /// The positional conv embedding: grouped conv with `kernel / 2` padding; an even kernel gives
    /// one frame too many, which is dropped; then GELU.
    fn positional(&self, x: &Tensor) -> Result<Tensor> {
        let t = x.dim(0)?;
        let xc = x.t()?.unsqueeze(0)?.contiguous()?;
        let y = xc.conv1d(&self.pos_conv_w, self.pos_kernel / 2, 1, 1, self.pos_groups)?;
        let y = y.narrow(2, 0, t)?.squeeze(0)?.t()?;
        Ok(y.broadcast_add(&self.pos_conv_b)?.gelu_erf()?)
    }
}
