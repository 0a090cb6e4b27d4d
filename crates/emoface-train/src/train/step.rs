//! One optimizer step: [`TrainClip`]s ready for it, and the [`Trainer`] that holds the parameters
//! and Adam's state.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use candle_core::{Device, Tensor, Var};
use emoface::Emotion;
use emoface::animation::{FPS, Frame};
use emoface::audio::Speech;
use emoface::emotion::{EmotionTrack, EmotionWeights};
use emoface_neural::checkpoint::{Source, Weights};
use emoface_neural::{EmoFace, EmoFaceConfig, Precision, Regularisation, TrainPass};

use crate::dataset::Clip;
use crate::error::{Error, Result};
use crate::init::{Params, is_trained};
use crate::optim::Adam;

/// Stream salt of the regularisation (the split and the epoch orders have their own).
const REGULARISATION_SALT: u64 = 0x0044_524f_504f_5554;

/// One training clip, ready for steps: its conv features (computed once: the extractor is
/// frozen), its emotion per frame and its labels.
pub struct TrainClip {
    /// Conv features at 60 fps, `(T, C)`.
    pub features: Tensor,
    pub weights: Vec<EmotionWeights>,
    /// `(rows, 174)`: the first `rows <= T` frames are compared.
    pub labels: Tensor,
    pub rows: usize,
    /// For messages.
    pub audio: PathBuf,
}

impl TrainClip {
    /// A clip from its speech, emotion and labelled frames (at most the speech's frame count).
    pub fn new(
        model: &EmoFace,
        speech: &Speech,
        emotion: Emotion,
        labels: &[Frame],
        audio: PathBuf,
    ) -> Result<Self> {
        let frames = speech.frame_count();
        let rows = labels.len();
        if rows == 0 || rows > frames {
            return Err(Error::Options(format!(
                "{}: {rows} labelled frames for {frames} frames of audio",
                audio.display()
            )));
        }
        let features = model
            .features(&speech.normalised(), frames)
            .map_err(|source| Error::Network {
                audio: audio.clone(),
                source,
            })?;
        let flat: Vec<f32> = labels.iter().flatten().copied().collect();
        Ok(Self {
            features,
            weights: EmotionTrack::from(emotion).frame_weights(frames, FPS),
            labels: Tensor::from_vec(flat, (rows, emoface::CONTROL_COUNT), &Device::Cpu)?,
            rows,
            audio,
        })
    }
}

/// Where one optimizer step's time went.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepTimes {
    /// Rebuilding the network from the parameters as `Var`s.
    pub build: Duration,
    /// The forward passes and losses.
    pub forward: Duration,
    /// `backward`, and the gradients gathered (and averaged) on the host.
    pub backward: Duration,
    /// The Adam update.
    pub update: Duration,
}

/// The parameters, Adam's state and one optimizer step.
pub struct Trainer {
    config: EmoFaceConfig,
    pub params: Params,
    pub adam: Adam,
    /// Tensors that are not trained, as candle tensors, made once.
    constants: HashMap<String, Tensor>,
    /// Names of the trained tensors, in the order of Adam's buffers.
    trained: Vec<String>,
    grads: Vec<Vec<f32>>,
    /// Which trained tensors got a gradient in the current step.
    received: Vec<bool>,
    regularisation: Regularisation,
    /// Seeds the regularisation's draws, with the step and the clip's place in it.
    seed: u64,
}

impl Trainer {
    /// From parameters (checked against `config` by building the network) and Adam's state
    /// (`None`: a fresh one).
    pub fn new(config: EmoFaceConfig, params: Params, adam: Option<Adam>) -> Result<Self> {
        inference_model(&params, &config)?;
        let trained: Vec<String> = params
            .tensors
            .keys()
            .filter(|k| is_trained(k))
            .cloned()
            .collect();
        let sizes: Vec<usize> = trained
            .iter()
            .map(|k| params.tensors[k].data.len())
            .collect();
        let adam = adam.unwrap_or_else(|| Adam::new(sizes.iter().copied()));
        let fits = |b: &Vec<Vec<f32>>| {
            b.len() == sizes.len() && b.iter().zip(&sizes).all(|(m, &n)| m.len() == n)
        };
        if !fits(&adam.m) || !fits(&adam.v) || adam.steps.len() != sizes.len() {
            return Err(Error::Options(
                "the optimizer state does not fit the parameters".into(),
            ));
        }
        let constants = params
            .tensors
            .iter()
            .filter(|(k, _)| !is_trained(k))
            .map(|(k, t)| Ok((k.clone(), t.to_tensor()?)))
            .collect::<Result<HashMap<_, _>>>()?;
        Ok(Self {
            grads: sizes.iter().map(|&n| vec![0f32; n]).collect(),
            received: vec![false; sizes.len()],
            config,
            params,
            adam,
            constants,
            trained,
            regularisation: Regularisation::none(),
            seed: 0,
        })
    }

    /// Train with `regularisation`, its draws seeded by `seed` (with the step and the clip's place
    /// in it, so that a resumed run draws what an uninterrupted one draws); the default is none.
    pub fn with_regularisation(mut self, regularisation: Regularisation, seed: u64) -> Self {
        self.regularisation = regularisation;
        self.seed = seed;
        self
    }

    pub fn config(&self) -> &EmoFaceConfig {
        &self.config
    }

    /// The network of the current parameters, for inference.
    pub fn inference_model(&self) -> Result<EmoFace> {
        inference_model(&self.params, &self.config)
    }

    /// Forward and backward of each clip, gradients averaged, one Adam step at `lr`: the clips'
    /// mean loss (before the step) and where the time went.
    pub fn step(&mut self, clips: &[&TrainClip], lr: f64) -> Result<(f64, StepTimes)> {
        let mut times = StepTimes::default();
        let t0 = Instant::now();
        let vars = self
            .trained
            .iter()
            .map(|k| {
                let t = &self.params.tensors[k];
                Var::from_slice(&t.data, t.shape.as_slice(), &Device::Cpu)
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        let mut map = self.constants.clone();
        for (k, v) in self.trained.iter().zip(&vars) {
            map.insert(k.clone(), v.as_tensor().clone());
        }
        let w = Weights::from_tensors(map, Source::Safetensors, Some(self.config.clone()))?;
        let model = EmoFace::with_config(&w, self.config.clone(), Precision::F32)?;
        for g in self.grads.iter_mut() {
            g.fill(0.0);
        }
        self.received.fill(false);
        times.build = t0.elapsed();
        let mut loss_sum = 0f64;
        let step = self.adam.t + 1;
        for (k, clip) in clips.iter().enumerate() {
            let t0 = Instant::now();
            let mut pass = TrainPass::new(
                &self.regularisation,
                regularisation_seed(self.seed, step, k),
            );
            let y = model
                .decode_train(&clip.features, &clip.weights, &mut pass)
                .map_err(|source| Error::Network {
                    audio: clip.audio.clone(),
                    source,
                })?;
            let y = y.narrow(0, 0, clip.rows)?;
            let loss = (y - &clip.labels)?.sqr()?.mean_all()?;
            let value = f64::from(loss.to_scalar::<f32>()?);
            times.forward += t0.elapsed();
            if !value.is_finite() {
                return Err(Error::Options(format!(
                    "{}: the loss is {value} at step {step}: training diverged; try a lower --lr",
                    clip.audio.display(),
                )));
            }
            loss_sum += value;
            let t0 = Instant::now();
            let store = loss.backward()?;
            let mut missing = Vec::new();
            for (((k, var), acc), got) in self
                .trained
                .iter()
                .zip(&vars)
                .zip(self.grads.iter_mut())
                .zip(self.received.iter_mut())
            {
                match store.get(var.as_tensor()) {
                    Some(g) => {
                        let g = g.flatten_all()?.to_vec1::<f32>()?;
                        for (a, &x) in acc.iter_mut().zip(&g) {
                            *a += x;
                        }
                        *got = true;
                    }
                    // A layer LayerDrop skipped, no frame masked, a weight the decoder never
                    // reads: no gradient, as in torch.
                    None if !(pass.reads(k) && model.reads(k)) => {}
                    None => missing.push(k.as_str()),
                }
            }
            if !missing.is_empty() {
                return Err(Error::Options(format!(
                    "no gradient reaches {} of the {} trained tensors (e.g. {}); the network's \
                     training path is broken",
                    missing.len(),
                    self.trained.len(),
                    missing[..missing.len().min(3)].join(", ")
                )));
            }
            times.backward += t0.elapsed();
        }
        drop(model);
        let t0 = Instant::now();
        if clips.len() > 1 {
            let scale = 1.0 / clips.len() as f32;
            for g in self.grads.iter_mut() {
                for x in g.iter_mut() {
                    *x *= scale;
                }
            }
        }
        times.backward += t0.elapsed();
        let t0 = Instant::now();
        let mut slices: Vec<&mut [f32]> = self
            .params
            .tensors
            .iter_mut()
            .filter(|(k, _)| is_trained(k))
            .map(|(_, t)| t.data.as_mut_slice())
            .collect();
        let grads: Vec<Option<&[f32]>> = self
            .grads
            .iter()
            .zip(&self.received)
            .map(|(g, &got)| got.then_some(g.as_slice()))
            .collect();
        self.adam.step(lr, &mut slices, &grads);
        times.update = t0.elapsed();
        Ok((loss_sum / clips.len() as f64, times))
    }
}

/// The inference network of some parameters.
fn inference_model(params: &Params, config: &EmoFaceConfig) -> Result<EmoFace> {
    Ok(EmoFace::with_config(
        &params.to_weights(config)?,
        config.clone(),
        Precision::F32,
    )?)
}

/// The seed of the regularisation draws of clip `k` of optimizer step `step` (1-based): a stream
/// of its own, whatever came before.
fn regularisation_seed(seed: u64, step: u64, k: usize) -> u64 {
    seed ^ REGULARISATION_SALT
        ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (k as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)
}

pub(super) fn load_clip(clip: &Clip, model: &EmoFace) -> Result<TrainClip> {
    let loaded = clip.load()?;
    if loaded.controls.is_empty() {
        return Err(Error::Options(format!(
            "{}: no labelled frames",
            clip.controls.display()
        )));
    }
    TrainClip::new(
        model,
        &loaded.speech,
        clip.emotion,
        loaded.controls.frames(),
        clip.audio.clone(),
    )
}
