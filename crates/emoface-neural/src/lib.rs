//! The EmoFace network on candle: the reference checkpoint, exactly, in Rust.
//!
//! Load a checkpoint, make it an [`emoface::engine::Engine`] and animate a clip (here the committed
//! tiny test network, untrained, on a committed 4.6 s recording):
//!
//! ```
//! use std::path::Path;
//!
//! use emoface::engine::Engine;
//! use emoface_neural::{EmoFace, LongAudio, NeuralEngine};
//!
//! let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
//! let model = EmoFace::load(&dir.join("tests/fixtures/tiny_a.pth"))?;
//! let engine = NeuralEngine::new(model, LongAudio::Auto)?;
//! let speech = emoface::audio::load(&dir.join("../emoface/tests/fixtures/speech/speech_16k.wav"))?;
//! let animation = engine.animate(&speech, &emoface::Emotion::Happy.into())?;
//! // 74 154 samples at 16 kHz: floor(74 154 * 60 / 16 000) = 278 frames at 60 fps, each of every
//! // rig control.
//! assert_eq!(animation.len(), 278);
//! assert!(animation.frames().iter().all(|f| f.len() == emoface::CONTROL_COUNT));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//!
//! One module per component, named as the checkpoint's key tree:
//! [`audio_encoder`] (`audio_encoder.*`, wav2vec 2.0), [`emotion_encoder`] (`embed`, `emotion.*`),
//! [`audio2rig`] (`encoder.*`, both forms), [`model`] (the forward that joins them with `in_fn`,
//! `pos_encoder` and `out_fn`), [`regularisation`] (dropout, LayerDrop and SpecAugment in
//! training), [`checkpoint`] (reading and writing), [`config`] (sizes and form), [`device`]
//! (CPU or CUDA), [`engine`] (the [`emoface::engine::Engine`], with exact and windowed long-audio
//! paths) and [`stream`] (the engine on a live stream, with a windowed audio encoder). Every failure
//! is a [`NeuralError`].

pub mod audio2rig;
pub mod audio_encoder;
pub mod checkpoint;
pub mod config;
mod cpu;
pub mod device;
pub mod emotion_encoder;
pub mod engine;
mod error;
pub mod model;
mod nn;
pub mod regularisation;
pub mod stream;

pub use cpu::amx_available;
pub use nn::Precision;

pub use candle_core::Device;
pub use config::{Decoder, EmoFaceConfig, Form, Wav2Vec2Config};
pub use device::parse_device;
pub use engine::{LongAudio, NeuralEngine};
pub use error::NeuralError;
pub use model::EmoFace;
pub use regularisation::{Regularisation, TrainPass};
pub use stream::{NeuralStream, StreamSettings};
