//! Apple ARKit's 52 face blendshapes, and head and eye rotations, from the MetaHuman face board.
//!
//! ARKit (and Live Link Face, which streams it to Unreal) describes a face with 52 blendshape weights
//! in 0..1 plus head and eye rotations. This module maps one [`Frame`] of face-board controls onto
//! them. The ARKit exports (`.arkit.csv`, `.arkit.json`) and the Live Link output use it:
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
//! EmoFace does not move the head: the head yaw, pitch and roll are 0. The eyes turn as the eye-look
//! blendshapes say, in the conventions of Apple's Live Link Face app, measured on two real captures
//! (a UDP recording of 560 packets, aelzeiny/Animoji `experimentation/livelink.udp`, and a 679-frame
//! take, dwskillman/BlendFiles `MySlate_1_iPhone.csv`), where each eye's yaw and pitch follow its look
//! blendshapes with |r| > 0.99:
//!
//! - yaw is positive toward the subject's right: `LeftEyeYaw` = [`EYE_YAW_RAD_PER_WEIGHT`] x
//!   (`EyeLookInLeft` - `EyeLookOutLeft`), `RightEyeYaw` = [`EYE_YAW_RAD_PER_WEIGHT`] x
//!   (`EyeLookOutRight` - `EyeLookInRight`) (slopes 0.57-0.61 rad in the captures);
//! - pitch is positive looking down: [`EYE_PITCH_RAD_PER_WEIGHT`] x (`EyeLookDown` - `EyeLookUp`) of
//!   the eye (slopes 0.611-0.617 rad);
//! - roll is 0. Angles are in radians.
//!
//! The app also adds a per-calibration constant (up to 0.07 rad, the eyes' rest direction); emoface
//! leaves it out, so a centred gaze reads 0.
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

/// Eye yaw per unit of horizontal eye-look weight, radians: the mean slope of the two captures named
/// in the module's "Rotations" (0.581, 0.570, 0.591, 0.612).
pub const EYE_YAW_RAD_PER_WEIGHT: f32 = 0.59;

/// Eye pitch per unit of vertical eye-look weight, radians (slopes 0.611-0.617 in the captures).
pub const EYE_PITCH_RAD_PER_WEIGHT: f32 = 0.61;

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

/// The 52 blendshape weights of one frame, in [`NAMES`] order, each in 0..1.
pub fn weights(frame: &Frame) -> [f32; BLENDSHAPE_COUNT] {
    let mut out = [0.0; BLENDSHAPE_COUNT];
    for (w, terms) in out.iter_mut().zip(RESOLVED.iter()) {
        let sum: f32 = terms
            .iter()
            .map(|&(column, part, weight)| weight * part.of(frame[column]))
            .sum();
        // `+ 0.0` turns the -0 of an empty negative part into 0, which files then print plainly.
        *w = sum.clamp(0.0, 1.0) + 0.0;
    }
    out
}

/// Yaw, pitch and roll of one eye, radians, as Live Link Face sends them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EyeRotation {
    /// Positive toward the subject's right.
    pub yaw: f32,
    /// Positive looking down.
    pub pitch: f32,
    /// Always 0: the face board does not roll the eyes.
    pub roll: f32,
}

/// Position of a blendshape in [`NAMES`]; the names are constants, so a miss is a typo here.
pub(crate) const fn index(name: &str) -> usize {
    let mut i = 0;
    while i < BLENDSHAPE_COUNT {
        let (a, b) = (NAMES[i].as_bytes(), name.as_bytes());
        if a.len() == b.len() {
            let mut k = 0;
            while k < a.len() && a[k] == b[k] {
                k += 1;
            }
            if k == a.len() {
                return i;
            }
        }
        i += 1;
    }
    panic!("not an ARKit blendshape name");
}

/// The left and right eye's rotations, from the eye-look blendshapes (see the module's "Rotations").
pub fn eye_rotations(frame: &Frame) -> (EyeRotation, EyeRotation) {
    eye_rotations_of(&weights(frame))
}

fn eye_rotations_of(w: &[f32; BLENDSHAPE_COUNT]) -> (EyeRotation, EyeRotation) {
    // (look toward the subject's right, toward the left, down, up) of each eye.
    const LEFT: [usize; 4] = [
        index("EyeLookInLeft"),
        index("EyeLookOutLeft"),
        index("EyeLookDownLeft"),
        index("EyeLookUpLeft"),
    ];
    const RIGHT: [usize; 4] = [
        index("EyeLookOutRight"),
        index("EyeLookInRight"),
        index("EyeLookDownRight"),
        index("EyeLookUpRight"),
    ];
    let eye = |[right, left, down, up]: [usize; 4]| EyeRotation {
        yaw: EYE_YAW_RAD_PER_WEIGHT * (w[right] - w[left]),
        pitch: EYE_PITCH_RAD_PER_WEIGHT * (w[down] - w[up]),
        roll: 0.0,
    };
    (eye(LEFT), eye(RIGHT))
}

/// The 9 rotations in [`ROTATION_NAMES`] order: head (always 0), left eye, right eye.
pub fn rotations(frame: &Frame) -> [f32; ROTATION_COUNT] {
    rotations_of(&weights(frame))
}

fn rotations_of(w: &[f32; BLENDSHAPE_COUNT]) -> [f32; ROTATION_COUNT] {
    let (l, r) = eye_rotations_of(w);
    [
        0.0, 0.0, 0.0, l.yaw, l.pitch, l.roll, r.yaw, r.pitch, r.roll,
    ]
}

/// Name of value `i` of [`live_link_values`]: a blendshape of [`NAMES`], then a rotation of
/// [`ROTATION_NAMES`].
pub fn value_name(i: usize) -> Option<&'static str> {
    NAMES
        .get(i)
        .or_else(|| ROTATION_NAMES.get(i.wrapping_sub(BLENDSHAPE_COUNT)))
        .copied()
}

/// The 61 values of a Live Link Face packet: the 52 [`weights`], then the 9 [`rotations`].
pub fn live_link_values(frame: &Frame) -> [f32; BLENDSHAPE_COUNT + ROTATION_COUNT] {
    let w = weights(frame);
    let mut out = [0.0; BLENDSHAPE_COUNT + ROTATION_COUNT];
    out[..BLENDSHAPE_COUNT].copy_from_slice(&w);
    out[BLENDSHAPE_COUNT..].copy_from_slice(&rotations_of(&w));
    out
}
