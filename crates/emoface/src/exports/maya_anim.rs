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
//! anim translate.translateX translateX CTRL_C_eye 0 0 0;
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
//! anim translate.translateY translateY CTRL_C_eye 0 0 1;
//! ...
//! anim translate.translateY translateY CTRL_C_jaw 1 0 0;
//! ```
//!
//! One `anim` block per face-board attribute: `anim <full attribute> <leaf attribute> <node> <row>
//! <child count> <attribute index>;`, then its curve, as the plug-in's `animWriter::writeAnim` writes a
//! clipboard item (devkit `animImportExport/animFileUtils.cpp`): `row` is the object's row on Maya's
//! animation clipboard, one row per node in the file's order; the child count is 0, since the nodes
//! are pasted flat; the attribute index counts the node's curves from 0. Maya's `pasteKey` puts row
//! `r` on the `r`-th selected object, so the controls must be selected in the file's order (the
//! README shows how); `.atom` ([`super::maya_atom`]) matches nodes by name instead.
//!
//! A key is `<frame> <value> <in tangent> <out tangent> <tangents locked> <weights locked>
//! <breakdown>;`; linear tangents need no angles. Frame 0 is time 0; `ntscf` is 60 frames a second.
//! Values are face-board units, which the plug-in takes as the file's `linearUnit` (cm, Maya's
//! default, so they paste unchanged).

use std::fmt::Write as _;

use super::{attributes_by_node, maya_frame, push_number};
use crate::animation::Animation;

/// The Maya version the header names; the plug-ins read it as information only.
pub(crate) const MAYA_VERSION: &str = "2024";

/// Render the `.anim` text of an animation with at least one frame.
pub fn to_string(anim: &Animation) -> String {
    let mut out = String::with_capacity(anim.len() * 140 * 32);
    out.push_str("animVersion 1.1;\n");
    let _ = writeln!(out, "mayaVersion {MAYA_VERSION};");
    push_units_and_range(&mut out, anim);
    for (row, (node, attributes)) in attributes_by_node().into_iter().enumerate() {
        for (attr_index, (attribute, column)) in attributes.into_iter().enumerate() {
            let _ = writeln!(
                out,
                "anim {} {attribute} {node} {row} 0 {attr_index};",
                full_attribute(attribute)
            );
            push_curve(&mut out, anim, column, "");
        }
    }
    out
}

/// `translate.translateY` for `translateY`: the compound parent, then the leaf, as Maya names the plug.
pub(crate) fn full_attribute(attribute: &str) -> String {
    format!(
        "{}.{attribute}",
        attribute.trim_end_matches(['X', 'Y', 'Z'])
    )
}

/// The header lines after the version lines: units (60 fps, cm, degrees) and the key range.
pub(crate) fn push_units_and_range(out: &mut String, anim: &Animation) {
    out.push_str("timeUnit ntscf;\nlinearUnit cm;\nangularUnit deg;\n");
    out.push_str("startTime 0;\nendTime ");
    push_number(out, maya_frame(anim, anim.len().saturating_sub(1)));
    out.push_str(";\n");
}

/// One `animData` block: the curve of a column, every frame keyed with linear tangents, each line
/// after `indent`.
pub(crate) fn push_curve(out: &mut String, anim: &Animation, column: usize, indent: &str) {
    for line in [
        "animData {",
        "  input time;",
        "  output linear;",
        "  weighted 0;",
        "  preInfinity constant;",
        "  postInfinity constant;",
        "  keys {",
    ] {
        out.push_str(indent);
        out.push_str(line);
        out.push('\n');
    }
    for (t, frame) in anim.frames().iter().enumerate() {
        out.push_str(indent);
        out.push_str("    ");
        push_number(out, maya_frame(anim, t));
        out.push(' ');
        push_number(out, f64::from(frame[column]));
        out.push_str(" linear linear 1 1 0;\n");
    }
    for line in ["  }", "}"] {
        out.push_str(indent);
        out.push_str(line);
        out.push('\n');
    }
}
