//! The neural engine's flags and commands: `animate --model`, `convert`, `inspect`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use emoface::engine::AcousticSettings;
use emoface_neural::checkpoint::{self, Source};
use emoface_neural::engine::DEFAULT_OVERLAP_S;
use emoface_neural::{Decoder, Device, EmoFace, Form, LongAudio, Precision};

use crate::engine::{BoxedEngine, EngineSpec, load};

/// `animate` flags that select and tune the neural engine.
#[derive(Args)]
pub struct ModelArgs {
    /// EmoFace checkpoint (.pth from the reference code, or .safetensors from `emoface convert`):
    /// runs the neural network instead of the weights-free engine.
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

#[derive(Clone, Copy, ValueEnum)]
pub enum FormArg {
    Reference,
    Intended,
}

#[derive(Args)]
pub struct ConvertArgs {
    /// Checkpoint to read (.pth or .safetensors).
    input: PathBuf,
    /// safetensors file to write, with the model's form and sizes in its metadata.
    output: PathBuf,
    /// Record this form instead of the input's (a reference checkpoint means `reference`).
    #[arg(long, value_enum)]
    form: Option<FormArg>,
}

/// `emoface convert IN OUT.safetensors`: check the model, then write it with its config.
pub fn convert(args: ConvertArgs) -> Result<()> {
    if args.output.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        bail!(
            "{}: the output must be a .safetensors file",
            args.output.display()
        );
    }
    let weights = load(&args.input)?;
    let mut config = EmoFace::from_weights(&weights)
        .with_context(|| format!("{}", args.input.display()))?
        .config()
        .clone();
    if let Some(form) = args.form {
        config.form = match form {
            FormArg::Reference => Form::Reference,
            FormArg::Intended => Form::Intended,
        };
    }
    checkpoint::save_safetensors(&weights.tensors()?, &config, &args.output)?;
    eprintln!(
        "wrote {} ({} form, {} parameters)",
        args.output.display(),
        config.form.name(),
        weights.parameter_count()
    );
    Ok(())
}

#[derive(Args)]
pub struct InspectArgs {
    /// Checkpoint (.pth or .safetensors).
    model: PathBuf,
}

/// `emoface inspect MODEL`: format, form, sizes, parameter count.
pub fn inspect(args: InspectArgs) -> Result<()> {
    let weights = load(&args.model)?;
    let model =
        EmoFace::from_weights(&weights).with_context(|| format!("{}", args.model.display()))?;
    let c = model.config();
    let a = &c.audio;
    let format = match &weights.source {
        Source::Pth { nested_key: None } => "PyTorch state_dict (.pth)".to_string(),
        Source::Pth {
            nested_key: Some(k),
        } => format!("PyTorch state_dict under key {k:?} (.pth)"),
        Source::Safetensors => "safetensors".to_string(),
    };
    let sizes_from = if weights.config.is_some() {
        "metadata"
    } else {
        "tensor shapes (heads = width / 64)"
    };
    println!("file        {}", args.model.display());
    println!("format      {format}");
    if weights.legacy_weight_norm {
        println!("weight norm weight_g / weight_v (older transformers)");
    }
    println!("form        {} (sizes from {sizes_from})", c.form.name());
    println!("wav2vec 2.0 {a}");
    println!("emotion     embedding {} -> {}", c.emotion_dim, c.d_model);
    match c.decoder {
        Decoder::Transformer => println!(
            "Audio2Rig   {} layers, width {}, {} heads, FFN {}",
            c.layers, c.d_model, c.heads, c.ffn_dim
        ),
        Decoder::Lstm { layers } => {
            println!("decoder     LSTM, {layers} layers, width {}", c.d_model)
        }
        Decoder::Fc { layers } => println!(
            "decoder     fully connected, {layers} layers of width {} with ReLU",
            c.d_model
        ),
    }
    if !c.positional_encoding {
        println!("positions   no positional encoding");
    }
    println!("parameters  {}", weights.parameter_count());
    Ok(())
}
