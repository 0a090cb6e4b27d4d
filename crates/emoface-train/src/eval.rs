//! Evaluation: mean absolute error of an engine's output against a dataset's labels, as the paper
//! reports it (full face, mouth area, eye area).
//!
//! - **What is compared**: the engine's raw output ([`Engine::animate`]), before any post-processing
//!   (no smoothing, blinks or gaze: blinks and gaze are random, and the paper measures the network),
//!   for each clip's audio with its emotion at full intensity, against the clip's labelled frames
//!   (see [`crate::dataset`] for how labels and frames are matched).
//! - **Regions**: by the spec's rule on control names ([`Rig::region_indices`]): mouth 117 columns,
//!   eye 35; the full face is all 174 (the other 22 count only there).
//! - **Pooling**: the error of a region is the mean of `|predicted - label|` over every labelled frame
//!   of every clip and every column of the region, all pooled into one mean. A long clip therefore
//!   weighs in proportion to its frames, as the loss does in training, and the figure is the MAE of
//!   the whole set treated as one recording; it is not the mean of per-clip means (which would give a
//!   one-second clip the weight of a one-minute one). The overall figure pools every clip likewise; it
//!   is not the mean of the per-emotion figures. Per-clip figures are reported too.

use emoface::animation::Frame;
use emoface::emotion::EMOTION_COUNT;
use emoface::engine::Engine;
use emoface::{CONTROL_COUNT, Emotion, EmotionTrack, Region, Rig};
use serde::{Deserialize, Serialize, Serializer};

use crate::dataset::{Clip, Dataset};
use crate::error::{Error, Result};

/// Mean absolute errors of the three regions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mae {
    pub full: f64,
    pub mouth: f64,
    pub eye: f64,
}

/// Sums of absolute errors by region, and the frames they cover.
#[derive(Clone, Copy, Debug, Default)]
struct Sums {
    full: f64,
    mouth: f64,
    eye: f64,
    frames: usize,
    clips: usize,
}

impl Sums {
    fn add(&mut self, other: &Sums) {
        self.full += other.full;
        self.mouth += other.mouth;
        self.eye += other.eye;
        self.frames += other.frames;
        self.clips += other.clips;
    }

    fn scores(&self, columns: &RegionColumns) -> Scores {
        let mae = (self.frames > 0).then(|| {
            let frames = self.frames as f64;
            Mae {
                full: self.full / (frames * CONTROL_COUNT as f64),
                mouth: self.mouth / (frames * columns.mouth as f64),
                eye: self.eye / (frames * columns.eye as f64),
            }
        });
        Scores {
            clips: self.clips,
            frames: self.frames,
            mae,
        }
    }
}

/// Which region each column belongs to, asked of the rig once.
struct RegionColumns {
    region: [Region; CONTROL_COUNT],
    mouth: usize,
    eye: usize,
}

impl RegionColumns {
    fn new() -> Self {
        let rig = Rig::metahuman();
        let mut region = [Region::Other; CONTROL_COUNT];
        let mouth = rig.region_indices(Region::Mouth);
        let eye = rig.region_indices(Region::Eye);
        for &c in &mouth {
            region[c] = Region::Mouth;
        }
        for &c in &eye {
            region[c] = Region::Eye;
        }
        Self {
            region,
            mouth: mouth.len(),
            eye: eye.len(),
        }
    }

    /// Absolute-error sums of `predicted` against `labels`, frame by frame (equal lengths).
    fn sums(&self, predicted: &[Frame], labels: &[Frame]) -> Sums {
        let mut s = Sums {
            frames: labels.len(),
            clips: 1,
            ..Sums::default()
        };
        for (p, l) in predicted.iter().zip(labels) {
            for c in 0..CONTROL_COUNT {
                let e = (f64::from(p[c]) - f64::from(l[c])).abs();
                s.full += e;
                match self.region[c] {
                    Region::Mouth => s.mouth += e,
                    Region::Eye => s.eye += e,
                    Region::Other => {}
                }
            }
        }
        s
    }
}

/// Mean absolute errors of one clip: `predicted` against `labels`, over the labels' frames.
///
/// `predicted` must have at least as many frames as `labels`; returns `None` when it has fewer or
/// there are no labels.
pub fn mae(predicted: &[Frame], labels: &[Frame]) -> Option<Mae> {
    if predicted.len() < labels.len() {
        return None;
    }
    let columns = RegionColumns::new();
    columns
        .sums(&predicted[..labels.len()], labels)
        .scores(&columns)
        .mae
}

/// Errors pooled over a set of clips.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scores {
    pub clips: usize,
    /// Labelled frames compared.
    pub frames: usize,
    /// `None` when there were no frames.
    pub mae: Option<Mae>,
}

/// Flat in JSON: `{"clips", "frames", "full", "mouth", "eye"}`, the errors `null` without frames.
impl Serialize for Scores {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Flat {
            clips: usize,
            frames: usize,
            full: Option<f64>,
            mouth: Option<f64>,
            eye: Option<f64>,
        }
        Flat {
            clips: self.clips,
            frames: self.frames,
            full: self.mae.map(|m| m.full),
            mouth: self.mae.map(|m| m.mouth),
            eye: self.mae.map(|m| m.eye),
        }
        .serialize(s)
    }
}

/// One clip's errors.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClipScore {
    pub name: String,
    #[serde(serialize_with = "emotion_name")]
    pub emotion: Emotion,
    pub frames: usize,
    pub mae: Mae,
}

/// Scores of one emotion's clips.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EmotionScores {
    #[serde(serialize_with = "emotion_name")]
    pub emotion: Emotion,
    #[serde(flatten)]
    pub scores: Scores,
}

fn emotion_name<S: Serializer>(e: &Emotion, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.serialize_str(e.name())
}

/// An engine's errors on a dataset.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalReport {
    /// The engine's name ([`Engine::name`]).
    pub engine: String,
    /// Every clip pooled.
    pub overall: Scores,
    /// The emotions that have clips, in id order.
    pub per_emotion: Vec<EmotionScores>,
    /// Every clip, in the dataset's order.
    pub clips: Vec<ClipScore>,
}

impl EvalReport {
    /// The scores of one emotion, if the data has clips of it.
    pub fn emotion(&self, emotion: Emotion) -> Option<&Scores> {
        self.per_emotion
            .iter()
            .find(|s| s.emotion == emotion)
            .map(|s| &s.scores)
    }
}

/// Pooled sums of one engine while the clips go by.
struct Tally {
    per_emotion: [Sums; EMOTION_COUNT],
    clips: Vec<ClipScore>,
}

/// Evaluate engines on every clip of a dataset: each clip is loaded once and run through every
/// engine. `progress(clips done, clips in all)` is called after each clip.
///
/// A dataset with listing problems is refused ([`Error::Invalid`]); a clip that cannot be loaded, or
/// an engine that fails on it, stops the run with that error.
pub fn evaluate(
    dataset: &Dataset,
    engines: &[&dyn Engine],
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<EvalReport>> {
    if let Some(first) = dataset.problems.first() {
        return Err(Error::Invalid {
            path: dataset.path.clone(),
            count: dataset.problems.len(),
            first: first.message.clone(),
        });
    }
    let columns = RegionColumns::new();
    let mut tallies: Vec<Tally> = engines
        .iter()
        .map(|_| Tally {
            per_emotion: [Sums::default(); EMOTION_COUNT],
            clips: Vec::with_capacity(dataset.clips.len()),
        })
        .collect();
    for (i, clip) in dataset.clips.iter().enumerate() {
        let loaded = clip.load()?;
        let labels = loaded.controls.frames();
        let emotion = EmotionTrack::from(clip.emotion);
        for (engine, tally) in engines.iter().zip(&mut tallies) {
            let predicted = run(*engine, clip, &loaded.speech, &emotion, labels.len())?;
            let sums = columns.sums(&predicted[..labels.len()], labels);
            tally.per_emotion[clip.emotion.id()].add(&sums);
            if let Some(mae) = sums.scores(&columns).mae {
                tally.clips.push(ClipScore {
                    name: clip.name.clone(),
                    emotion: clip.emotion,
                    frames: sums.frames,
                    mae,
                });
            }
        }
        progress(i + 1, dataset.clips.len());
    }
    Ok(engines
        .iter()
        .zip(tallies)
        .map(|(engine, tally)| {
            let mut all = Sums::default();
            for s in &tally.per_emotion {
                all.add(s);
            }
            EvalReport {
                engine: engine.name().to_string(),
                overall: all.scores(&columns),
                per_emotion: Emotion::ALL
                    .iter()
                    .filter(|e| tally.per_emotion[e.id()].clips > 0)
                    .map(|&e| EmotionScores {
                        emotion: e,
                        scores: tally.per_emotion[e.id()].scores(&columns),
                    })
                    .collect(),
                clips: tally.clips,
            }
        })
        .collect())
}

/// The engine's raw frames for a clip, at least `labels` of them.
fn run(
    engine: &dyn Engine,
    clip: &Clip,
    speech: &emoface::audio::Speech,
    emotion: &EmotionTrack,
    labels: usize,
) -> Result<Vec<Frame>> {
    let anim = engine
        .animate(speech, emotion)
        .map_err(|source| Error::Engine {
            audio: clip.audio.clone(),
            engine: engine.name().to_string(),
            source,
        })?;
    if anim.len() < labels {
        return Err(Error::EngineFrames {
            audio: clip.audio.clone(),
            engine: engine.name().to_string(),
            predicted: anim.len(),
            labels,
        });
    }
    Ok(anim.into_frames())
}
