//! Maya ATOM (`.atom`), the Animation Transfer format of Maya's atomImportExport plug-in
//! (`atomVersion 1.0`), whose importer can match the file's nodes to the scene's by name.
//!
//! ```text
//! atomVersion 1.0;
//! mayaVersion 2024;
//! timeUnit ntscf;
//! linearUnit cm;
//! angularUnit deg;
//! startTime 0;
//! endTime 239;
//! dagNode {
//!   CTRL_C_eye 0 0;
//!   anim translate.translateX translateX 0;
//!   animData {
//!     input time;
//!     ...
//!     keys {
//!       0 0 linear linear 1 1 0;
//!     }
//!   }
//!   anim translate.translateY translateY 1;
//!   animData {
//!     ...
//!   }
//! }
//! dagNode {
//!   CTRL_C_jaw 0 0;
//!   ...
//! }
//! ```
//!
//! As `atomWriter` writes it (devkit `atomImportExport/atomFileUtils.cpp`): one `dagNode` block per
//! face-board node, opened by `<node> <depth> <child count>;`, holding `anim <full attribute> <leaf
//! attribute> <attribute index>;` and the curve of each attribute. The depth and child count are 0:
//! they serve the importer's hierarchy matching, which depends on the scene's hierarchy; the name
//! matching (`match=string`, optionally with a prefix such as `MH:`) finds each node by its name among
//! the selected ones. Keys, units and range are those of the `.anim` export.

use std::fmt::Write as _;

use super::attributes_by_node;
use super::maya_anim::{MAYA_VERSION, full_attribute, push_curve, push_units_and_range};
use crate::animation::Animation;

/// Render the `.atom` text of an animation with at least one frame.
pub fn to_string(anim: &Animation) -> String {
    let mut out = String::with_capacity(anim.len() * 140 * 32);
    out.push_str("atomVersion 1.0;\n");
    let _ = writeln!(out, "mayaVersion {MAYA_VERSION};");
    push_units_and_range(&mut out, anim);
    for (node, attributes) in attributes_by_node() {
        let _ = writeln!(out, "dagNode {{\n  {node} 0 0;");
        for (attr_index, (attribute, column)) in attributes.into_iter().enumerate() {
            let _ = writeln!(
                out,
                "  anim {} {attribute} {attr_index};",
                full_attribute(attribute)
            );
            push_curve(&mut out, anim, column, "  ");
        }
        out.push_str("}\n");
    }
    out
}
