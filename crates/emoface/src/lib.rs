//! emoface: speech in, emotional MetaHuman face animation out.
//!
//! The data takes one road, and the modules follow it:
//!
//! ```text
//! audio (decode, mono, 16 kHz) ──> engine (acoustic | neural) ──> Animation (T x 174 @ 60 fps)
//!   emotion (label / timeline) ──┘                                   │
//!                                      post (savgol, blink, gaze) <──┘──> formats (txt, csv, json)
//! ```
//!
//! [`rig`] is the one place that knows the 174 columns; everything else asks it.

pub mod animation;
pub mod audio;
pub mod blink_stats;
pub mod emotion;
pub mod engine;
pub mod error;
pub mod formats;
pub mod post;
pub mod rig;

pub use animation::{Animation, FPS, Frame};
pub use emotion::{Emotion, EmotionLevel, EmotionTrack};
pub use error::{Error, Result};
pub use rig::{CONTROL_COUNT, Control, Region, Rig};
