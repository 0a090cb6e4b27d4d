//! The one place the command builds an engine: the weights-free engine (with its shipped readout or
//! one fitted by `emoface fit-acoustic`), or the neural network of a checkpoint, for every
//! subcommand that animates (`animate`, `batch`, `eval`, `serve`, `live`), and the flags that
//! choose it.

use std::path::Path;

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use emoface::engine::acoustic::readout::ArticulationModel;
use emoface::engine::{AcousticEngine, AcousticSettings, Engine};
use emoface_neural::checkpoint::{self, Source, Weights};
use emoface_neural::engine::DEFAULT_OVERLAP_S;
use emoface_neural::{Device, EmoFace, LongAudio, NeuralEngine, Precision, StreamSettings};

/// An engine for the commands that animate.
pub type BoxedEngine = Box<dyn Engine + Send + Sync>;

/// What to build: the weights-free engine with its settings, or a checkpoint with how to run it.
pub struct EngineSpec<'a> {
    /// Checkpoint of the neural engine, or a readout of the weights-free engine (`.json`); `None`
    /// for the weights-free engine with its shipped readout.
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

    /// Build it (a checkpoint or a readout is read and checked here).
    pub fn build(&self) -> Result<BoxedEngine> {
        let Some(path) = self.model else {
            return Ok(Box::new(AcousticEngine::new(self.acoustic.clone())?));
        };
        if is_readout(path) {
            return self.acoustic_with(path);
        }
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

    /// The weights-free engine with the readout in `path`; the neural engine's own settings are
    /// refused with it rather than ignored.
    fn acoustic_with(&self, path: &Path) -> Result<BoxedEngine> {
        if self.long != LongAudio::Auto
            || self.precision != Precision::F32
            || self.stream.is_some()
            || !self.device.is_cpu()
        {
            anyhow::bail!(
                "{}: a readout of the weights-free engine; --exact, --window-s, --precision, \
                 --device and the stream flags are for EmoFace checkpoints",
                path.display()
            );
        }
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let readout =
            ArticulationModel::from_json(&text).with_context(|| format!("{}", path.display()))?;
        Ok(Box::new(AcousticEngine::with_readout(
            self.acoustic.clone(),
            readout,
        )?))
    }
}

/// A model path that names a readout of the weights-free engine: a `.json` file.
pub fn is_readout(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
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

/// `animate` flags that select and tune the neural engine.
#[derive(Args)]
pub struct ModelArgs {
    /// EmoFace checkpoint (.pth from the reference code, or .safetensors from `emoface convert`):
    /// runs the neural network instead of the weights-free engine. A .json file is a readout of the
    /// weights-free engine (from `emoface fit-acoustic`), which then runs with it.
    #[arg(long, value_name = "MODEL")]
    model: Option<PathBuf>,
    /// Run the whole clip in one pass however long it is (default: whole clip up to 60 s, windows
    /// beyond).
    #[arg(long, requires = "model", conflicts_with = "window_s")]
    exact: bool,
    /// Run in overlapping windows of this many seconds, cross-faded (default for clips over 60 s: 20).
    #[arg(long, requires = "model", value_name = "SECONDS")]
    window_s: Option<f64>,
    /// Overlap of consecutive windows, in seconds.
    #[arg(long, requires = "window_s", default_value_t = DEFAULT_OVERLAP_S, value_name = "SECONDS")]
    overlap_s: f64,
    /// Arithmetic of the weight products: exact f32, or bf16 on Intel AMX (about twice as fast
    /// here, within about 0.02 of f32; see the README).
    #[arg(long, requires = "model", value_enum, default_value_t = PrecisionArg::F32)]
    precision: PrecisionArg,
    #[command(flatten)]
    device: DeviceArg,
}

/// `--device`, for the commands that run the neural engine.
#[derive(Args)]
pub struct DeviceArg {
    /// Where the network runs: cpu, or cuda (cuda:N for device N) in a build with `--features
    /// cuda`, in f32.
    #[arg(
        long = "device",
        requires = "model",
        default_value = "cpu",
        value_name = "DEVICE"
    )]
    name: String,
}

impl DeviceArg {
    pub fn device(&self) -> Result<Device> {
        Ok(emoface_neural::parse_device(&self.name)?)
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum PrecisionArg {
    F32,
    Bf16,
}

impl From<PrecisionArg> for Precision {
    fn from(p: PrecisionArg) -> Self {
        match p {
            PrecisionArg::F32 => Precision::F32,
            PrecisionArg::Bf16 => Precision::Bf16,
        }
    }
}

impl ModelArgs {
    /// The engine these flags ask for: the neural one with `--model`, else the weights-free one
    /// with `acoustic`.
    pub fn engine(&self, acoustic: AcousticSettings) -> Result<BoxedEngine> {
        let long = match (self.exact, self.window_s) {
            (true, _) => LongAudio::Exact,
            (false, Some(window_s)) => LongAudio::Windowed {
                window_s,
                overlap_s: self.overlap_s,
            },
            (false, None) => LongAudio::Auto,
        };
        EngineSpec {
            acoustic,
            long,
            precision: self.precision.into(),
            ..EngineSpec::new(self.model.as_deref(), self.device.device()?)
        }
        .build()
    }
}

/// `serve` and `live` flags that select the neural engine and set its stream.
#[derive(Args)]
pub struct StreamModelArgs {
    /// EmoFace checkpoint (.pth or .safetensors): stream the neural network instead of the
    /// weights-free engine.
    #[arg(long, value_name = "MODEL")]
    model: Option<PathBuf>,
    /// Arithmetic of the weight products. On 2 cores f32 keeps up at its default hop; bf16
    /// (Intel AMX) is about twice as fast, enough for shorter hops.
    #[arg(long, requires = "model", value_enum, default_value_t = PrecisionArg::F32)]
    precision: PrecisionArg,
    /// Seconds of audio in each window of the neural stream [default: 1].
    #[arg(long, requires = "model", value_name = "SECONDS")]
    context_s: Option<f64>,
    /// Frames the neural stream makes per window (60 fps) [default: 6 in bf16, 15 in f32].
    #[arg(long, requires = "model", value_name = "FRAMES")]
    hop_frames: Option<usize>,
    /// Seconds of audio past a hop's last frame that its window waits for [default: 0].
    #[arg(long, requires = "model", value_name = "SECONDS")]
    lookahead_s: Option<f64>,
    #[command(flatten)]
    device: DeviceArg,
}

impl StreamModelArgs {
    /// The neural engine when `--model` is given, else the weights-free one.
    pub fn engine(&self) -> Result<BoxedEngine> {
        EngineSpec {
            precision: self.precision.into(),
            stream: Some(StreamOverrides {
                context_s: self.context_s,
                hop_frames: self.hop_frames,
                lookahead_s: self.lookahead_s,
            }),
            ..EngineSpec::new(self.model.as_deref(), self.device.device()?)
        }
        .build()
    }
}
