//! The EmoFace network on candle: the reference checkpoint, exactly, in Rust.
//!
//! One module per component, named as the checkpoint's key tree:
//! [`audio_encoder`] (`audio_encoder.*`, wav2vec 2.0), [`emotion_encoder`] (`embed`, `emotion.*`),
//! [`audio2rig`] (`encoder.*`, both forms), [`model`] (the forward that joins them with `in_fn`,
//! `pos_encoder` and `out_fn`), [`regularisation`] (dropout, LayerDrop and SpecAugment in
//! training), [`checkpoint`] (reading and writing), [`config`] (sizes and form), [`device`]
//! (CPU or CUDA), [`engine`] (the [`emoface::engine::Engine`], with exact and windowed long-audio
//! paths) and [`stream`] (the engine on a live stream, with a windowed audio encoder).

pub mod audio2rig;
pub mod audio_encoder;
pub mod checkpoint;
pub mod config;
mod cpu;
pub mod device;
pub mod emotion_encoder;
pub mod engine;
pub mod model;
mod nn;
pub mod regularisation;
pub mod stream;

pub use cpu::amx_available;
pub use nn::Precision;

use std::path::PathBuf;

use thiserror::Error;

pub use candle_core::Device;
pub use config::{Decoder, EmoFaceConfig, Form, Wav2Vec2Config};
pub use device::parse_device;
pub use engine::{LongAudio, NeuralEngine};
pub use model::EmoFace;
pub use regularisation::{Regularisation, TrainPass};
pub use stream::{NeuralStream, StreamSettings};

/// Everything that can go wrong loading or running the network.
#[derive(Debug, Error)]
pub enum NeuralError {
    #[error("cannot read {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {}: {source}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {detail}", path.display())]
    Format { path: PathBuf, detail: String },
    #[error("checkpoint lacks tensor {0}")]
    Missing(String),
    #[error("checkpoint has tensors this model does not use: {}", .0.join(", "))]
    Extra(Vec<String>),
    #[error("tensor {name} has shape {found:?}, expected {expected}")]
    Shape {
        name: String,
        expected: String,
        found: Vec<usize>,
    },
    #[error("model config: {0}")]
    Config(String),
    #[error("invalid stream settings: {0}")]
    StreamSettings(String),
    #[error("clip of {samples} samples is shorter than the {min} (at 16 kHz) the network needs")]
    TooShort { samples: usize, min: usize },
    #[error("device {name:?}: {detail}")]
    Device { name: String, detail: String },
    #[error("tensor computation failed: {0}")]
    Candle(#[from] candle_core::Error),
}
