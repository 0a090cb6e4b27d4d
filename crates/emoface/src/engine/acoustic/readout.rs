//! The learned part of the weights-free engine: a linear readout from a window of speaker-normalised
//! acoustic [`Cues`] to jaw opening and lip rounding, fitted on real performances.
//!
//! Each frame contributes three cues: its speech level against the speaker's, how surely it is
//! voiced, and its first formant against the speaker's. The level at the frames around `t` carries
//! the loudness envelope with the timing a real jaw has against its sound; voicing and F1 (which rises
//! as the jaw opens) refine it. These three are what a readout fitted on one kind of performance
//! carries over to a voice, a language and a recording chain it never heard: the band levels and F2
//! fitted one recording session better but followed other voices worse. `emoface fit-acoustic`
//! (emoface-train's `acoustic` module) fits a readout; the one shipped is `articulation_model.json`,
//! with the data it was fitted on and its figures on sets left out of its fit.
//!
//! A readout file is JSON: `layout` (the frames read) and `readouts.open` / `readouts.round`
//! (`weights`, one per input, and `bias`); other keys (provenance, figures) are ignored here.

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::articulation::Cues;

/// Values each frame contributes to the stacked inputs: the speech level against the speaker's,
/// voicing, and F1 against the speaker's.
pub const CUES_PER_FRAME: usize = 3;

/// The farthest a layout may read from its frame, before or after: one second.
pub const MAX_REACH_FRAMES: i32 = 60;

/// A readout file the engine cannot use.
#[derive(Debug, Error)]
pub enum ReadoutError {
    #[error("not a readout file: {0}")]
    Json(#[from] serde_json::Error),
    #[error("the layout reads no frame at all")]
    EmptyLayout,
    #[error("the layout reads frame {0} from its own; at most {MAX_REACH_FRAMES} either side")]
    Reach(i32),
    #[error("activity span [{0}, {1}] ends before it starts")]
    Span(i32, i32),
    #[error("readout {name}: {got} weights for a layout of {expected} inputs")]
    Length {
        name: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("readout {name}: weight or bias {value} is not a finite number")]
    NotFinite { name: &'static str, value: f32 },
}

/// Which frames around frame `t` the readout sees.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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

    /// Every frame offset the layout reads.
    fn reach(&self) -> impl Iterator<Item = i32> + '_ {
        self.offsets
            .iter()
            .copied()
            .chain(self.activity_spans.iter().flat_map(|&(a, b)| [a, b]))
    }

    /// Frames before `t` the inputs reach back to.
    pub fn history(&self) -> usize {
        (-self.reach().min().unwrap_or(0)).max(0) as usize
    }

    /// Frames after `t` the inputs reach forward to: the readout's look-ahead.
    pub fn lookahead(&self) -> usize {
        self.reach().max().unwrap_or(0).max(0) as usize
    }

    fn check(&self) -> Result<(), ReadoutError> {
        if self.is_empty() {
            return Err(ReadoutError::EmptyLayout);
        }
        if let Some(&(a, b)) = self.activity_spans.iter().find(|(a, b)| a > b) {
            return Err(ReadoutError::Span(a, b));
        }
        match self.reach().find(|o| o.abs() > MAX_REACH_FRAMES) {
            Some(o) => Err(ReadoutError::Reach(o)),
            None => Ok(()),
        }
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
            out.extend([c.speech_rel, c.voiced, c.f1_rel]);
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Readout {
    pub weights: Vec<f32>,
    pub bias: f32,
}

impl Readout {
    fn apply(&self, inputs: &[f32]) -> f32 {
        let dot: f32 = self.weights.iter().zip(inputs).map(|(w, x)| w * x).sum();
        (dot + self.bias).clamp(0.0, 1.0)
    }

    fn check(&self, name: &'static str, expected: usize) -> Result<(), ReadoutError> {
        if self.weights.len() != expected {
            return Err(ReadoutError::Length {
                name,
                got: self.weights.len(),
                expected,
            });
        }
        match self
            .weights
            .iter()
            .chain([&self.bias])
            .find(|v| !v.is_finite())
        {
            Some(&value) => Err(ReadoutError::NotFinite { name, value }),
            None => Ok(()),
        }
    }
}

/// The readouts the engine uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Readouts {
    /// Jaw opening, 1 = the widest the training performances opened (their 99th percentile).
    pub open: Readout,
    /// Lip rounding (purse, funnel), 1 = their 99th percentile.
    pub round: Readout,
}

/// A fitted readout: its input layout and the two readouts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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

/// The readout shipped with the crate.
const BUILTIN: &str = include_str!("articulation_model.json");

impl ArticulationModel {
    /// A readout of `layout`, checked: the layout reads at least one input within a second of its
    /// frame, and each readout has one finite weight per input.
    pub fn new(layout: InputLayout, readouts: Readouts) -> Result<Self, ReadoutError> {
        layout.check()?;
        readouts.open.check("open", layout.len())?;
        readouts.round.check("round", layout.len())?;
        Ok(Self { layout, readouts })
    }

    /// A readout file's text, checked as [`ArticulationModel::new`] does.
    pub fn from_json(text: &str) -> Result<Self, ReadoutError> {
        let Self { layout, readouts } = serde_json::from_str(text)?;
        Self::new(layout, readouts)
    }

    /// The readout shipped with the crate (parsed once).
    pub fn builtin() -> &'static ArticulationModel {
        static MODEL: OnceLock<ArticulationModel> = OnceLock::new();
        MODEL.get_or_init(|| {
            // The file is part of the crate and a test parses it; it cannot be malformed at run time.
            Self::from_json(BUILTIN).expect("articulation_model.json is a valid readout")
        })
    }

    /// Its input layout.
    pub fn layout(&self) -> &InputLayout {
        &self.layout
    }

    /// Its two readouts.
    pub fn readouts(&self) -> &Readouts {
        &self.readouts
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
            activity,
            voiced: activity,
            f1_rel: speech_rel / 100.0,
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
        // Per offset: the level, voicing, F1; then the activity of frames 2 and 3, and that mean
        // times frame 1's own activity.
        let expected = [-10.0, 0.2, -0.1, -30.0, 0.6, -0.3, 0.7, 0.7 * 0.4];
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
    fn the_shipped_readout_matches_its_layout_and_keeps_silence_shut() {
        let model = ArticulationModel::builtin();
        let layout = model.layout();
        // What digital silence gives (the trackers' floor, no activity): a shut, unrounded mouth.
        let silent = Cues {
            speech_rel: -50.0,
            activity: 0.0,
            ..Cues::default()
        };
        let mut inputs = Vec::new();
        layout.inputs(0, |_| &silent, &mut inputs);
        assert_eq!(inputs.len(), layout.len());
        let shape = model.shape(&inputs);
        assert!(shape.open < 1e-6 && shape.round < 1e-6, "{shape:?}");
    }

    fn readout(n: usize) -> Readout {
        Readout {
            weights: vec![0.1; n],
            bias: 0.0,
        }
    }

    fn file(layout: &str, open: usize, round: usize) -> String {
        format!(
            r#"{{"about": "x", "layout": {layout}, "readouts": {{"open": {}, "round": {}}}}}"#,
            serde_json::to_string(&readout(open)).unwrap(),
            serde_json::to_string(&readout(round)).unwrap()
        )
    }

    #[test]
    fn a_readout_file_is_checked_against_its_layout() {
        let layout = r#"{"offsets": [-1, 0], "activity_spans": [[1, 2]]}"#;
        let model = ArticulationModel::from_json(&file(layout, 8, 8)).unwrap();
        assert_eq!(model.layout().len(), 8);
        let refused = |text: &str| ArticulationModel::from_json(text).unwrap_err().to_string();
        assert_eq!(
            refused(&file(layout, 8, 7)),
            "readout round: 7 weights for a layout of 8 inputs"
        );
        assert_eq!(
            refused(&file(r#"{"offsets": [-61], "activity_spans": []}"#, 3, 3)),
            "the layout reads frame -61 from its own; at most 60 either side"
        );
        assert_eq!(
            refused(&file(
                r#"{"offsets": [0], "activity_spans": [[2, 1]]}"#,
                5,
                5
            )),
            "activity span [2, 1] ends before it starts"
        );
        assert_eq!(
            refused(&file(r#"{"offsets": [], "activity_spans": []}"#, 0, 0)),
            "the layout reads no frame at all"
        );
        assert!(refused("{}").starts_with("not a readout file: missing field"));
        // JSON has no NaN or infinity, and refuses a number beyond f32; a readout built in code can
        // still hold one.
        let huge = file(layout, 8, 8).replacen("0.1", "1e39", 1);
        assert!(refused(&huge).starts_with("not a readout file"), "{huge}");
        let layout: InputLayout = serde_json::from_str(layout).unwrap();
        let mut open = readout(8);
        open.weights[3] = f32::INFINITY;
        let err = ArticulationModel::new(
            layout,
            Readouts {
                open,
                round: readout(8),
            },
        )
        .unwrap_err();
        assert_eq!(
            err.to_string(),
            "readout open: weight or bias inf is not a finite number"
        );
    }
}
