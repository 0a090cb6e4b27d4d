//! ARKit blendshape weights and head/eye rotations, per frame, through [`crate::arkit`].
//!
//! - `.arkit.csv`: a header `time,EyeBlinkLeft,...,TongueOut,HeadYaw,...,RightEyeRoll`, then one row per
//!   frame: the time in seconds, the 52 weights (0..1) and the 9 rotations (radians).
//! - `.arkit.json`: `{"fps": 60, "blendshapes": [52 names], "rotations": [9 names], "rotation_unit":
//!   "radians", "frames": [[61 values], ...]}`, each frame the 52 weights then the 9 rotations: the values
//!   of a Live Link Face packet, in its order.

use serde::Serialize;

use super::push_number;
use crate::animation::Animation;
use crate::arkit::{self, NAMES, ROTATION_NAMES};

/// Render the ARKit CSV of an animation.
pub fn csv_string(anim: &Animation) -> String {
    let mut out = String::with_capacity((anim.len() + 1) * 62 * 9);
    out.push_str("time");
    for name in NAMES.iter().chain(ROTATION_NAMES.iter()) {
        out.push(',');
        out.push_str(name);
    }
    out.push('\n');
    for (t, frame) in anim.frames().iter().enumerate() {
        push_number(&mut out, t as f64 / f64::from(anim.fps()));
        for v in arkit::live_link_values(frame) {
            out.push(',');
            push_number(&mut out, f64::from(v));
        }
        out.push('\n');
    }
    out
}

#[derive(Serialize)]
struct ArkitJson {
    fps: u32,
    blendshapes: &'static [&'static str],
    rotations: &'static [&'static str],
    rotation_unit: &'static str,
    frames: Vec<Vec<f64>>,
}

/// Render the ARKit JSON of an animation.
pub fn json_string(anim: &Animation) -> String {
    let doc = ArkitJson {
        fps: anim.fps(),
        blendshapes: &NAMES,
        rotations: &ROTATION_NAMES,
        rotation_unit: "radians",
        frames: anim
            .frames()
            .iter()
            .map(|f| {
                arkit::live_link_values(f)
                    .iter()
                    // Six decimals, as the other formats: f32 noise in JSON helps no one.
                    .map(|&v| (f64::from(v) * 1e6).round() / 1e6)
                    .collect()
            })
            .collect(),
    };
    // Names and finite numbers always serialise.
    serde_json::to_string(&doc).unwrap_or_default()
}
