//! Post-processing, the last stage before writing: the EmoFace paper's three steps, in its order.
//!
//! 1. [`savgol`]: Savitzky-Golay smoothing of all 174 channels along time (window 15, order 3, scipy's
//!    "nearest" edges).
//! 2. [`blink`]: procedural blinks on both blink controls, gaps drawn from a log-normal blink rate.
//! 3. [`gaze`]: procedural eye movements on `CTRL_C_eye-translateX/Y`.
//!
//! Every step can be switched off and tuned through [`PostSettings`], which users pass as a JSON file
//! (`--post-settings FILE`); a file names only what it changes:
//!
//! ```json
//! {"blink": {"mu": 3.2, "sigma": 0.4}, "gaze": null, "seed": 7}
//! ```
//!
//! Randomness: blink and gaze each run their own ChaCha8 generator, seeded with [`PostSettings::seed`] on
//! a stream of their own, so switching one off or retuning it leaves the other's output unchanged, and
//! the same settings give bitwise the same animation.

pub mod blink;
pub mod gaze;
pub mod savgol;
pub mod stream;

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::animation::Animation;

pub use blink::{Blink, BlinkSettings, Blinks, add_blinks, blink_schedule, blink_value};
pub use gaze::{GazeMove, GazeMoves, GazeSettings, add_gaze, gaze_schedule};
pub use savgol::{SavgolSettings, savgol_coefficients, savgol_filter, smooth};
pub use stream::PostStream;

/// ChaCha stream of the blink generator.
const BLINK_STREAM: u64 = 1;
/// ChaCha stream of the gaze generator.
const GAZE_STREAM: u64 = 2;

/// The generator of one random stage: one seed for the user, independent streams for the stages.
fn stage_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Settings of the whole post-processing stage; `None` switches a step off.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PostSettings {
    /// Savitzky-Golay smoothing of every channel.
    pub smooth: Option<SavgolSettings>,
    /// Procedural blinks.
    pub blink: Option<BlinkSettings>,
    /// Procedural gaze.
    pub gaze: Option<GazeSettings>,
    /// Seed of the blink and gaze generators.
    pub seed: u64,
}

impl Default for PostSettings {
    /// All three steps on, with the paper's values, seed 0.
    fn default() -> Self {
        Self {
            smooth: Some(SavgolSettings::default()),
            blink: Some(BlinkSettings::default()),
            gaze: Some(GazeSettings::default()),
            seed: 0,
        }
    }
}

impl PostSettings {
    /// Read and validate a JSON settings file. Fields it leaves out keep their defaults; `null` switches
    /// a step off; unknown fields are errors (they are usually typos).
    pub fn from_json_file(path: impl AsRef<Path>) -> Result<Self, PostError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| PostError::ReadSettings {
            path: path.to_owned(),
            source,
        })?;
        let settings: Self =
            serde_json::from_str(&text).map_err(|source| PostError::ParseSettings {
                path: path.to_owned(),
                source,
            })?;
        settings.validate()?;
        Ok(settings)
    }

    /// These settings as a pretty-printed JSON settings file, with every field written out.
    pub fn to_json(&self) -> String {
        // Only numbers, lists of numbers and options: serde_json has no way to fail on them (it writes a
        // non-finite number as null rather than erroring).
        serde_json::to_string_pretty(self).expect("post settings always serialise to JSON")
    }

    /// Check the settings of every step that is on.
    pub fn validate(&self) -> Result<(), PostError> {
        if let Some(s) = &self.smooth {
            s.validate()?;
        }
        if let Some(b) = &self.blink {
            b.validate()?;
        }
        if let Some(g) = &self.gaze {
            g.validate()?;
        }
        Ok(())
    }
}

/// Run the steps that are on, in the paper's order: smoothing, blink, gaze.
pub fn apply(anim: &mut Animation, settings: &PostSettings) -> Result<(), PostError> {
    // Everything is checked first so that bad settings leave the animation untouched.
    settings.validate()?;
    if let Some(s) = &settings.smooth {
        smooth(anim, s)?;
        // The cubic fit overshoots at sharp turns; keep every control inside the face board's range.
        anim.clamp_to_rig();
    }
    if let Some(b) = &settings.blink {
        add_blinks(anim, b, settings.seed)?;
    }
    if let Some(g) = &settings.gaze {
        add_gaze(anim, g, settings.seed)?;
    }
    Ok(())
}

/// Invalid post-processing settings, or a settings file that cannot be used.
#[derive(Debug, Error)]
pub enum PostError {
    #[error("cannot read post-processing settings file {}: {source}", path.display())]
    ReadSettings {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("invalid post-processing settings file {}: {source}", path.display())]
    ParseSettings {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("smooth.window must be odd, got {window}")]
    EvenWindow { window: usize },
    #[error(
        "smooth.window must be at most {} frames, got {window}",
        savgol::MAX_WINDOW
    )]
    WindowTooLarge { window: usize },
    #[error("smooth.window ({window}) must be larger than smooth.order ({order})")]
    WindowTooSmall { window: usize, order: usize },
    #[error("{name} must be a finite number, got {value}")]
    NotFinite { name: &'static str, value: f64 },
    #[error("blink.sigma must be greater than 0, got {sigma}")]
    BlinkSigma { sigma: f64 },
    #[error(
        "blink rates need 0 < min_rate <= max_rate (blinks per minute), got min_rate {min_rate} and \
         max_rate {max_rate}"
    )]
    BlinkRates { min_rate: f64, max_rate: f64 },
    #[error("blink.profile is empty: a blink needs at least one frame of multipliers")]
    EmptyBlinkProfile,
    #[error(
        "blink.profile[{index}] must be a multiplier from 0 (shut) to 1 (as it was), got {value}"
    )]
    BlinkProfileValue { index: usize, value: f32 },
    #[error(
        "gaze intervals need min_interval <= max_interval, got min_interval {min_interval} and \
         max_interval {max_interval}"
    )]
    GazeInterval {
        min_interval: usize,
        max_interval: usize,
    },
    #[error("gaze.move_frames must be at least 1")]
    GazeMoveFrames,
    #[error("{name} is a probability and must be in [0, 1], got {value}")]
    Probability { name: &'static str, value: f64 },
    #[error(
        "gaze radii need 0 <= min_radius <= max_radius <= 1 (the eye control's range), got \
         min_radius {min_radius} and max_radius {max_radius}"
    )]
    GazeRadius { min_radius: f64, max_radius: f64 },
}
