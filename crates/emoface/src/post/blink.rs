//! Procedural blinks (EmoFace post-processing step 2).
//!
//! The clip is walked from frame 0: the eyes stay as the engine left them for a gap, then blink, then a
//! new gap is drawn, and so on. For each gap a rate `r` (blinks per minute) is drawn from
//! LogNormal(mu, sigma), clamped to `[min_rate, max_rate]`, and the gap is `floor(60 * fps / r)` frames
//! (`floor(3600 / r)` at 60 fps). A blink multiplies the openness `1 - v` of both blink controls by the
//! profile, one multiplier per frame: `v = 1 - (1 - v) * k` (k = 0 is shut, 1 leaves the frame as it was).
//!
//! Timing: the first blink starts after one full gap, at frame `gap_0`; blink `i + 1` starts
//! `profile.len() + gap_{i+1}` frames after blink `i`, so the gap counts exactly the untouched frames
//! between blinks. (The reference demo's counter runs one frame longer, `gap + 1`; that off-by-one is
//! not kept.) A blink that runs past the end of the clip is cut; one that would start past it is not
//! drawn. As in the reference, the rate sets the gap, not the start-to-start period, so blinks come a
//! little less often than `r` (30 rather than 33.7 a minute at the median rate).

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use rand_chacha::ChaCha8Rng;

use super::{BLINK_STREAM, PostError, stage_rng};
use crate::animation::Animation;
use crate::rig::Rig;

/// Control that closes the left eye.
pub const LEFT_BLINK: &str = "CTRL_L_eye_blink-translateY";
/// Control that closes the right eye.
pub const RIGHT_BLINK: &str = "CTRL_R_eye_blink-translateY";

/// Blink-rate distribution, its clamp and the shape of one blink.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BlinkSettings {
    /// Mean of the log blink rate (blinks per minute). Default 3.518 (the paper's fit).
    pub mu: f64,
    /// Standard deviation of the log blink rate, > 0. Default 0.532.
    pub sigma: f64,
    /// Lowest rate used, blinks per minute, > 0. Default 15.
    pub min_rate: f64,
    /// Highest rate used, blinks per minute. Default 100.
    pub max_rate: f64,
    /// Multiplier of the eye openness on each frame of a blink; its length is the blink's duration.
    pub profile: Vec<f32>,
}

impl Default for BlinkSettings {
    fn default() -> Self {
        Self {
            mu: 3.518,
            sigma: 0.532,
            min_rate: 15.0,
            max_rate: 100.0,
            profile: vec![
                0.95, 0.75, 0.55, 0.3, 0.0, 0.05, 0.15, 0.25, 0.35, 0.45, 0.6, 0.75, 0.9,
            ],
        }
    }
}

impl BlinkSettings {
    /// Check that every value is usable.
    pub fn validate(&self) -> Result<(), PostError> {
        for (name, value) in [
            ("blink.mu", self.mu),
            ("blink.sigma", self.sigma),
            ("blink.min_rate", self.min_rate),
            ("blink.max_rate", self.max_rate),
        ] {
            if !value.is_finite() {
                return Err(PostError::NotFinite { name, value });
            }
        }
        if self.sigma <= 0.0 {
            return Err(PostError::BlinkSigma { sigma: self.sigma });
        }
        if self.min_rate <= 0.0 || self.min_rate > self.max_rate {
            return Err(PostError::BlinkRates {
                min_rate: self.min_rate,
                max_rate: self.max_rate,
            });
        }
        if self.profile.is_empty() {
            return Err(PostError::EmptyBlinkProfile);
        }
        if let Some((index, &value)) = self
            .profile
            .iter()
            .enumerate()
            .find(|(_, k)| !(0.0..=1.0).contains(*k))
        {
            return Err(PostError::BlinkProfileValue { index, value });
        }
        Ok(())
    }

    /// Frames of open eyes before a blink, for a rate drawn as `drawn_rate` blinks per minute:
    /// `floor(60 * fps / r)` with `r` clamped to `[min_rate, max_rate]`. Needs validated settings.
    fn gap_frames(&self, drawn_rate: f64, fps: u32) -> usize {
        let rate = drawn_rate.clamp(self.min_rate, self.max_rate);
        // `as` saturates: an absurdly low min_rate gives a gap longer than any clip, not a wrap.
        (60.0 * f64::from(fps) / rate).floor() as usize
    }
}

/// One blink of a schedule.
#[derive(Clone, Debug, PartialEq)]
pub struct Blink {
    /// Frame where the blink's first multiplier is applied.
    pub start: usize,
    /// The rate drawn from LogNormal(mu, sigma) for the gap before this blink, blinks per minute,
    /// before clamping.
    pub drawn_rate: f64,
    /// Untouched frames between the previous blink (or the clip's start) and this one.
    pub gap: usize,
}

/// The endless sequence of blinks a seed draws, in order: each waits a gap drawn from the log-normal
/// rate, then blinks for the profile's length. Offline and streaming post-processing walk the same one.
pub struct Blinks {
    rng: ChaCha8Rng,
    settings: BlinkSettings,
    fps: u32,
    next_free: usize,
}

impl Blinks {
    /// The blinks of `seed`; the settings must be valid.
    pub fn new(settings: &BlinkSettings, fps: u32, seed: u64) -> Result<Self, PostError> {
        settings.validate()?;
        Ok(Self {
            rng: stage_rng(seed, BLINK_STREAM),
            settings: settings.clone(),
            fps,
            next_free: 0,
        })
    }
}

impl Iterator for Blinks {
    type Item = Blink;

    fn next(&mut self) -> Option<Blink> {
        // LogNormal(mu, sigma) as exp(mu + sigma z): rand_distr's LogNormal, without its fallible
        // constructor (validate has already checked mu and sigma).
        let z: f64 = self.rng.sample(StandardNormal);
        let drawn_rate = (self.settings.mu + self.settings.sigma * z).exp();
        let gap = self.settings.gap_frames(drawn_rate, self.fps);
        let start = self.next_free.saturating_add(gap);
        // The profile is never empty, so the walk always moves on.
        self.next_free = start.saturating_add(self.settings.profile.len());
        Some(Blink {
            start,
            drawn_rate,
            gap,
        })
    }
}

/// A blink multiplier applied to a blink control: `k = 1` leaves it, `k = 0` shuts the eye.
pub fn blink_value(value: f32, k: f32) -> f32 {
    1.0 - (1.0 - value) * k
}

/// The blinks that start inside a clip of `len` frames at `fps`, in order. The same seed gives the same
/// schedule, and a shorter clip gets a prefix of a longer clip's schedule.
pub fn blink_schedule(
    len: usize,
    fps: u32,
    settings: &BlinkSettings,
    seed: u64,
) -> Result<Vec<Blink>, PostError> {
    Ok(Blinks::new(settings, fps, seed)?
        .take_while(|b| b.start < len)
        .collect())
}

/// Add blinks to both blink controls of `anim`, at the frames [`blink_schedule`] draws for it.
pub fn add_blinks(
    anim: &mut Animation,
    settings: &BlinkSettings,
    seed: u64,
) -> Result<(), PostError> {
    let schedule = blink_schedule(anim.len(), anim.fps(), settings, seed)?;
    let rig = Rig::metahuman();
    let columns = [rig.column(LEFT_BLINK), rig.column(RIGHT_BLINK)];
    let frames = anim.frames_mut();
    for blink in &schedule {
        // zip stops at the clip's end, which cuts a blink that runs past it.
        for (frame, &k) in frames[blink.start..].iter_mut().zip(&settings.profile) {
            for &column in &columns {
                frame[column] = blink_value(frame[column], k);
            }
        }
    }
    Ok(())
}
