//! Unreal Engine CurveTable CSV (`.ue.csv`).
//!
//! Unreal's CurveTable import skips the first cell of the first row and reads the rest of that row as
//! the keys' times; every further row is one curve: its name, then one value per time. Times must be
//! distinct and every row must have as many values as there are times. So:
//!
//! ```text
//! ,0,0.016667,0.033333,...
//! CTRL_C_eye-translateX,0,0.001,0.0021,...
//! CTRL_C_jaw-translateY,0,0.012,0.05,...
//! ```
//!
//! Times are seconds from the start; one row per face-board attribute, named as the rig names it.
//! Import it as a CurveTable (linear interpolation gives exactly the frames' values).

use super::{attributes_by_node, push_number};
use crate::animation::Animation;

/// Render the CurveTable CSV of an animation with at least one frame.
pub fn to_string(anim: &Animation) -> String {
    let mut out = String::with_capacity(anim.len() * 140 * 9);
    for t in 0..anim.len() {
        out.push(',');
        push_number(&mut out, t as f64 / f64::from(anim.fps()));
    }
    out.push('\n');
    for (node, attrs) in attributes_by_node() {
        for (attribute, column) in attrs {
            out.push_str(node);
            out.push('-');
            out.push_str(attribute);
            for frame in anim.frames() {
                out.push(',');
                push_number(&mut out, f64::from(frame[column]));
            }
            out.push('\n');
        }
    }
    out
}
