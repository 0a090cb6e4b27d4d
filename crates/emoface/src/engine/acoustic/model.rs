//! The learned part of the weights-free engine: a linear readout from a window of speaker-normalised
//! acoustic [`Cues`] to jaw opening and lip rounding, fitted on real performances.
//!
//! The readout is ridge regression, fitted by `scripts/train_acoustic_model.py` on the inputs that
//! `examples/articulation_inputs.rs` writes (this module's own [`InputLayout::inputs`], so training and
//! inference cannot disagree on a feature). The weights ship in `articulation_model.json`, with the
//! data they were fitted on and their held-out figures.
//!
//! Why linear: it is as good as gradient-boosted trees and a small convolutional network on held-out
//! speakers here, costs about 340 multiply-adds a frame, and stays exactly streamable.

use std::sync::OnceLock;

use serde::Deserialize;

use super::articulation::Cues;
use super::features::SPECTRAL_BANDS;

/// Values each frame contributes to the stacked inputs: the speech level and the spectral bands,
/// relative to the speaker's level, then voicing and F1 and F2 relative to the speaker's. Fitted on
/// clean speech, the formants raised every held-out figure of `scripts/train_acoustic_model.py`
/// (rounding r 0.394 -> 0.411 on the Mandarin performances, 0.216 -> 0.291 on the English ones; jaw r
/// 0.832 -> 0.835 and 0.722 -> 0.747) but made the readout fragile in noise; fitted on noisy and
/// reverberant copies too, as shipped, it gives 0.407 and 0.276, jaw r 0.833 and 0.736. F3 as well
/// lowered rounding r again (by 0.01 and 0.04). Frication, nasality and spreading as inputs made the
/// held-out figures no better and the cross-corpus ones worse.
pub const CUES_PER_FRAME: usize = 1 + SPECTRAL_BANDS + 3;

/// Which frames around frame `t` the readout sees.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputLayout {
    /// Frame offsets whose cues are stacked (negative: earlier frames).
    pub offsets: Vec<i32>,
    /// Spans `[a, b]` of frames `t + a ..= t + b` over which speech activity is averaged: whether
    /// speech is coming or has just ended, which moves the jaw before and after the sound.
    pub activity_spans: Vec<(i32, i32)>,
}

impl InputLayout {
    /// Length of the input vector.
    pub fn len(&self) -> usize {
        self.offsets.len() * CUES_PER_FRAME + 2 * self.activity_spans.len()
    }

    /// True when no input is read at all.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Frames before `t` the inputs reach back to.
    pub fn history(&self) -> usize {
        let first = self
            .offsets
            .iter()
            .copied()
            .chain(self.activity_spans.iter().map(|s| s.0))
            .min()
            .unwrap_or(0);
        (-first).max(0) as usize
    }

    /// Frames after `t` the inputs reach forward to: the readout's look-ahead.
    pub fn lookahead(&self) -> usize {
        let last = self
            .offsets
            .iter()
            .copied()
            .chain(self.activity_spans.iter().map(|s| s.1))
            .max()
            .unwrap_or(0);
        last.max(0) as usize
    }

    /// The inputs of every frame of a clip whose cues are `cues`, row after row; frames before the first
    /// and after the last read the clip's edge frames, as the engine does.
    pub fn clip_inputs(&self, cues: &[Cues]) -> Vec<f32> {
        let mut all = Vec::with_capacity(cues.len() * self.len());
        let mut row = Vec::with_capacity(self.len());
        let last = cues.len() as i64 - 1;
        for t in 0..cues.len() {
            self.inputs(t as i64, |j| &cues[j.clamp(0, last) as usize], &mut row);
            all.extend_from_slice(&row);
        }
        all
    }

    /// The inputs of frame `t` into `out` (cleared first). `cue(j)` gives frame `j`'s cues; frames
    /// before the first or after the last are the caller's to clamp (the clip's edge frames stand in).
    pub fn inputs<'a>(&self, t: i64, cue: impl Fn(i64) -> &'a Cues, out: &mut Vec<f32>) {
        out.clear();
        for &o in &self.offsets {
            let c = cue(t + i64::from(o));
            out.push(c.speech_rel);
            out.extend_from_slice(&c.spectral_rel);
            out.extend([c.voiced, c.f1_rel, c.f2_rel]);
        }
        let now = cue(t).activity;
        for &(a, b) in &self.activity_spans {
            let sum: f32 = (a..=b).map(|o| cue(t + i64::from(o)).activity).sum();
            let mean = sum / (b - a + 1) as f32;
            out.push(mean);
            // Activity around t matters differently inside speech than in a pause.
            out.push(mean * now);
        }
    }
}

/// One output: `clamp(weights . inputs + bias, 0, 1)`, standardisation and the target's scale folded
/// into the weights.
#[derive(Clone, Debug, PartialEq, Deserialize)]
struct Readout {
    weights: Vec<f32>,
    bias: f32,
}

impl Readout {
    fn apply(&self, inputs: &[f32]) -> f32 {
        let dot: f32 = self.weights.iter().zip(inputs).map(|(w, x)| w * x).sum();
        (dot + self.bias).clamp(0.0, 1.0)
    }
}

/// The readouts the engine uses.
#[derive(Clone, Debug, PartialEq, Deserialize)]
struct Readouts {
    /// Jaw opening, 1 = the widest the training performances opened (their 99th percentile).
    open: Readout,
    /// Lip rounding (purse, funnel), 1 = their 99th percentile.
    round: Readout,
}

/// The fitted model: its input layout and readouts.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct ArticulationModel {
    layout: InputLayout,
    readouts: Readouts,
}

/// Jaw opening and lip rounding of one frame, 0 to 1.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Shape {
    pub open: f32,
    pub round: f32,
}

/// The model shipped with the crate.
const BUILTIN: &str = include_str!("articulation_model.json");

impl ArticulationModel {
    /// The model shipped with the crate (parsed once).
    pub fn builtin() -> &'static ArticulationModel {
        static MODEL: OnceLock<ArticulationModel> = OnceLock::new();
        MODEL.get_or_init(|| {
            // The file is part of the crate and a test parses it; it cannot be malformed at run time.
            let model: ArticulationModel =
                serde_json::from_str(BUILTIN).expect("articulation_model.json is valid");
            assert!(
                model.readouts.open.weights.len() == model.layout.len()
                    && model.readouts.round.weights.len() == model.layout.len(),
                "articulation_model.json: weights do not match its input layout"
            );
            model
        })
    }

    /// Its input layout.
    pub fn layout(&self) -> &InputLayout {
        &self.layout
    }

    /// The shape of a frame from its inputs.
    pub fn shape(&self, inputs: &[f32]) -> Shape {
        Shape {
            open: self.readouts.open.apply(inputs),
            round: self.readouts.round.apply(inputs),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cues(speech_rel: f32, activity: f32) -> Cues {
        Cues {
            speech_rel,
            spectral_rel: std::array::from_fn(|i| speech_rel - i as f32),
            activity,
            voiced: activity,
            f1_rel: speech_rel / 100.0,
            f2_rel: -speech_rel / 100.0,
            ..Cues::default()
        }
    }

    #[test]
    fn inputs_stack_the_offsets_then_the_activity_means() {
        let layout = InputLayout {
            offsets: vec![-1, 1],
            activity_spans: vec![(1, 2)],
        };
        assert_eq!(layout.len(), 2 * CUES_PER_FRAME + 2);
        assert_eq!((layout.history(), layout.lookahead()), (1, 2));
        let frames = [
            cues(-10.0, 0.2),
            cues(-20.0, 0.4),
            cues(-30.0, 0.6),
            cues(-40.0, 0.8),
        ];
        let mut out = Vec::new();
        layout.inputs(1, |j| &frames[j as usize], &mut out);
        // Per offset: the level, the bands, voicing, F1 and F2.
        let mut expected = vec![
            -10.0, -10.0, -11.0, -12.0, -13.0, -14.0, -15.0, 0.2, -0.1, 0.1,
        ];
        expected.extend([
            -30.0, -30.0, -31.0, -32.0, -33.0, -34.0, -35.0, 0.6, -0.3, 0.3,
        ]);
        // Activity of frames 2 and 3, and that mean times frame 1's own activity.
        expected.extend([0.7, 0.7 * 0.4]);
        assert_eq!(out.len(), expected.len());
        for (a, b) in out.iter().zip(&expected) {
            assert!((a - b).abs() < 1e-6, "{out:?}");
        }
    }

    #[test]
    fn clip_inputs_read_the_edge_frames_beyond_the_clip() {
        let layout = InputLayout {
            offsets: vec![-2, 0, 2],
            activity_spans: vec![],
        };
        let frames = [cues(-1.0, 1.0), cues(-2.0, 1.0), cues(-3.0, 1.0)];
        let all = layout.clip_inputs(&frames);
        let speech = |t: usize, o: usize| all[t * layout.len() + o * CUES_PER_FRAME];
        assert_eq!(
            [speech(0, 0), speech(0, 1), speech(0, 2)],
            [-1.0, -1.0, -3.0]
        );
        assert_eq!(
            [speech(2, 0), speech(2, 1), speech(2, 2)],
            [-1.0, -3.0, -3.0]
        );
    }

    #[test]
    fn the_shipped_model_matches_its_layout_and_keeps_silence_shut() {
        let model = ArticulationModel::builtin();
        let layout = model.layout();
        assert_eq!(model.readouts.open.weights.len(), layout.len());
        assert_eq!(model.readouts.round.weights.len(), layout.len());
        // What digital silence gives (the trackers' floors, no activity): a shut, unrounded mouth.
        let silent = Cues {
            speech_rel: -50.0,
            spectral_rel: [-60.0; SPECTRAL_BANDS],
            activity: 0.0,
            ..Cues::default()
        };
        let mut inputs = Vec::new();
        layout.inputs(0, |_| &silent, &mut inputs);
        let shape = model.shape(&inputs);
        assert!(shape.open < 1e-6 && shape.round < 1e-6, "{shape:?}");
    }
}
