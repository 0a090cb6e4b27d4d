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
pub mod arkit;
pub mod audio;
pub mod batch;
pub mod blink_stats;
pub mod emotion;
pub mod engine;
pub mod error;
pub mod exports;
pub mod formats;
pub mod live_link;
pub mod output;
pub mod pipeline;
pub mod post;
pub mod preview;
pub mod rig;
pub mod stream;

pub use animation::{Animation, FPS, Frame};
pub use emotion::{Emotion, EmotionLevel, EmotionTrack};
pub use error::{Error, Result};
pub use rig::{CONTROL_COUNT, Control, Region, Rig};
