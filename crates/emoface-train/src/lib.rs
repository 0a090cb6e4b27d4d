//! emoface-train: EmoFace datasets, their validation, and the evaluation of engines against them.
//!
//! Score an engine's lip sync against a performance (here the weights-free engine on the 1.6 s
//! `tracked` clip of the lip-sync fixtures: this project's synthetic voice, five syllables, with
//! synthetic curves in a video tracker's layout; real performances are in `../shared/realdata`,
//! never committed):
//!
//! ```
//! use std::path::Path;
//!
//! use emoface::engine::AcousticEngine;
//! use emoface_train::lipsync::Performance;
//!
//! let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lipsync");
//! let data = Performance::open_manifest(&dir.join("MANIFEST.csv"))?;
//! let clip = data.clips.iter().find(|c| c.set == "tracked").expect("the manifest has a tracked clip");
//! let speech = emoface::audio::load(&clip.audio)?;
//! let prediction = clip.predict(&AcousticEngine::default(), &speech)?;
//! // The manifest gives 1.6 s: 1.6 * 60 = 96 frames at 60 fps.
//! assert_eq!(prediction.len(), 96);
//! // The jaw opens with the vowels as the curves' does (0.81 measured once; on the real dev set's
//! // video-tracked speakers the README gives 0.77).
//! assert!(clip.score(&prediction).jaw_r > 0.5);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//!
//! - [`dataset`]: the reference layout (`ROOT/WAV/<name>.wav` with `ROOT/VALID_CTR/<name>.txt`, the
//!   emotion from the first three letters of the name) or a CSV manifest; [`Dataset::check`] validates
//!   every clip up front and summarises the data per emotion (the paper's table 1).
//! - [`eval`]: mean absolute error of any [`emoface::engine::Engine`] over the full face, the mouth
//!   area and the eye area, per emotion and overall, before post-processing (the paper's metric).
//! - [`lipsync`]: lip sync on real speech against performances whose curves are not the rig's (a
//!   performance manifest or a Live Link Face take): jaw r, rounding r, best lag and the loudness
//!   envelope's baseline, per clip and per set, as the dev set's `score.py` defines them.
//!
//! - [`acoustic`]: fitting the weights-free engine's readout on performance data, with degraded
//!   copies, and its validation on sets and speakers left out of the fit.
//!
//! - [`init`]: fresh parameters for a network config, seeded and initialised as PyTorch and
//!   transformers initialise them, optionally with wav2vec 2.0 from a Hugging Face checkpoint.
//! - [`optim`]: Adam with PyTorch's semantics and StepLR.
//! - [`train`]: the training loop (batch 1 with gradient accumulation, the conv feature extractor
//!   frozen, MSE over the 174 values), validation, checkpoints, exact resume.
//! - [`metrics`]: the JSON-lines log and the loss-curve PNG.
//!
//! Every problem is an [`Error`] that names the file it is in, and the line where the file has lines.

pub mod acoustic;
pub mod dataset;
mod error;
pub mod eval;
pub mod init;
pub mod lipsync;
pub mod metrics;
pub mod optim;
pub mod train;

pub use dataset::{
    AUDIO_DIR, CONTROLS_DIR, CheckReport, Clip, Dataset, EmotionSummary, LoadedClip, Problem,
    SourceKind,
};
pub use error::{Error, Result};
pub use eval::{ClipScore, EvalReport, Mae, Scores, evaluate};
pub use init::Params;
pub use lipsync::{ClipFigures, LipSyncReport, Performance, PerformanceClip, SetFigures};
pub use train::{Event, Outcome, Resume, StepTimes, TrainClip, TrainOptions, Trainer};
