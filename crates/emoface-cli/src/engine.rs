//! The one place the command builds an engine: the weights-free engine, or the neural network of a
//! checkpoint, for every subcommand that animates (`animate`, `batch`, `eval`, `serve`, `live`).

use std::path::Path;

use anyhow::{Context, Result};
use emoface::engine::{AcousticEngine, AcousticSettings, Engine};
use emoface_neural::checkpoint::{self, Source, Weights};
use emoface_neural::{Device, EmoFace, LongAudio, NeuralEngine, Precision, StreamSettings};

/// An engine for the commands that animate.
pub type BoxedEngine = Box<dyn Engine + Send + Sync>;

/// What to build: the weights-free engine with its settings, or a checkpoint with how to run it.
pub struct EngineSpec<'a> {
    /// Checkpoint of the neural engine; `None` for the weights-free engine.
    pub model: Option<&'a Path>,
    /// Settings of the weights-free engine.
    pub acoustic: AcousticSettings,
    /// How the neural engine takes long clips.
    pub long: LongAudio,
    /// Arithmetic of the neural engine's weight products.
    pub precision: Precision,
    /// Where the neural engine runs.
    pub device: Device,
    /// The neural stream's window, hop and look-ahead, for the commands that stream; `None` leaves
    /// the engine's own.
    pub stream: Option<StreamOverrides>,
}

/// Stream settings given on the command line; those left out are the precision's defaults.
#[derive(Clone, Copy, Debug, Default)]
pub struct StreamOverrides {
    pub context_s: Option<f64>,
    pub hop_frames: Option<usize>,
    pub lookahead_s: Option<f64>,
}

impl<'a> EngineSpec<'a> {
    /// The weights-free engine as designed, or `model` in f32 on `device` with whole clips up to
    /// 60 s and windows beyond.
    pub fn new(model: Option<&'a Path>, device: Device) -> Self {
        Self {
            model,
            acoustic: AcousticSettings::default(),
            long: LongAudio::Auto,
            precision: Precision::F32,
            device,
            stream: None,
        }
    }

    /// Build it (a checkpoint is read and checked here).
    pub fn build(&self) -> Result<BoxedEngine> {
        let Some(path) = self.model else {
            return Ok(Box::new(AcousticEngine::new(self.acoustic.clone())?));
        };
        let weights = load(path)?.on(&self.device);
        let model = EmoFace::from_weights_with(&weights, self.precision)
            .with_context(|| format!("{}", path.display()))?;
        let stream = self.stream.map(|o| {
            let defaults = StreamSettings::for_precision(model.precision());
            StreamSettings {
                context_s: o.context_s.unwrap_or(defaults.context_s),
                hop_frames: o.hop_frames.unwrap_or(defaults.hop_frames),
                lookahead_s: o.lookahead_s.unwrap_or(defaults.lookahead_s),
            }
        });
        let engine = NeuralEngine::new(model, self.long)?;
        Ok(Box::new(match stream {
            Some(settings) => engine.with_stream_settings(settings)?,
            None => engine,
        }))
    }
}

/// Read a checkpoint, saying when its state_dict sat under a key.
pub fn load(path: &Path) -> Result<Weights> {
    let weights = checkpoint::load(path)?;
    if let Source::Pth {
        nested_key: Some(key),
    } = &weights.source
    {
        eprintln!(
            "note: {}: state_dict read from the key {key:?}",
            path.display()
        );
    }
    Ok(weights)
}
