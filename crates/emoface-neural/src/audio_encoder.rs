//! `audio_encoder.*`: wav2vec 2.0 BASE, as transformers' `Wav2Vec2Model` with `feat_extract_norm =
//! "group"` and post-LN layers (`do_stable_layer_norm = false`).
//!
//! EmoFace splits its forward in two: [`FeatureExtractor`] gives the 512-d conv features at ~50 Hz,
//! the model interpolates them to 60 fps, and [`Wav2Vec2::encode`] projects and encodes those.

use candle_core::{Device, Tensor};
use rayon::prelude::*;

use crate::checkpoint::Scope;
use crate::config::Wav2Vec2Config;
use crate::cpu::{self, Epilogue, Threads};
use crate::error::NeuralError;
use crate::nn::{
    Activation, Conv, GroupedConv, LayerNorm, Linear, Precision, attention, attention_train,
    channel_norm_gelu, column_moments,
};
use crate::regularisation::{TrainPass, dropout};

type Result<T> = std::result::Result<T, NeuralError>;

/// `feature_extractor.conv_layers.{i}`: Conv1d without bias, GELU; layer 0 with GroupNorm (one
/// group per channel, i.e. each channel normalised over time) before its GELU.
pub struct FeatureExtractor {
    convs: Vec<Conv>,
    norm_w: Tensor,
    norm_b: Tensor,
}

impl FeatureExtractor {
    /// Layer 0 (one input channel, 10 taps: little work, raw audio) stays f32 at any `precision`.
    pub fn load(s: &Scope, c: &Wav2Vec2Config, precision: Precision) -> Result<Self> {
        let mut c_in = 1;
        let mut convs = Vec::with_capacity(c.conv_dim.len());
        for (i, ((&c_out, &k), &stride)) in c
            .conv_dim
            .iter()
            .zip(&c.conv_kernel)
            .zip(&c.conv_stride)
            .enumerate()
        {
            let w = s
                .pp("conv_layers")
                .pp(i)
                .get("conv.weight", &[c_out, c_in, k])?;
            let p = if i == 0 { Precision::F32 } else { precision };
            convs.push(Conv::new(&w, stride, p)?);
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
        let mut moments = self.layer0_moments();
        self.add_layer0_moments(samples, &mut moments)?;
        self.forward_with(samples, &moments, GROUP_NORM_EPS)
    }

    /// No layer-0 frames yet: the statistics to accumulate with [`FeatureExtractor::add_layer0_moments`].
    pub fn layer0_moments(&self) -> Layer0Moments {
        let c = self.norm_w.dims1().unwrap_or(0);
        Layer0Moments {
            frames: 0,
            sum: vec![0.0; c],
            sq: vec![0.0; c],
        }
    }

    /// Layer 0's stride and kernel, in samples.
    pub fn layer0_shape(&self) -> (usize, usize) {
        (self.convs[0].stride(), self.convs[0].kernel())
    }

    /// Layer 0's output frames on `samples` samples.
    pub fn layer0_frames(&self, samples: usize) -> usize {
        if samples < self.convs[0].kernel() {
            0
        } else {
            self.convs[0].out_len(samples)
        }
    }

    /// Add layer 0's output on `samples` to `moments`: the frames that start at every multiple of
    /// the stride and end within `samples` (the reference's layer 0 on exactly these samples).
    pub fn add_layer0_moments(&self, samples: &[f32], moments: &mut Layer0Moments) -> Result<()> {
        let layer0 = &self.convs[0];
        let (k0, s0) = (layer0.kernel(), layer0.stride());
        let l0_len = self.layer0_frames(samples.len());
        let mut at = 0;
        while at < l0_len {
            let n = (l0_len - at).min(LAYER0_CHUNK);
            let span = &samples[at * s0..(at + n - 1) * s0 + k0];
            match layer0.forward_cpu(span, Epilogue::NONE, Threads::All) {
                Some(y) => cpu::column_moments(&y, &mut moments.sum, &mut moments.sq),
                None => {
                    let y = layer0.forward_act(&self.column(span)?, Activation::None)?;
                    column_moments(&y, &mut moments.sum, &mut moments.sq)?;
                }
            }
            at += n;
        }
        moments.frames += l0_len;
        Ok(())
    }

    /// [`FeatureExtractor::forward`] with layer 0's GroupNorm statistics given: `moments` of its
    /// output, and its epsilon in the units of `samples` ([`GROUP_NORM_EPS`] for normalised
    /// samples). Layer 0 is a conv without bias, so normalising the input by `(x - m) / s` only
    /// shifts and scales its output per channel, which the GroupNorm undoes but for its epsilon:
    /// raw samples with `eps = GROUP_NORM_EPS * s^2` give the normalised samples' features.
    pub fn forward_with(
        &self,
        samples: &[f32],
        moments: &Layer0Moments,
        eps: f64,
    ) -> Result<Tensor> {
        let (field, hop) = (self.receptive_field(), self.hop());
        if samples.len() < field {
            return Err(NeuralError::TooShort {
                samples: samples.len(),
                min: field,
            });
        }
        let frames = (samples.len() - field) / hop + 1;
        let c0 = moments.sum.len();
        let n = moments.frames.max(1) as f64;
        let mean: Vec<f32> = moments.sum.iter().map(|s| (s / n) as f32).collect();
        let inv_std: Vec<f32> = moments
            .sum
            .iter()
            .zip(&moments.sq)
            .map(|(s, q)| (1.0 / ((q / n - (s / n).powi(2)).max(0.0) + eps).sqrt()) as f32)
            .collect();
        if self.convs.iter().all(Conv::is_packed) {
            return self.forward_cpu(samples, frames, &mean, &inv_std);
        }
        let device = self.norm_w.device();
        let mean = Tensor::from_vec(mean, c0, device)?;
        let scale = Tensor::from_vec(inv_std, c0, device)?.mul(&self.norm_w)?;
        let layer0 = &self.convs[0];
        let mut out = Vec::with_capacity(frames.div_ceil(CONV_CHUNK));
        for j0 in (0..frames).step_by(CONV_CHUNK) {
            let j1 = (j0 + CONV_CHUNK).min(frames);
            let span = &samples[j0 * hop..(j1 - 1) * hop + field];
            let x = layer0.forward_act(&self.column(span)?, Activation::None)?;
            let mut x = channel_norm_gelu(&x, &mean, &scale, &self.norm_b)?;
            for conv in &self.convs[1..] {
                x = conv.forward_act(&x, Activation::Gelu)?;
            }
            out.push(x);
        }
        Ok(Tensor::cat(&out, 0)?)
    }

    /// [`FeatureExtractor::forward_with`] on the CPU kernels: short chunks of output frames, each
    /// through the whole stack on one thread while its layers' outputs are in that core's cache,
    /// the chunks in parallel. Layer 0's GroupNorm is the per-channel affine `v * s + o` of its
    /// product's epilogue, with `s = w / std` and `o = b - mean * s`.
    fn forward_cpu(
        &self,
        samples: &[f32],
        frames: usize,
        mean: &[f32],
        inv_std: &[f32],
    ) -> Result<Tensor> {
        let (field, hop) = (self.receptive_field(), self.hop());
        let on_host = |t: &Tensor| t.to_device(&Device::Cpu)?.to_vec1::<f32>();
        let (w, b) = (on_host(&self.norm_w)?, on_host(&self.norm_b)?);
        let scale: Vec<f32> = inv_std.iter().zip(&w).map(|(i, w)| i * w).collect();
        let offset: Vec<f32> = b
            .iter()
            .zip(mean.iter().zip(&scale))
            .map(|(b, (m, s))| b - m * s)
            .collect();
        let layer0 = Epilogue {
            scale: Some(&scale),
            bias: Some(&offset),
            act: Activation::Gelu,
        };
        let gelu = Epilogue::bias(None, Activation::Gelu);
        let c = self.convs.last().map_or(0, Conv::out_channels);
        let workers = rayon::current_num_threads();
        let chunk = frames.div_ceil(4 * workers).clamp(CPU_CHUNK_MIN, CPU_CHUNK);
        // Enough chunks to keep every thread busy: each runs single-threaded products.
        let inner = if frames.div_ceil(chunk) >= 2 * workers {
            Threads::One
        } else {
            Threads::All
        };
        let mut out = cpu::zeroed(frames * c);
        out.par_chunks_mut(chunk * c)
            .enumerate()
            .try_for_each(|(i, dst)| {
                let j0 = i * chunk;
                let j1 = j0 + dst.len() / c;
                let span = &samples[j0 * hop..(j1 - 1) * hop + field];
                let mut x = self.convs[0].forward_cpu(span, layer0, inner);
                for conv in &self.convs[1..] {
                    x = x.and_then(|x| conv.forward_cpu(&x, gelu, inner));
                }
                let x = x.ok_or_else(|| NeuralError::Config("conv weights not packed".into()))?;
                dst.copy_from_slice(&x);
                Ok::<_, NeuralError>(())
            })?;
        Ok(Tensor::from_vec(out, (frames, c), &Device::Cpu)?)
    }

    /// Samples as a `(N, 1)` time-major column on the weights' device, layer 0's input.
    fn column(&self, span: &[f32]) -> Result<Tensor> {
        Ok(Tensor::from_slice(
            span,
            (span.len(), 1),
            self.norm_w.device(),
        )?)
    }

    /// Samples one output frame sees.
    pub fn receptive_field(&self) -> usize {
        self.convs
            .iter()
            .rev()
            .fold(1, |rf, conv| (rf - 1) * conv.stride() + conv.kernel())
    }

    /// Samples between output frames.
    pub fn hop(&self) -> usize {
        self.convs.iter().map(Conv::stride).product()
    }
}

/// Per-channel sums of layer 0's output over its frames: the statistics of its GroupNorm, which
/// the offline forward takes over the whole clip and a stream over the audio heard so far.
#[derive(Clone, Debug)]
pub struct Layer0Moments {
    frames: usize,
    sum: Vec<f64>,
    sq: Vec<f64>,
}

/// Layer 0's GroupNorm epsilon (torch's default), for normalised samples.
pub const GROUP_NORM_EPS: f64 = 1e-5;

/// Output frames of the conv stack per chunk (20 s): large GEMMs, bounded memory.
const CONV_CHUNK: usize = 1000;
/// Most output frames per chunk on the CPU kernels (1 s): layer 0's output, the largest, is then
/// 6.6 MB, and layer 1's half of that.
const CPU_CHUNK: usize = 48;
/// Fewest output frames per chunk: below this the receptive fields' overlap (15 of every 64
/// layer-0 frames for a 1-frame chunk) and the short products cost more than the cache saves, so a
/// live stream's few new frames stay one chunk, its products on all threads.
const CPU_CHUNK_MIN: usize = 12;
/// Layer-0 frames per chunk of the statistics pass.
const LAYER0_CHUNK: usize = 64_000;

/// `encoder.layers.{i}`: post-LN self-attention and feed-forward.
struct EncoderLayer {
    /// `q_proj` (with the `head_dim^-0.5` scale folded in), `k_proj`, `v_proj` as one layer.
    qkv: Linear,
    out: Linear,
    norm: LayerNorm,
    ff_in: Linear,
    ff_out: Linear,
    final_norm: LayerNorm,
    heads: usize,
    precision: Precision,
}

impl EncoderLayer {
    fn load(s: &Scope, c: &Wav2Vec2Config, p: Precision) -> Result<Self> {
        let h = c.hidden_size;
        let a = s.pp("attention");
        let scale = ((h / c.num_attention_heads) as f64).powf(-0.5);
        Ok(Self {
            qkv: Linear::concat(&[
                Linear::load(&a.pp("q_proj"), h, h)?.scaled(scale)?,
                Linear::load(&a.pp("k_proj"), h, h)?,
                Linear::load(&a.pp("v_proj"), h, h)?,
            ])?
            .pack(p)?,
            out: Linear::load(&a.pp("out_proj"), h, h)?.pack(p)?,
            norm: LayerNorm::load(&s.pp("layer_norm"), h, c.layer_norm_eps)?,
            ff_in: Linear::load(
                &s.pp("feed_forward.intermediate_dense"),
                h,
                c.intermediate_size,
            )?
            .pack(p)?,
            ff_out: Linear::load(&s.pp("feed_forward.output_dense"), c.intermediate_size, h)?
                .pack(p)?,
            final_norm: LayerNorm::load(&s.pp("final_layer_norm"), h, c.layer_norm_eps)?,
            heads: c.num_attention_heads,
            precision: p,
        })
    }

    /// With `train`, the dropout sites of transformers' `Wav2Vec2EncoderLayer`.
    fn forward(&self, x: &Tensor, mut train: Option<&mut TrainPass>) -> Result<Tensor> {
        let qkv = self.qkv.forward(x)?;
        let a = match train.as_deref_mut() {
            Some(t) => {
                let p = t.settings().attention_dropout;
                attention_train(&qkv, self.heads, self.precision, t, p)?
            }
            None => attention(&qkv, self.heads, self.precision)?,
        };
        let a = dropout(train.as_deref_mut(), self.out.forward(&a)?, |r| {
            r.hidden_dropout
        })?;
        let x = self.norm.forward_residual(&a, x)?;
        let h = self.ff_in.forward_act(&x, Activation::Gelu)?;
        let h = dropout(train.as_deref_mut(), h, |r| r.activation_dropout)?;
        let f = dropout(train, self.ff_out.forward(&h)?, |r| r.hidden_dropout)?;
        self.final_norm.forward_residual(&f, &x)
    }
}

/// `feature_projection` and `encoder`: 60 fps conv features in, hidden states out.
pub struct Wav2Vec2 {
    pub feature_extractor: FeatureExtractor,
    proj_norm: LayerNorm,
    proj: Linear,
    pos_conv: GroupedConv,
    norm: LayerNorm,
    layers: Vec<EncoderLayer>,
    /// SpecAugment's vector for masked frames (training only; some checkpoints lack it).
    masked_spec_embed: Option<Tensor>,
}

impl Wav2Vec2 {
    pub fn load(s: &Scope, c: &Wav2Vec2Config, p: Precision) -> Result<Self> {
        let h = c.hidden_size;
        let conv_out = c.conv_dim.last().copied().unwrap_or(0);
        let fp = s.pp("feature_projection");
        let pos = s.pp("encoder.pos_conv_embed.conv");
        let g = c.num_conv_pos_embedding_groups;
        Ok(Self {
            feature_extractor: FeatureExtractor::load(&s.pp("feature_extractor"), c, p)?,
            proj_norm: LayerNorm::load(&fp.pp("layer_norm"), conv_out, c.layer_norm_eps)?,
            proj: Linear::load(&fp.pp("projection"), conv_out, h)?.pack(p)?,
            pos_conv: GroupedConv::new(
                &pos.get("weight", &[h, h / g, c.num_conv_pos_embeddings])?,
                pos.get("bias", &[h])?,
                g,
                p,
            )?,
            norm: LayerNorm::load(&s.pp("encoder.layer_norm"), h, c.layer_norm_eps)?,
            layers: (0..c.num_hidden_layers)
                .map(|i| EncoderLayer::load(&s.pp("encoder.layers").pp(i), c, p))
                .collect::<Result<_>>()?,
            masked_spec_embed: s.get_optional("masked_spec_embed", &[h])?,
        })
    }

    /// `(T, C)` conv features (already at 60 fps) in, `(T, hidden)` last hidden state out.
    pub fn encode(&self, features: &Tensor) -> Result<Tensor> {
        self.encode_with(features, None)
    }

    /// [`Wav2Vec2::encode`] in training: dropout, SpecAugment and LayerDrop drawn by `train`.
    pub fn encode_train(&self, features: &Tensor, train: &mut TrainPass) -> Result<Tensor> {
        self.encode_with(features, Some(train))
    }

    fn encode_with(&self, features: &Tensor, mut train: Option<&mut TrainPass>) -> Result<Tensor> {
        let x = self.proj.forward(&self.proj_norm.forward(features)?)?;
        let mut x = dropout(train.as_deref_mut(), x, |r| r.feat_proj_dropout)?;
        if let Some(t) = train.as_deref_mut() {
            x = t.spec_augment(&x, self.masked_spec_embed.as_ref())?;
        }
        let x = self
            .norm
            .forward_residual(&self.pos_conv.forward(&x)?, &x)?;
        let mut x = dropout(train.as_deref_mut(), x, |r| r.hidden_dropout)?;
        for (i, layer) in self.layers.iter().enumerate() {
            if let Some(t) = train.as_deref_mut()
                && t.skips_layer(i)
            {
                continue;
            }
            x = layer.forward(&x, train.as_deref_mut())?;
        }
        Ok(x)
    }
}
