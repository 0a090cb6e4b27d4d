//! A Maya Python script that keys the face board, for users without the animImportExport plug-in.
//!
//! The script holds the animation as data (`ATTRIBUTES`, one `node.attribute` per column, and `FRAMES`,
//! one row of values per frame) and a short loop that sets the time unit to `ntscf` (60 fps), clears the
//! attributes' old keys and keys every frame with `maya.cmds.setKeyframe`, linear tangents, from Maya
//! frame `START_FRAME` (0; edit it to start elsewhere). `NAMESPACE` prefixes the node names for a
//! referenced face board (`"MH:"`). Attributes missing from the scene are skipped with one warning.
//! It runs in Maya's Script Editor (Python tab) or with `exec(open(path).read())`, Python 2 or 3.

use std::fmt::Write as _;

use super::{attributes_by_node, maya_frame, push_number};
use crate::animation::Animation;

/// The loop that applies the data; `FRAME_STEP` is Maya frames per animation frame.
const APPLY: &str = r#"

def apply():
    cmds.currentUnit(time="ntscf")
    missing = []
    keyed = 0
    for column, attribute in enumerate(ATTRIBUTES):
        plug = NAMESPACE + attribute
        if not cmds.objExists(plug):
            missing.append(plug)
            continue
        node, attr = plug.rsplit(".", 1)
        cmds.cutKey(node, attribute=attr, clear=True)
        for row, values in enumerate(FRAMES):
            cmds.setKeyframe(
                node,
                attribute=attr,
                time=START_FRAME + row * FRAME_STEP,
                value=values[column],
                inTangentType="linear",
                outTangentType="linear",
            )
        keyed += 1
    last = START_FRAME + (len(FRAMES) - 1) * FRAME_STEP
    cmds.playbackOptions(minTime=START_FRAME, maxTime=last)
    print("emoface: keyed %d attributes on frames %g to %g" % (keyed, START_FRAME, last))
    if missing:
        cmds.warning(
            "emoface: %d face-board attributes are not in the scene, e.g. %s"
            % (len(missing), missing[0])
        )


apply()
"#;

/// Render the script for an animation with at least one frame.
pub fn to_string(anim: &Animation) -> String {
    let nodes = attributes_by_node();
    let columns: Vec<usize> = nodes
        .iter()
        .flat_map(|(_, attrs)| attrs.iter().map(|&(_, c)| c))
        .collect();
    let mut out = String::with_capacity(anim.len() * columns.len() * 9 + 16_384);
    let _ = write!(
        out,
        r#""""Keys a MetaHuman face board with an emoface animation.

{frames} frames at {fps} fps ({seconds:.2} s) on {attrs} face-board attributes. Run it in Maya's Script
Editor (Python tab) in a scene with the MetaHuman face board (CTRL_C_jaw, CTRL_L_mouth_cornerPull, ...),
or with exec(open(path).read()). Keys go on Maya frames START_FRAME, START_FRAME + FRAME_STEP, ... at
60 fps (ntscf) with linear tangents; keys already on these attributes are replaced.
"""
from maya import cmds

# Maya frame of the first animation frame.
START_FRAME = 0
# Prefix of the face-board nodes, e.g. "MH:" when the MetaHuman is referenced.
NAMESPACE = ""
# Maya frames (at 60 fps) from one animation frame to the next.
FRAME_STEP = "#,
        frames = anim.len(),
        fps = anim.fps(),
        seconds = anim.duration_s(),
        attrs = columns.len(),
    );
    push_number(&mut out, maya_frame(anim, 1));
    out.push_str("\n\n# One face-board attribute per column of FRAMES.\nATTRIBUTES = [\n");
    for (node, attrs) in &nodes {
        for (attribute, _) in attrs {
            let _ = writeln!(out, "    \"{node}.{attribute}\",");
        }
    }
    out.push_str("]\n\n# One row per animation frame.\nFRAMES = [\n");
    for frame in anim.frames() {
        out.push_str("    [");
        for (i, &c) in columns.iter().enumerate() {
            if i > 0 {
                out.push_str(", ");
            }
            push_number(&mut out, f64::from(frame[c]));
        }
        out.push_str("],\n");
    }
    out.push_str("]\n");
    out.push_str(APPLY);
    out
}
