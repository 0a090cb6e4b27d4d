//! How the face board shows speech and emotion: the articulation's mapping to mouth controls, and one
//! whole-face expression per emotion (brows, lids, cheeks, nose, mouth corners).
//!
//! Magnitudes follow the ranges an artist used on a real MetaHuman clip (jaw open up to about 0.45,
//! brow and squint controls up to 0.6-1.0, lip purse up to about 0.95), and all stay inside the face
//! board's own limits.

use crate::animation::Frame;
use crate::emotion::{EMOTION_COUNT, Emotion, EmotionWeights};
use crate::rig::{CONTROL_COUNT, Rig};

use super::articulation::{Articulation, smoothstep};

/// A control named without its side: `both("mouth_cornerPull")` is the left and the right
/// `CTRL_?_mouth_cornerPull-translateY`.
fn both(rig: &Rig, part: &str) -> [usize; 2] {
    [
        rig.column(&format!("CTRL_L_{part}-translateY")),
        rig.column(&format!("CTRL_R_{part}-translateY")),
    ]
}

/// One term of a mapping: columns, and the weight they get.
type Term = (Vec<usize>, f32);

fn terms(rig: &Rig, spec: &[(&str, f32)]) -> Vec<Term> {
    spec.iter()
        .map(|&(name, w)| {
            let columns = if name.starts_with("CTRL_") {
                vec![rig.column(name)]
            } else {
                both(rig, name).to_vec()
            };
            (columns, w)
        })
        .collect()
}

/// Control values by name; a name without `CTRL_` is a part present on both sides.
type Shape = &'static [(&'static str, f32)];

/// One emotion's whole-face expression at full intensity, and how much it scales articulation.
struct ExpressionSpec {
    emotion: Emotion,
    articulation_gain: f32,
    shape: Shape,
}

/// Reads one part of the articulation.
type Part = fn(&Articulation) -> f32;

/// One articulation part and the mouth controls it drives per unit.
struct SpeechSpec {
    part: Part,
    shape: Shape,
}

const EXPRESSIONS: [ExpressionSpec; EMOTION_COUNT] = [
    ExpressionSpec {
        emotion: Emotion::Angry,
        articulation_gain: 1.15,
        shape: &[
            ("brow_down", 0.6),
            ("brow_lateral", 0.7),
            ("eye_squintInner", 0.55),
            ("eye_faceScrunch", 0.3),
            ("eye_blink", -0.15),
            ("eye_cheekRaise", 0.1),
            ("CTRL_L_nose-translateY", 0.25),
            ("CTRL_R_nose-translateY", 0.25),
            ("nose_nasolabialDeepen", 0.2),
            ("mouth_upperLipRaise", 0.08),
            ("mouth_tightenU", 0.12),
            ("mouth_tightenD", 0.12),
            ("mouth_pressU", 0.08),
            ("mouth_pressD", 0.08),
            ("jaw_ChinRaiseD", 0.03),
        ],
    },
    ExpressionSpec {
        emotion: Emotion::Disgust,
        articulation_gain: 0.85,
        shape: &[
            ("brow_down", 0.35),
            ("brow_lateral", 0.3),
            ("eye_squintInner", 0.35),
            ("eye_cheekRaise", 0.2),
            ("eye_blink", 0.1),
            ("CTRL_L_nose-translateY", 0.5),
            ("CTRL_R_nose-translateY", 0.5),
            ("nose_nasolabialDeepen", 0.35),
            ("mouth_upperLipRaise", 0.35),
            ("mouth_cornerDepress", 0.2),
            ("mouth_lowerLipDepress", 0.12),
            ("jaw_ChinRaiseD", 0.04),
            ("jaw_ChinRaiseU", 0.03),
        ],
    },
    ExpressionSpec {
        emotion: Emotion::Fear,
        articulation_gain: 0.9,
        shape: &[
            ("brow_raiseIn", 0.65),
            ("brow_raiseOut", 0.35),
            ("brow_lateral", 0.5),
            ("eye_blink", -0.45),
            ("mouth_stretch", 0.2),
            ("mouth_cornerDepress", 0.1),
            ("mouth_lowerLipDepress", 0.15),
            ("neck_stretch", 0.04),
        ],
    },
    ExpressionSpec {
        emotion: Emotion::Happy,
        articulation_gain: 1.05,
        shape: &[
            ("mouth_cornerPull", 0.45),
            ("mouth_sharpCornerPull", 0.15),
            ("mouth_dimple", 0.35),
            ("eye_cheekRaise", 0.45),
            ("eye_squintInner", 0.25),
            ("eye_blink", 0.12),
            ("nose_nasolabialDeepen", 0.3),
            ("brow_raiseIn", 0.05),
            ("mouth_upperLipRaise", 0.04),
        ],
    },
    ExpressionSpec {
        emotion: Emotion::Neutral,
        articulation_gain: 1.0,
        shape: &[],
    },
    ExpressionSpec {
        emotion: Emotion::Sad,
        articulation_gain: 0.75,
        shape: &[
            ("brow_raiseIn", 0.5),
            ("brow_lateral", 0.45),
            ("brow_down", 0.15),
            ("eye_blink", 0.25),
            ("eye_squintInner", 0.15),
            ("mouth_cornerDepress", 0.3),
            ("mouth_stretch", 0.05),
            ("jaw_ChinRaiseD", 0.045),
            ("jaw_ChinRaiseU", 0.04),
            ("mouth_pressU", 0.06),
            ("mouth_pressD", 0.06),
        ],
    },
    ExpressionSpec {
        emotion: Emotion::Surprise,
        articulation_gain: 1.1,
        shape: &[
            ("brow_raiseIn", 0.6),
            ("brow_raiseOut", 0.55),
            ("eye_blink", -0.5),
            ("CTRL_C_jaw-translateY", 0.08),
            ("mouth_funnelU", 0.05),
            ("mouth_funnelD", 0.05),
            ("mouth_lowerLipDepress", 0.1),
        ],
    },
];

/// Articulation parts to mouth controls, at articulation gain 1.
const SPEECH: [SpeechSpec; 11] = [
    // The jaw opens and the upper lip lifts off the teeth.
    SpeechSpec {
        part: |a| a.open,
        shape: &[
            ("CTRL_C_jaw-translateY", 0.45),
            ("mouth_upperLipRaise", 0.06),
        ],
    },
    // The lower lip drops with the jaw unless the lips are rounding.
    SpeechSpec {
        part: |a| a.open * (1.0 - 0.6 * a.round),
        shape: &[("mouth_lowerLipDepress", 0.45)],
    },
    SpeechSpec {
        part: |a| a.round,
        shape: &[
            ("mouth_purseU", 0.7),
            ("mouth_purseD", 0.7),
            ("mouth_towardsU", 0.5),
            ("mouth_towardsD", 0.5),
            ("mouth_funnelU", 0.3),
            ("mouth_funnelD", 0.25),
        ],
    },
    SpeechSpec {
        part: |a| a.spread,
        shape: &[
            ("mouth_stretch", 0.12),
            ("mouth_cornerPull", 0.08),
            ("mouth_dimple", 0.1),
            ("mouth_upperLipRaise", 0.04),
        ],
    },
    // Closed lips meet and stick.
    SpeechSpec {
        part: |a| a.close,
        shape: &[
            ("mouth_lipsTogetherD", 0.7),
            ("mouth_lipsTogetherU", 0.35),
            ("mouth_stickyOuterD", 0.25),
            ("mouth_stickyOuterU", 0.2),
            ("mouth_stickyInnerD", 0.12),
            ("mouth_stickyInnerU", 0.08),
            ("mouth_lipSticky", 0.1),
            ("CTRL_C_mouth_stickyD-translateY", 0.12),
            ("CTRL_C_mouth_stickyU-translateY", 0.06),
            ("jaw_ChinRaiseD", 0.02),
        ],
    },
    // Closures inside speech press the lips; rest does not.
    SpeechSpec {
        part: |a| a.close * a.active,
        shape: &[("mouth_pressD", 0.12), ("mouth_pressU", 0.1)],
    },
    // s: lips stretch a little, the jaw moves forward to bring the teeth together.
    SpeechSpec {
        part: |a| a.fricative - a.postalveolar,
        shape: &[
            ("mouth_stretch", 0.06),
            ("CTRL_C_jaw_fwdBack-translateY", 0.05),
        ],
    },
    // sh: the lips funnel forward.
    SpeechSpec {
        part: |a| a.postalveolar,
        shape: &[
            ("mouth_funnelU", 0.3),
            ("mouth_funnelD", 0.25),
            ("mouth_towardsU", 0.3),
            ("mouth_towardsD", 0.3),
        ],
    },
    SpeechSpec {
        part: |a| a.open,
        shape: &[("CTRL_C_tongue-translateY", 0.08)],
    },
    // Stressed syllables lift the brows.
    SpeechSpec {
        part: |a| a.accent,
        shape: &[("brow_raiseIn", 0.1), ("brow_raiseOut", 0.06)],
    },
    SpeechSpec {
        part: |a| a.active,
        shape: &[("CTRL_neck_digastricUpDown-translateY", 0.006)],
    },
];

/// Controls that hold the lips in place (press, tighten, lips together, sticky lips, chin raise, purse,
/// funnel, bite, roll): an expression's share of them gives way while the mouth articulates, so that an
/// angry or sad face still opens on its vowels and presses its lips only between them.
const LIP_HOLDS: [&str; 10] = [
    "mouth_press",
    "mouth_tighten",
    "mouth_lipsTogether",
    "mouth_sticky",
    "mouth_lipSticky",
    "jaw_ChinRaise",
    "mouth_purse",
    "mouth_funnel",
    "mouth_lipBite",
    "mouth_lipsRoll",
];

/// Jaw opening (articulation units) at which an expression's lip holds are fully released.
const LIP_RELEASE_OPEN: f32 = 0.3;

/// One emotion's expression, split into the part that holds the lips and the rest.
struct Expression {
    articulation_gain: f32,
    face: Frame,
    lips: Frame,
}

/// The expression tables resolved to columns once.
pub struct FaceMap {
    expressions: Vec<Expression>,
    speech: Vec<(Part, Vec<Term>)>,
}

impl Default for FaceMap {
    fn default() -> Self {
        Self::new()
    }
}

impl FaceMap {
    pub fn new() -> Self {
        let rig = Rig::metahuman();
        let expressions = EXPRESSIONS
            .iter()
            .enumerate()
            .map(|(id, spec)| {
                debug_assert_eq!(
                    spec.emotion.id(),
                    id,
                    "expressions are listed in emotion id order"
                );
                let mut face = [0.0; CONTROL_COUNT];
                let mut lips = [0.0; CONTROL_COUNT];
                for (columns, w) in terms(rig, spec.shape) {
                    for c in columns {
                        let name = rig.controls()[c].name;
                        let part = if LIP_HOLDS.iter().any(|h| name.contains(h)) {
                            &mut lips
                        } else {
                            &mut face
                        };
                        part[c] += w;
                    }
                }
                Expression {
                    articulation_gain: spec.articulation_gain,
                    face,
                    lips,
                }
            })
            .collect();
        let speech = SPEECH
            .iter()
            .map(|spec| (spec.part, terms(rig, spec.shape)))
            .collect();
        Self {
            expressions,
            speech,
        }
    }

    /// One frame: the blended expression plus articulation scaled by the emotions' articulation gains,
    /// clamped to the face board's ranges.
    pub fn frame(
        &self,
        articulation: &Articulation,
        weights: &EmotionWeights,
        mouth_gain: f32,
    ) -> Frame {
        let mut out = [0.0; CONTROL_COUNT];
        let mut gain = 0.0;
        let hold = 1.0 - smoothstep(articulation.open / LIP_RELEASE_OPEN);
        for (w, expression) in weights.iter().zip(&self.expressions) {
            if *w == 0.0 {
                continue;
            }
            gain += w * expression.articulation_gain;
            for ((o, f), l) in out.iter_mut().zip(&expression.face).zip(&expression.lips) {
                *o += w * (f + hold * l);
            }
        }
        let gain = gain * mouth_gain;
        for (part, terms) in &self.speech {
            let amount = part(articulation) * gain;
            for (columns, w) in terms {
                for &c in columns {
                    out[c] += amount * w;
                }
            }
        }
        for (v, c) in out.iter_mut().zip(Rig::metahuman().controls()) {
            *v = c.clamp(*v);
        }
        out
    }
}
