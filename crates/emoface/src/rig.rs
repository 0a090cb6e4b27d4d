//! The MetaHuman face board as EmoFace drives it: 174 controller attributes in the reference column order.
//!
//! This module is the one place that knows column indices. Everything else asks the [`Rig`] by name or
//! by [`Region`].
//!
//! # The duplicated names
//! In the reference order, columns 25/27 are both `CTRL_C_tongue_tip-translateX` and 26/28 are both
//! `CTRL_C_tongue_tip-translateY` (the reference dataset carries two values for one attribute). All 174
//! columns are kept, so that files round-trip with the reference. Formats that key columns by name use
//! [`Rig::column_key`]: the first occurrence keeps its plain name and the second gets the suffix `#2`
//! (`CTRL_C_tongue_tip-translateX#2`); [`Rig::column_of_key`] reads both back. Exporters that target a real
//! attribute (one value per attribute and frame) take the later column, as the reference Maya script does
//! when it sets the attributes in column order; see [`Rig::attribute_columns`].

use std::borrow::Cow;
use std::sync::LazyLock;

/// Number of controls in the reference column order.
pub const CONTROL_COUNT: usize = 174;

/// Suffix that marks the second column of a duplicated attribute name in name-keyed formats.
pub const DUPLICATE_SUFFIX: &str = "#2";

/// The reference column order (EmoFace's `VALID_CTR` files).
const CONTROL_NAMES: [&str; CONTROL_COUNT] = [
    "CTRL_C_eye-translateX",
    "CTRL_C_eye-translateY",
    "CTRL_C_eye_parallelLook-translateY",
    "CTRL_C_jaw-translateX",
    "CTRL_C_jaw-translateY",
    "CTRL_C_jaw_fwdBack-translateY",
    "CTRL_C_jaw_openExtreme-translateY",
    "CTRL_C_mouth-translateX",
    "CTRL_C_mouth-translateY",
    "CTRL_C_mouth_lipShiftD-translateY",
    "CTRL_C_mouth_lipShiftU-translateY",
    "CTRL_C_mouth_stickyD-translateY",
    "CTRL_C_mouth_stickyU-translateY",
    "CTRL_C_neck_swallow-translateY",
    "CTRL_C_teethD-translateX",
    "CTRL_C_teethD-translateY",
    "CTRL_C_teethU-translateX",
    "CTRL_C_teethU-translateY",
    "CTRL_C_teeth_fwdBackD-translateY",
    "CTRL_C_teeth_fwdBackU-translateY",
    "CTRL_C_tongue-translateX",
    "CTRL_C_tongue-translateY",
    "CTRL_C_tongue_inOut-translateY",
    "CTRL_C_tongue_narrowWide-translateY",
    "CTRL_C_tongue_press-translateY",
    "CTRL_C_tongue_tip-translateX",
    "CTRL_C_tongue_tip-translateY",
    "CTRL_C_tongue_tip-translateX",
    "CTRL_C_tongue_tip-translateY",
    "CTRL_L_brow_down-translateY",
    "CTRL_L_brow_lateral-translateY",
    "CTRL_L_brow_raiseIn-translateY",
    "CTRL_L_brow_raiseOut-translateY",
    "CTRL_L_ear_up-translateY",
    "CTRL_L_eye-translateX",
    "CTRL_L_eye-translateY",
    "CTRL_L_eye_blink-translateY",
    "CTRL_L_eye_cheekRaise-translateY",
    "CTRL_L_eye_eyelidD-translateY",
    "CTRL_L_eye_eyelidU-translateY",
    "CTRL_L_eye_faceScrunch-translateY",
    "CTRL_L_eye_lidPress-translateY",
    "CTRL_L_eye_pupil-translateY",
    "CTRL_L_eye_squintInner-translateY",
    "CTRL_L_eyelashes_tweakerIn-translateY",
    "CTRL_L_eyelashes_tweakerOut-translateY",
    "CTRL_L_jaw_ChinRaiseD-translateY",
    "CTRL_L_jaw_ChinRaiseU-translateY",
    "CTRL_L_jaw_chinCompress-translateY",
    "CTRL_L_jaw_clench-translateY",
    "CTRL_L_mouth_corner-translateX",
    "CTRL_L_mouth_corner-translateY",
    "CTRL_L_mouth_cornerDepress-translateY",
    "CTRL_L_mouth_cornerPull-translateY",
    "CTRL_L_mouth_cornerSharpnessD-translateY",
    "CTRL_L_mouth_cornerSharpnessU-translateY",
    "CTRL_L_mouth_dimple-translateY",
    "CTRL_L_mouth_funnelD-translateY",
    "CTRL_L_mouth_funnelU-translateY",
    "CTRL_L_mouth_lipBiteD-translateY",
    "CTRL_L_mouth_lipBiteU-translateY",
    "CTRL_L_mouth_lipSticky-translateY",
    "CTRL_L_mouth_lipsBlow-translateY",
    "CTRL_L_mouth_lipsPressU-translateY",
    "CTRL_L_mouth_lipsRollD-translateY",
    "CTRL_L_mouth_lipsRollU-translateY",
    "CTRL_L_mouth_lipsTogetherD-translateY",
    "CTRL_L_mouth_lipsTogetherU-translateY",
    "CTRL_L_mouth_lipsTowardsTeethD-translateY",
    "CTRL_L_mouth_lipsTowardsTeethU-translateY",
    "CTRL_L_mouth_lowerLipDepress-translateY",
    "CTRL_L_mouth_pressD-translateY",
    "CTRL_L_mouth_pressU-translateY",
    "CTRL_L_mouth_purseD-translateY",
    "CTRL_L_mouth_purseU-translateY",
    "CTRL_L_mouth_pushPullD-translateY",
    "CTRL_L_mouth_pushPullU-translateY",
    "CTRL_L_mouth_sharpCornerPull-translateY",
    "CTRL_L_mouth_stickyInnerD-translateY",
    "CTRL_L_mouth_stickyInnerU-translateY",
    "CTRL_L_mouth_stickyOuterD-translateY",
    "CTRL_L_mouth_stickyOuterU-translateY",
    "CTRL_L_mouth_stretch-translateY",
    "CTRL_L_mouth_stretchLipsClose-translateY",
    "CTRL_L_mouth_suckBlow-translateY",
    "CTRL_L_mouth_thicknessD-translateY",
    "CTRL_L_mouth_thicknessU-translateY",
    "CTRL_L_mouth_tightenD-translateY",
    "CTRL_L_mouth_tightenU-translateY",
    "CTRL_L_mouth_towardsD-translateY",
    "CTRL_L_mouth_towardsU-translateY",
    "CTRL_L_mouth_upperLipRaise-translateY",
    "CTRL_L_neck_mastoidContract-translateY",
    "CTRL_L_neck_stretch-translateY",
    "CTRL_L_nose-translateX",
    "CTRL_L_nose-translateY",
    "CTRL_L_nose_nasolabialDeepen-translateY",
    "CTRL_L_nose_wrinkleUpper-translateY",
    "CTRL_R_brow_down-translateY",
    "CTRL_R_brow_lateral-translateY",
    "CTRL_R_brow_raiseIn-translateY",
    "CTRL_R_brow_raiseOut-translateY",
    "CTRL_R_ear_up-translateY",
    "CTRL_R_eye-translateX",
    "CTRL_R_eye-translateY",
    "CTRL_R_eye_blink-translateY",
    "CTRL_R_eye_cheekRaise-translateY",
    "CTRL_R_eye_eyelidD-translateY",
    "CTRL_R_eye_eyelidU-translateY",
    "CTRL_R_eye_faceScrunch-translateY",
    "CTRL_R_eye_lidPress-translateY",
    "CTRL_R_eye_pupil-translateY",
    "CTRL_R_eye_squintInner-translateY",
    "CTRL_R_eyelashes_tweakerIn-translateY",
    "CTRL_R_eyelashes_tweakerOut-translateY",
    "CTRL_R_jaw_ChinRaiseD-translateY",
    "CTRL_R_jaw_ChinRaiseU-translateY",
    "CTRL_R_jaw_chinCompress-translateY",
    "CTRL_R_jaw_clench-translateY",
    "CTRL_R_mouth_corner-translateX",
    "CTRL_R_mouth_corner-translateY",
    "CTRL_R_mouth_cornerDepress-translateY",
    "CTRL_R_mouth_cornerPull-translateY",
    "CTRL_R_mouth_cornerSharpnessD-translateY",
    "CTRL_R_mouth_cornerSharpnessU-translateY",
    "CTRL_R_mouth_dimple-translateY",
    "CTRL_R_mouth_funnelD-translateY",
    "CTRL_R_mouth_funnelU-translateY",
    "CTRL_R_mouth_lipBiteD-translateY",
    "CTRL_R_mouth_lipBiteU-translateY",
    "CTRL_R_mouth_lipSticky-translateY",
    "CTRL_R_mouth_lipsBlow-translateY",
    "CTRL_R_mouth_lipsPressU-translateY",
    "CTRL_R_mouth_lipsRollD-translateY",
    "CTRL_R_mouth_lipsRollU-translateY",
    "CTRL_R_mouth_lipsTogetherD-translateY",
    "CTRL_R_mouth_lipsTogetherU-translateY",
    "CTRL_R_mouth_lipsTowardsTeethD-translateY",
    "CTRL_R_mouth_lipsTowardsTeethU-translateY",
    "CTRL_R_mouth_lowerLipDepress-translateY",
    "CTRL_R_mouth_pressD-translateY",
    "CTRL_R_mouth_pressU-translateY",
    "CTRL_R_mouth_purseD-translateY",
    "CTRL_R_mouth_purseU-translateY",
    "CTRL_R_mouth_pushPullD-translateY",
    "CTRL_R_mouth_pushPullU-translateY",
    "CTRL_R_mouth_sharpCornerPull-translateY",
    "CTRL_R_mouth_stickyInnerD-translateY",
    "CTRL_R_mouth_stickyInnerU-translateY",
    "CTRL_R_mouth_stickyOuterD-translateY",
    "CTRL_R_mouth_stickyOuterU-translateY",
    "CTRL_R_mouth_stretch-translateY",
    "CTRL_R_mouth_stretchLipsClose-translateY",
    "CTRL_R_mouth_suckBlow-translateY",
    "CTRL_R_mouth_thicknessD-translateY",
    "CTRL_R_mouth_thicknessU-translateY",
    "CTRL_R_mouth_tightenD-translateY",
    "CTRL_R_mouth_tightenU-translateY",
    "CTRL_R_mouth_towardsD-translateY",
    "CTRL_R_mouth_towardsU-translateY",
    "CTRL_R_mouth_upperLipRaise-translateY",
    "CTRL_R_neck_mastoidContract-translateY",
    "CTRL_R_neck_stretch-translateY",
    "CTRL_R_nose-translateX",
    "CTRL_R_nose-translateY",
    "CTRL_R_nose_nasolabialDeepen-translateY",
    "CTRL_R_nose_wrinkleUpper-translateY",
    "CTRL_lookAtSwitch-translateY",
    "CTRL_neckCorrectivesMultiplyerD-translateY",
    "CTRL_neckCorrectivesMultiplyerM-translateY",
    "CTRL_neckCorrectivesMultiplyerU-translateY",
    "CTRL_neck_digastricUpDown-translateY",
    "CTRL_neck_throatExhaleInhale-translateY",
    "CTRL_neck_throatUpDown-translateY",
];

/// Face area a control belongs to, by the evaluation rule of the EmoFace paper: a regular expression on
/// the control name before `-`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Region {
    /// `jaw|mouth|lip|teeth|tongue|chin` (117 columns).
    Mouth,
    /// `eye|brow|blink|squint|lid|lash|pupil` (35 columns).
    Eye,
    /// Nose, ears, neck and the look-at switch (22 columns); they count only in the full-face error.
    Other,
}

impl Region {
    /// All regions, in a fixed order.
    pub const ALL: [Region; 3] = [Region::Mouth, Region::Eye, Region::Other];

    /// Lower-case name, as used in reports.
    pub fn name(self) -> &'static str {
        match self {
            Region::Mouth => "mouth",
            Region::Eye => "eye",
            Region::Other => "other",
        }
    }

    fn of(name: &str) -> Region {
        let base = name.split('-').next().unwrap_or(name);
        const MOUTH: [&str; 6] = ["jaw", "mouth", "lip", "teeth", "tongue", "chin"];
        const EYE: [&str; 7] = ["eye", "brow", "blink", "squint", "lid", "lash", "pupil"];
        if MOUTH.iter().any(|k| base.contains(k)) {
            Region::Mouth
        } else if EYE.iter().any(|k| base.contains(k)) {
            Region::Eye
        } else {
            Region::Other
        }
    }
}

/// One controller attribute of the face board.
#[derive(Clone, Debug, PartialEq)]
pub struct Control {
    /// Column in the reference order.
    pub index: usize,
    /// Full attribute name, e.g. `CTRL_C_jaw-translateY`.
    pub name: &'static str,
    /// Face area for evaluation.
    pub region: Region,
    /// Smallest value the face board allows.
    pub min: f32,
    /// Largest value the face board allows.
    pub max: f32,
}

impl Control {
    /// The controller node, e.g. `CTRL_C_jaw`.
    pub fn node(&self) -> &'static str {
        self.name.split('-').next().unwrap_or(self.name)
    }

    /// The attribute on the node, e.g. `translateY`.
    pub fn attribute(&self) -> &'static str {
        self.name.split('-').nth(1).unwrap_or("")
    }

    /// Clamp a value into the face board's range for this control.
    pub fn clamp(&self, value: f32) -> f32 {
        value.clamp(self.min, self.max)
    }
}

/// Face-board controllers whose attributes move both ways (range -1..1). Every other control is 0..1.
/// From the MetaHuman face board: 2-D controllers (eyes, jaw X, mouth, teeth, tongue, corners, nose) and
/// the signed sliders (blink goes from wide open at -1 to shut at 1, lips roll in and out, ...).
const SIGNED_NODES: [&str; 30] = [
    "CTRL_C_eye",
    "CTRL_C_jaw_fwdBack",
    "CTRL_C_mouth",
    "CTRL_C_mouth_lipShiftD",
    "CTRL_C_mouth_lipShiftU",
    "CTRL_C_teethD",
    "CTRL_C_teethU",
    "CTRL_C_teeth_fwdBackD",
    "CTRL_C_teeth_fwdBackU",
    "CTRL_C_tongue",
    "CTRL_C_tongue_inOut",
    "CTRL_C_tongue_narrowWide",
    "CTRL_C_tongue_tip",
    "CTRL_L_eye",
    "CTRL_R_eye",
    "CTRL_L_eye_blink",
    "CTRL_R_eye_blink",
    "CTRL_L_eye_eyelidD",
    "CTRL_L_eye_eyelidU",
    "CTRL_R_eye_eyelidD",
    "CTRL_R_eye_eyelidU",
    "CTRL_L_eye_pupil",
    "CTRL_R_eye_pupil",
    "CTRL_L_nose",
    "CTRL_R_nose",
    "CTRL_neck_digastricUpDown",
    "CTRL_neck_throatExhaleInhale",
    "CTRL_neck_throatUpDown",
    "CTRL_L_mouth_corner",
    "CTRL_R_mouth_corner",
];

/// Signed lip sliders, present on both sides (`CTRL_L_mouth...`, `CTRL_R_mouth...`).
const SIGNED_LIP_SLIDERS: [&str; 9] = [
    "_cornerSharpnessD",
    "_cornerSharpnessU",
    "_lipsRollD",
    "_lipsRollU",
    "_suckBlow",
    "_pushPullD",
    "_pushPullU",
    "_thicknessD",
    "_thicknessU",
];

fn range_of(name: &'static str) -> (f32, f32) {
    let node = name.split('-').next().unwrap_or(name);
    let attribute = name.split('-').nth(1).unwrap_or("");
    // The jaw moves sideways both ways but only opens one way.
    let signed = if node == "CTRL_C_jaw" {
        attribute == "translateX"
    } else {
        SIGNED_NODES.contains(&node) || SIGNED_LIP_SLIDERS.iter().any(|s| node.ends_with(s))
    };
    if signed { (-1.0, 1.0) } else { (0.0, 1.0) }
}

/// The 174-control MetaHuman face-board schema.
#[derive(Debug)]
pub struct Rig {
    controls: Vec<Control>,
}

static METAHUMAN: LazyLock<Rig> = LazyLock::new(|| Rig {
    controls: CONTROL_NAMES
        .iter()
        .enumerate()
        .map(|(index, &name)| {
            let (min, max) = range_of(name);
            Control {
                index,
                name,
                region: Region::of(name),
                min,
                max,
            }
        })
        .collect(),
});

impl Rig {
    /// The MetaHuman rig in the reference column order.
    pub fn metahuman() -> &'static Rig {
        &METAHUMAN
    }

    /// All controls, in column order.
    pub fn controls(&self) -> &[Control] {
        &self.controls
    }

    /// Number of columns (174).
    pub fn len(&self) -> usize {
        self.controls.len()
    }

    /// Always false: a rig has controls.
    pub fn is_empty(&self) -> bool {
        self.controls.is_empty()
    }

    /// The control in column `index`.
    pub fn control(&self, index: usize) -> Option<&Control> {
        self.controls.get(index)
    }

    /// First column with this attribute name.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.controls.iter().position(|c| c.name == name)
    }

    /// Column index of a known attribute name. For the engine's own tables of names that are in the
    /// schema; panics with the name if it is not (a programming error, never user data).
    pub fn column(&self, name: &str) -> usize {
        match self.index_of(name) {
            Some(i) => i,
            None => panic!("{name} is not a MetaHuman face-board control"),
        }
    }

    /// Every column with this attribute name (two for the duplicated tongue-tip attributes).
    pub fn indices_of<'a>(&'a self, name: &'a str) -> impl Iterator<Item = usize> + 'a {
        self.controls
            .iter()
            .filter(move |c| c.name == name)
            .map(|c| c.index)
    }

    /// Columns of one region, in order.
    pub fn region_indices(&self, region: Region) -> Vec<usize> {
        self.controls
            .iter()
            .filter(|c| c.region == region)
            .map(|c| c.index)
            .collect()
    }

    /// Unique key of a column for name-keyed formats: the name, with [`DUPLICATE_SUFFIX`] on the second
    /// occurrence of a duplicated name.
    pub fn column_key(&self, index: usize) -> Cow<'static, str> {
        let name = self.controls[index].name;
        if self.index_of(name) == Some(index) {
            Cow::Borrowed(name)
        } else {
            Cow::Owned(format!("{name}{DUPLICATE_SUFFIX}"))
        }
    }

    /// Column of a key written by [`Rig::column_key`].
    pub fn column_of_key(&self, key: &str) -> Option<usize> {
        match key.strip_suffix(DUPLICATE_SUFFIX) {
            Some(name) => self.indices_of(name).nth(1),
            None => self.index_of(key),
        }
    }

    /// One column per distinct attribute, for exporters that key real attributes: for a duplicated name
    /// the later column wins, as when the reference Maya script sets attributes in column order.
    pub fn attribute_columns(&self) -> Vec<(&'static str, usize)> {
        let mut out: Vec<(&'static str, usize)> = Vec::with_capacity(self.len());
        for c in &self.controls {
            match out.iter_mut().find(|(n, _)| *n == c.name) {
                Some(slot) => slot.1 = c.index,
                None => out.push((c.name, c.index)),
            }
        }
        out
    }
}
