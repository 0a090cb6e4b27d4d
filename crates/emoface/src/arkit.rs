//! Apple ARKit's 52 face blendshapes, and head and eye rotations, from the MetaHuman face board.
//!
//! ARKit (and Live Link Face, which streams it to Unreal) describes a face with 52 blendshape weights
//! in 0..1 plus head and eye rotations. This module maps one [`Frame`] of face-board controls onto
//! them. The ARKit exports (`.arkit.csv`, `.arkit.json`) use it, and so will the Live Link output:
//! [`live_link_values`] gives the 61 floats of a Live Link Face packet in its order.
//!
//! # The mapping
//! Each blendshape is a weighted sum of face-board controls ([`MAPPING`], in [`NAMES`] order), clamped
//! to 0..1. A term takes a control's value, or only its positive or negative part for the signed
//! (-1..1) controls, so that one signed slider can feed two opposite shapes (`CTRL_C_jaw-translateX`
//! gives `JawLeft` when positive and `JawRight` when negative). Shapes that ARKit keeps per side take
//! the face board's control of that side; shapes ARKit keeps once (`JawOpen`, `MouthFunnel`,
//! `BrowInnerUp`, ...) average the two sides.
//!
//! Conventions of the face board, as read here: `+Y` is up, `+X` is toward the character's own left
//! (the viewer's right, the side where the board's `L` controls sit), blink goes from wide open (-1) to
//! shut (1). Left and right are the character's, as in ARKit.
//!
//! # Rotations
//! EmoFace does not move the head: the head yaw, pitch and roll are 0. The eyes turn with the gaze
//! controls: both eyes with `CTRL_C_eye-translateX/Y`, each eye further with its own
//! `CTRL_L_eye`/`CTRL_R_eye`. A control value of 1 is [`EYE_YAW_RANGE_RAD`] of yaw (toward the
//! character's left) or [`EYE_PITCH_RANGE_RAD`] of pitch (up); roll is 0. Angles are in radians.
//!
//! Names are ARKit's blendshape locations with an upper-case first letter, as Unreal's Live Link and
//! `EARFaceBlendShape` spell them (`EyeBlinkLeft` for ARKit's `eyeBlinkLeft`).

use std::sync::LazyLock;

use crate::animation::Frame;
use crate::rig::Rig;

/// Number of ARKit blendshapes.
pub const BLENDSHAPE_COUNT: usize = 52;

/// Number of rotation values after the blendshapes in a Live Link Face packet.
pub const ROTATION_COUNT: usize = 9;

/// The 52 blendshapes in Apple's order (the order of Live Link Face packets and `EARFaceBlendShape`).
pub const NAMES: [&str; BLENDSHAPE_COUNT] = [
    "EyeBlinkLeft",
    "EyeLookDownLeft",
    "EyeLookInLeft",
    "EyeLookOutLeft",
    "EyeLookUpLeft",
    "EyeSquintLeft",
    "EyeWideLeft",
    "EyeBlinkRight",
    "EyeLookDownRight",
    "EyeLookInRight",
    "EyeLookOutRight",
    "EyeLookUpRight",
    "EyeSquintRight",
    "EyeWideRight",
    "JawForward",
    "JawLeft",
    "JawRight",
    "JawOpen",
    "MouthClose",
    "MouthFunnel",
    "MouthPucker",
    "MouthLeft",
    "MouthRight",
    "MouthSmileLeft",
    "MouthSmileRight",
    "MouthFrownLeft",
    "MouthFrownRight",
    "MouthDimpleLeft",
    "MouthDimpleRight",
    "MouthStretchLeft",
    "MouthStretchRight",
    "MouthRollLower",
    "MouthRollUpper",
    "MouthShrugLower",
    "MouthShrugUpper",
    "MouthPressLeft",
    "MouthPressRight",
    "MouthLowerDownLeft",
    "MouthLowerDownRight",
    "MouthUpperUpLeft",
    "MouthUpperUpRight",
    "BrowDownLeft",
    "BrowDownRight",
    "BrowInnerUp",
    "BrowOuterUpLeft",
    "BrowOuterUpRight",
    "CheekPuff",
    "CheekSquintLeft",
    "CheekSquintRight",
    "NoseSneerLeft",
    "NoseSneerRight",
    "TongueOut",
];

/// The rotations that follow the blendshapes in a Live Link Face packet, in its order.
pub const ROTATION_NAMES: [&str; ROTATION_COUNT] = [
    "HeadYaw",
    "HeadPitch",
    "HeadRoll",
    "LeftEyeYaw",
    "LeftEyePitch",
    "LeftEyeRoll",
    "RightEyeYaw",
    "RightEyePitch",
    "RightEyeRoll",
];

/// Eye yaw at a horizontal gaze control value of 1: 40 degrees, about the eye's comfortable range.
pub const EYE_YAW_RANGE_RAD: f32 = 40.0 * std::f32::consts::PI / 180.0;

/// Eye pitch at a vertical gaze control value of 1: 30 degrees.
pub const EYE_PITCH_RANGE_RAD: f32 = 30.0 * std::f32::consts::PI / 180.0;

/// Which part of a control's value a term uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// The value as it is (for 0..1 controls).
    Value,
    /// `max(v, 0)`.
    Positive,
    /// `max(-v, 0)`: the size of a negative value.
    Negative,
}

impl Part {
    fn of(self, v: f32) -> f32 {
        match self {
            Part::Value => v,
            Part::Positive => v.max(0.0),
            Part::Negative => (-v).max(0.0),
        }
    }
}

/// One control's contribution to a blendshape: `weight * part(value)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Term {
    /// Face-board attribute, e.g. `CTRL_C_jaw-translateY`.
    pub control: &'static str,
    /// Which part of its value counts.
    pub part: Part,
    /// Weight of that part.
    pub weight: f32,
}

const fn v(control: &'static str, weight: f32) -> Term {
    Term {
        control,
        part: Part::Value,
        weight,
    }
}

const fn pos(control: &'static str, weight: f32) -> Term {
    Term {
        control,
        part: Part::Positive,
        weight,
    }
}

const fn neg(control: &'static str, weight: f32) -> Term {
    Term {
        control,
        part: Part::Negative,
        weight,
    }
}

/// The blendshapes as sums of face-board controls, in [`NAMES`] order.
pub const MAPPING: [&[Term]; BLENDSHAPE_COUNT] = [
    // EyeBlinkLeft .. EyeWideLeft
    &[pos("CTRL_L_eye_blink-translateY", 1.0)],
    &[
        neg("CTRL_C_eye-translateY", 1.0),
        neg("CTRL_L_eye-translateY", 1.0),
    ],
    // The left eye looks in (toward the nose) when the gaze goes to the character's right.
    &[
        neg("CTRL_C_eye-translateX", 1.0),
        neg("CTRL_L_eye-translateX", 1.0),
    ],
    &[
        pos("CTRL_C_eye-translateX", 1.0),
        pos("CTRL_L_eye-translateX", 1.0),
    ],
    &[
        pos("CTRL_C_eye-translateY", 1.0),
        pos("CTRL_L_eye-translateY", 1.0),
    ],
    &[
        v("CTRL_L_eye_squintInner-translateY", 1.0),
        v("CTRL_L_eye_lidPress-translateY", 0.5),
    ],
    &[neg("CTRL_L_eye_blink-translateY", 1.0)],
    // EyeBlinkRight .. EyeWideRight
    &[pos("CTRL_R_eye_blink-translateY", 1.0)],
    &[
        neg("CTRL_C_eye-translateY", 1.0),
        neg("CTRL_R_eye-translateY", 1.0),
    ],
    // The right eye looks in when the gaze goes to the character's left.
    &[
        pos("CTRL_C_eye-translateX", 1.0),
        pos("CTRL_R_eye-translateX", 1.0),
    ],
    &[
        neg("CTRL_C_eye-translateX", 1.0),
        neg("CTRL_R_eye-translateX", 1.0),
    ],
    &[
        pos("CTRL_C_eye-translateY", 1.0),
        pos("CTRL_R_eye-translateY", 1.0),
    ],
    &[
        v("CTRL_R_eye_squintInner-translateY", 1.0),
        v("CTRL_R_eye_lidPress-translateY", 0.5),
    ],
    &[neg("CTRL_R_eye_blink-translateY", 1.0)],
    // JawForward, JawLeft, JawRight, JawOpen
    &[pos("CTRL_C_jaw_fwdBack-translateY", 1.0)],
    &[pos("CTRL_C_jaw-translateX", 1.0)],
    &[neg("CTRL_C_jaw-translateX", 1.0)],
    &[
        v("CTRL_C_jaw-translateY", 1.0),
        v("CTRL_C_jaw_openExtreme-translateY", 0.25),
    ],
    // MouthClose: lips held together (while the jaw may be open).
    &[
        v("CTRL_L_mouth_lipsTogetherU-translateY", 0.25),
        v("CTRL_L_mouth_lipsTogetherD-translateY", 0.25),
        v("CTRL_R_mouth_lipsTogetherU-translateY", 0.25),
        v("CTRL_R_mouth_lipsTogetherD-translateY", 0.25),
    ],
    // MouthFunnel, MouthPucker
    &[
        v("CTRL_L_mouth_funnelU-translateY", 0.25),
        v("CTRL_L_mouth_funnelD-translateY", 0.25),
        v("CTRL_R_mouth_funnelU-translateY", 0.25),
        v("CTRL_R_mouth_funnelD-translateY", 0.25),
    ],
    &[
        v("CTRL_L_mouth_purseU-translateY", 0.25),
        v("CTRL_L_mouth_purseD-translateY", 0.25),
        v("CTRL_R_mouth_purseU-translateY", 0.25),
        v("CTRL_R_mouth_purseD-translateY", 0.25),
    ],
    // MouthLeft, MouthRight
    &[pos("CTRL_C_mouth-translateX", 1.0)],
    &[neg("CTRL_C_mouth-translateX", 1.0)],
    // MouthSmileLeft/Right: corners pulled out and up.
    &[
        v("CTRL_L_mouth_cornerPull-translateY", 1.0),
        v("CTRL_L_mouth_sharpCornerPull-translateY", 0.5),
        pos("CTRL_L_mouth_corner-translateY", 1.0),
    ],
    &[
        v("CTRL_R_mouth_cornerPull-translateY", 1.0),
        v("CTRL_R_mouth_sharpCornerPull-translateY", 0.5),
        pos("CTRL_R_mouth_corner-translateY", 1.0),
    ],
    // MouthFrownLeft/Right: corners pulled down.
    &[
        v("CTRL_L_mouth_cornerDepress-translateY", 1.0),
        neg("CTRL_L_mouth_corner-translateY", 1.0),
    ],
    &[
        v("CTRL_R_mouth_cornerDepress-translateY", 1.0),
        neg("CTRL_R_mouth_corner-translateY", 1.0),
    ],
    // MouthDimpleLeft/Right
    &[v("CTRL_L_mouth_dimple-translateY", 1.0)],
    &[v("CTRL_R_mouth_dimple-translateY", 1.0)],
    // MouthStretchLeft/Right
    &[v("CTRL_L_mouth_stretch-translateY", 1.0)],
    &[v("CTRL_R_mouth_stretch-translateY", 1.0)],
    // MouthRollLower, MouthRollUpper: lips rolled in (the sliders' positive side).
    &[
        pos("CTRL_L_mouth_lipsRollD-translateY", 0.5),
        pos("CTRL_R_mouth_lipsRollD-translateY", 0.5),
    ],
    &[
        pos("CTRL_L_mouth_lipsRollU-translateY", 0.5),
        pos("CTRL_R_mouth_lipsRollU-translateY", 0.5),
    ],
    // MouthShrugLower, MouthShrugUpper: the chin raising the lips.
    &[
        v("CTRL_L_jaw_ChinRaiseD-translateY", 0.5),
        v("CTRL_R_jaw_ChinRaiseD-translateY", 0.5),
    ],
    &[
        v("CTRL_L_jaw_ChinRaiseU-translateY", 0.5),
        v("CTRL_R_jaw_ChinRaiseU-translateY", 0.5),
    ],
    // MouthPressLeft/Right
    &[
        v("CTRL_L_mouth_pressU-translateY", 0.5),
        v("CTRL_L_mouth_pressD-translateY", 0.5),
    ],
    &[
        v("CTRL_R_mouth_pressU-translateY", 0.5),
        v("CTRL_R_mouth_pressD-translateY", 0.5),
    ],
    // MouthLowerDownLeft/Right, MouthUpperUpLeft/Right
    &[v("CTRL_L_mouth_lowerLipDepress-translateY", 1.0)],
    &[v("CTRL_R_mouth_lowerLipDepress-translateY", 1.0)],
    &[v("CTRL_L_mouth_upperLipRaise-translateY", 1.0)],
    &[v("CTRL_R_mouth_upperLipRaise-translateY", 1.0)],
    // BrowDownLeft/Right, BrowInnerUp, BrowOuterUpLeft/Right
    &[v("CTRL_L_brow_down-translateY", 1.0)],
    &[v("CTRL_R_brow_down-translateY", 1.0)],
    &[
        v("CTRL_L_brow_raiseIn-translateY", 0.5),
        v("CTRL_R_brow_raiseIn-translateY", 0.5),
    ],
    &[v("CTRL_L_brow_raiseOut-translateY", 1.0)],
    &[v("CTRL_R_brow_raiseOut-translateY", 1.0)],
    // CheekPuff: air blown into the cheeks (the suck/blow sliders' positive side).
    &[
        pos("CTRL_L_mouth_suckBlow-translateY", 0.5),
        pos("CTRL_R_mouth_suckBlow-translateY", 0.5),
    ],
    // CheekSquintLeft/Right
    &[v("CTRL_L_eye_cheekRaise-translateY", 1.0)],
    &[v("CTRL_R_eye_cheekRaise-translateY", 1.0)],
    // NoseSneerLeft/Right
    &[v("CTRL_L_nose_wrinkleUpper-translateY", 1.0)],
    &[v("CTRL_R_nose_wrinkleUpper-translateY", 1.0)],
    // TongueOut
    &[pos("CTRL_C_tongue_inOut-translateY", 1.0)],
];

/// [`MAPPING`] with control names resolved to columns, once.
static RESOLVED: LazyLock<Vec<Vec<(usize, Part, f32)>>> = LazyLock::new(|| {
    let rig = Rig::metahuman();
    MAPPING
        .iter()
        .map(|terms| {
            terms
                .iter()
                .map(|t| (rig.column(t.control), t.part, t.weight))
                .collect()
        })
        .collect()
});

/// Columns of the gaze controls: both eyes, then left and right eye, X and Y.
struct GazeColumns {
    both: (usize, usize),
    left: (usize, usize),
    right: (usize, usize),
}

static GAZE: LazyLock<GazeColumns> = LazyLock::new(|| {
    let rig = Rig::metahuman();
    let xy = |node: &str| {
        (
            rig.column(&format!("{node}-translateX")),
            rig.column(&format!("{node}-translateY")),
        )
    };
    GazeColumns {
        both: xy("CTRL_C_eye"),
        left: xy("CTRL_L_eye"),
        right: xy("CTRL_R_eye"),
    }
});

/// The 52 blendshape weights of one frame, in [`NAMES`] order, each in 0..1.
pub fn weights(frame: &Frame) -> [f32; BLENDSHAPE_COUNT] {
    let mut out = [0.0; BLENDSHAPE_COUNT];
    for (w, terms) in out.iter_mut().zip(RESOLVED.iter()) {
        let sum: f32 = terms
            .iter()
            .map(|&(column, part, weight)| weight * part.of(frame[column]))
            .sum();
        *w = sum.clamp(0.0, 1.0);
    }
    out
}

/// Yaw, pitch and roll of one eye, radians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EyeRotation {
    /// Positive toward the character's left.
    pub yaw: f32,
    /// Positive up.
    pub pitch: f32,
    /// Always 0: the face board does not roll the eyes.
    pub roll: f32,
}

/// The left and right eye's rotations in one frame (see the module's "Rotations").
pub fn eye_rotations(frame: &Frame) -> (EyeRotation, EyeRotation) {
    let g = &*GAZE;
    let eye = |own: (usize, usize)| {
        let x = (frame[g.both.0] + frame[own.0]).clamp(-1.0, 1.0);
        let y = (frame[g.both.1] + frame[own.1]).clamp(-1.0, 1.0);
        EyeRotation {
            yaw: x * EYE_YAW_RANGE_RAD,
            pitch: y * EYE_PITCH_RANGE_RAD,
            roll: 0.0,
        }
    };
    (eye(g.left), eye(g.right))
}

/// The 9 rotations in [`ROTATION_NAMES`] order: head (always 0), left eye, right eye.
pub fn rotations(frame: &Frame) -> [f32; ROTATION_COUNT] {
    let (l, r) = eye_rotations(frame);
    [
        0.0, 0.0, 0.0, l.yaw, l.pitch, l.roll, r.yaw, r.pitch, r.roll,
    ]
}

/// The 61 values of a Live Link Face packet: the 52 [`weights`], then the 9 [`rotations`].
pub fn live_link_values(frame: &Frame) -> [f32; BLENDSHAPE_COUNT + ROTATION_COUNT] {
    let mut out = [0.0; BLENDSHAPE_COUNT + ROTATION_COUNT];
    out[..BLENDSHAPE_COUNT].copy_from_slice(&weights(frame));
    out[BLENDSHAPE_COUNT..].copy_from_slice(&rotations(frame));
    out
}
