//! Maya `.anim`, the ASCII format of Maya's animImportExport plug-in (`animVersion 1.1`).
//!
//! ```text
//! animVersion 1.1;
//! mayaVersion 2024;
//! timeUnit ntscf;
//! linearUnit cm;
//! angularUnit deg;
//! startTime 0;
//! endTime 239;
//! anim translate.translateX translateX CTRL_C_jaw 0 0 0;
//! animData {
//!   input time;
//!   output linear;
//!   weighted 0;
//!   preInfinity constant;
//!   postInfinity constant;
//!   keys {
//!     0 0 linear linear 1 1 0;
//!     1 0.012 linear linear 1 1 0;
//!   }
//! }
//! ```
//!
//! One `anim` block per face-board attribute: `anim <full attribute> <leaf attribute> <node> <depth>
//! <child count> <attribute index on the node>;`, then its curve. A key is `<frame> <value> <in tangent>
//! <out tangent> <tangents locked> <weights locked> <breakdown>;`; linear tangents need no angles.
//! Frame 0 is time 0; `ntscf` is 60 frames a second. Values are face-board units, which the plug-in
//! takes as the file's `linearUnit` (cm, Maya's default, so they paste unchanged).

use std::fmt::Write as _;

use super::{attributes_by_node, maya_frame, push_number};
use crate::animation::Animation;

/// The Maya version the header names; the plug-in reads it as information only.
const MAYA_VERSION: &str = "2024";

/// Render the `.anim` text of an animation with at least one frame.
pub fn to_string(anim: &Animation) -> String {
    let mut out = String::with_capacity(anim.len() * 140 * 32);
    let last = anim.len().saturating_sub(1);
    out.push_str("animVersion 1.1;\n");
    let _ = writeln!(out, "mayaVersion {MAYA_VERSION};");
    out.push_str("timeUnit ntscf;\nlinearUnit cm;\nangularUnit deg;\n");
    out.push_str("startTime 0;\nendTime ");
    push_number(&mut out, maya_frame(anim, last));
    out.push_str(";\n");
    for (node, attributes) in attributes_by_node() {
        for (attr_index, (attribute, column)) in attributes.into_iter().enumerate() {
            // `translate.translateY`: the compound parent, then the leaf, as Maya names the plug.
            let parent = attribute.trim_end_matches(['X', 'Y', 'Z']);
            let _ = writeln!(
                out,
                "anim {parent}.{attribute} {attribute} {node} 0 0 {attr_index};"
            );
            out.push_str(
                "animData {\n  input time;\n  output linear;\n  weighted 0;\n  preInfinity constant;\n  postInfinity constant;\n  keys {\n",
            );
            for (t, frame) in anim.frames().iter().enumerate() {
                out.push_str("    ");
                push_number(&mut out, maya_frame(anim, t));
                out.push(' ');
                push_number(&mut out, f64::from(frame[column]));
                out.push_str(" linear linear 1 1 0;\n");
            }
            out.push_str("  }\n}\n");
        }
    }
    out
}
