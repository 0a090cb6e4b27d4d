//! Procedural gaze (EmoFace post-processing step 3).
//!
//! The eyes start at the centre. After a hold of U{min_interval..=max_interval} frames they move, over
//! `move_frames` frames of linear interpolation, to a new point: the centre with probability
//! `centre_probability`, else radius U(min_radius, max_radius) at angle U(0, 2 pi). They then HOLD that
//! point until the next move, which starts after a new hold drawn the same way, and so on. (The
//! reference demo never updates its current point, so its eyes snap back to the centre after every move;
//! the paper's intent, holding the point, is built here instead.)
//!
//! Frame `j` (1-based) of a move shows `from + (to - from) * j / move_frames`; its last frame is the new
//! point exactly. Holds count exactly the frames between moves (the reference's counter runs one frame
//! longer, an off-by-one not kept). Intervals are in frames, whatever the clip's frame rate.
//!
//! The gaze OVERWRITES `CTRL_C_eye-translateX/Y` on every frame, as the reference does: the drawn points
//! are absolute positions (the centre, or 0.1..0.2 around it), speech says nothing about where a speaker
//! looks, and adding an engine's output to them would move the eyes off the drawn radii.

use std::f64::consts::TAU;

use rand::Rng;
use serde::{Deserialize, Serialize};

use rand_chacha::ChaCha8Rng;

use super::{GAZE_STREAM, PostError, stage_rng};
use crate::animation::Animation;
use crate::rig::Rig;

/// Control for where the eyes look, left to right.
pub const GAZE_X: &str = "CTRL_C_eye-translateX";
/// Control for where the eyes look, down to up.
pub const GAZE_Y: &str = "CTRL_C_eye-translateY";

/// How often, how fast and how far the eyes move.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GazeSettings {
    /// Shortest hold between moves, frames. Default 25.
    pub min_interval: usize,
    /// Longest hold between moves, frames. Default 45.
    pub max_interval: usize,
    /// Frames a move takes, at least 1. Default 5.
    pub move_frames: usize,
    /// Probability that a move goes back to the centre. Default 0.4.
    pub centre_probability: f64,
    /// Smallest distance of an off-centre point from the centre. Default 0.1.
    pub min_radius: f64,
    /// Largest distance of an off-centre point from the centre, at most 1 (the face board's range
    /// of the eye control). Default 0.2.
    pub max_radius: f64,
}

impl Default for GazeSettings {
    fn default() -> Self {
        Self {
            min_interval: 25,
            max_interval: 45,
            move_frames: 5,
            centre_probability: 0.4,
            min_radius: 0.1,
            max_radius: 0.2,
        }
    }
}

impl GazeSettings {
    /// Check that every value is usable.
    pub fn validate(&self) -> Result<(), PostError> {
        if self.min_interval > self.max_interval {
            return Err(PostError::GazeInterval {
                min_interval: self.min_interval,
                max_interval: self.max_interval,
            });
        }
        if self.move_frames == 0 {
            return Err(PostError::GazeMoveFrames);
        }
        if !(0.0..=1.0).contains(&self.centre_probability) {
            return Err(PostError::Probability {
                name: "gaze.centre_probability",
                value: self.centre_probability,
            });
        }
        for (name, value) in [
            ("gaze.min_radius", self.min_radius),
            ("gaze.max_radius", self.max_radius),
        ] {
            if !value.is_finite() {
                return Err(PostError::NotFinite { name, value });
            }
        }
        if self.min_radius < 0.0 || self.min_radius > self.max_radius || self.max_radius > 1.0 {
            return Err(PostError::GazeRadius {
                min_radius: self.min_radius,
                max_radius: self.max_radius,
            });
        }
        Ok(())
    }
}

/// One eye movement of a schedule; points are `[x, y]` on `CTRL_C_eye-translateX/Y`.
#[derive(Clone, Debug, PartialEq)]
pub struct GazeMove {
    /// First frame of the movement.
    pub start: usize,
    /// Frames held still before it, since the previous move ended (or the clip began).
    pub interval: usize,
    /// Point the eyes leave.
    pub from: [f64; 2],
    /// Point the eyes reach on the move's last frame and hold until the next move.
    pub to: [f64; 2],
}

impl GazeMove {
    /// Where the eyes are `step` frames into this move (1 = its first frame): linear from `from` to
    /// `to` over `move_frames` frames, then `to` exactly, held.
    pub fn point_at(&self, step: usize, move_frames: usize) -> [f64; 2] {
        if step < move_frames {
            let t = step as f64 / move_frames as f64;
            [
                self.from[0] + (self.to[0] - self.from[0]) * t,
                self.from[1] + (self.to[1] - self.from[1]) * t,
            ]
        } else {
            self.to
        }
    }
}

/// The endless sequence of eye movements a seed draws, in order. Offline and streaming
/// post-processing walk the same one.
pub struct GazeMoves {
    rng: ChaCha8Rng,
    settings: GazeSettings,
    current: [f64; 2],
    next_free: usize,
}

impl GazeMoves {
    /// The movements of `seed`; the settings must be valid.
    pub fn new(settings: &GazeSettings, seed: u64) -> Result<Self, PostError> {
        settings.validate()?;
        Ok(Self {
            rng: stage_rng(seed, GAZE_STREAM),
            settings: settings.clone(),
            current: [0.0, 0.0],
            next_free: 0,
        })
    }
}

impl Iterator for GazeMoves {
    type Item = GazeMove;

    fn next(&mut self) -> Option<GazeMove> {
        let s = &self.settings;
        let interval = self.rng.random_range(s.min_interval..=s.max_interval);
        let start = self.next_free.saturating_add(interval);
        let to = if self.rng.random_bool(s.centre_probability) {
            [0.0, 0.0]
        } else {
            let radius = self.rng.random_range(s.min_radius..=s.max_radius);
            let angle = self.rng.random_range(0.0..TAU);
            [radius * angle.cos(), radius * angle.sin()]
        };
        let from = std::mem::replace(&mut self.current, to);
        // move_frames >= 1, so the walk always moves on.
        self.next_free = start.saturating_add(s.move_frames);
        Some(GazeMove {
            start,
            interval,
            from,
            to,
        })
    }
}

/// The eye movements that start inside a clip of `len` frames, in order. The same seed gives the same
/// schedule, and a shorter clip gets a prefix of a longer clip's schedule.
pub fn gaze_schedule(
    len: usize,
    settings: &GazeSettings,
    seed: u64,
) -> Result<Vec<GazeMove>, PostError> {
    Ok(GazeMoves::new(settings, seed)?
        .take_while(|m| m.start < len)
        .collect())
}

/// Write the gaze that [`gaze_schedule`] draws for `anim` into `CTRL_C_eye-translateX/Y`, replacing what
/// was there on every frame.
pub fn add_gaze(anim: &mut Animation, settings: &GazeSettings, seed: u64) -> Result<(), PostError> {
    let moves = gaze_schedule(anim.len(), settings, seed)?;
    let rig = Rig::metahuman();
    let (cx, cy) = (rig.column(GAZE_X), rig.column(GAZE_Y));
    let frames = anim.frames_mut();
    let len = frames.len();

    let first_move = moves.first().map_or(len, |m| m.start);
    for frame in &mut frames[..first_move] {
        frame[cx] = 0.0;
        frame[cy] = 0.0;
    }
    for (i, m) in moves.iter().enumerate() {
        let end = moves.get(i + 1).map_or(len, |next| next.start);
        for (offset, frame) in frames[m.start..end].iter_mut().enumerate() {
            let step = offset + 1;
            // The target itself once reached, so a held point is exact, not a rounded interpolation.
            let point = m.point_at(step, settings.move_frames);
            frame[cx] = point[0] as f32;
            frame[cy] = point[1] as f32;
        }
    }
    Ok(())
}
