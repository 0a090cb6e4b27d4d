//! emoface: speech in, emotional MetaHuman face animation out.
//!
//! ```
//! use emoface::engine::AcousticEngine;
//! use emoface::output::Output;
//! use emoface::pipeline::{self, EmotionSpec};
//! use emoface::post::PostSettings;
//! use emoface::preview::PreviewOptions;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // Load: any format, mixed to mono, resampled to 16 kHz.
//! let clip = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/speech/speech_16k.wav");
//! let speech = emoface::audio::load(std::path::Path::new(clip))?;
//! // Engine: the weights-free one; the emotion as a user would type it.
//! let engine = AcousticEngine::default();
//! let emotion = EmotionSpec::Constant("happy:0.8".into()).track(0.5)?;
//! // Post: smoothing, blinks and gaze, then every value checked finite.
//! let anim = pipeline::animate(&engine, &speech, &emotion, &PostSettings::default())?;
//! assert_eq!(anim.len(), speech.frame_count());
//! // Write: the format follows the extension; the file appears whole or not at all.
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("face.csv");
//! Output::from_path(&path)?.write(&anim, Some(&speech), &path, &PreviewOptions::default())?;
//! assert_eq!(emoface::formats::read_file(&path)?.len(), anim.len());
//! # Ok(())
//! # }
//! ```
//!
//! The data takes one road, [`pipeline`], and the folders follow it:
//!
//! ```text
//! audio (decode, mono, 16 kHz) ──> engine (acoustic | neural) ──> Animation (T x 174 @ 60 fps)
//!   emotion (label / timeline) ──┘                                   │
//!                                      post (savgol, blink, gaze) <──┘──> output (formats, exports,
//!                                                                          previews; atomic writes)
//! ```
//!
//! - data: [`animation`], [`emotion`], [`rig`] (the one place that knows the 174 columns);
//! - the road: [`audio`] -> [`engine`] -> [`post`] -> [`output`] ([`output::formats`],
//!   [`exports`], `preview`), joined by [`pipeline`];
//! - many clips: [`batch`] (a manifest of clips, read by [`manifest`]); live audio: [`live`];
//! - features: `preview` (default; pictures, video, the HTML player) and `blink-stats` (default;
//!   blink measurement from landmarks), both drawing PNGs through `plot`.

pub mod animation;
pub mod audio;
pub mod batch;
#[cfg(feature = "blink-stats")]
pub mod blink_stats;
pub mod emotion;
pub mod engine;
pub mod error;
pub mod exports;
pub mod live;
pub mod manifest;
pub mod output;
pub mod pipeline;
#[cfg(feature = "plot")]
pub mod plot;
pub mod post;
#[cfg(feature = "preview")]
pub mod preview;
pub mod rig;

pub use animation::{Animation, FPS, Frame};
pub use emotion::{Emotion, EmotionLevel, EmotionTrack};
pub use error::{Error, Result};
pub use output::formats;
pub use rig::{CONTROL_COUNT, Control, Region, Rig};
