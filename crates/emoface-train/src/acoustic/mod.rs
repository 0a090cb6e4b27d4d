//! Fitting the weights-free engine's readout (jaw opening, lip rounding) on performance data, and the
//! validation that says how it will do on a voice it never heard.
//!
//! The inputs of every 60 fps frame are the engine's own ([`emoface::engine::acoustic::clip_cues`]
//! through the layout's [`InputLayout::clip_inputs`]), so fitting and inference cannot disagree on a
//! feature. Each clip is fitted as recorded and in degraded copies ([`copies`]: white noise under
//! it, reverberant rooms), so that the readout does not lean on what noise and rooms blur.
//!
//! Targets are each clip's jaw column and the mean of its rounding columns, interpolated to the
//! 60 fps frames and standardised per set (an artist's rig and a video tracker's blendshapes weigh
//! alike), each set's frames weighted so that every set counts as much in all. The readout maps
//! back to the first set's scale: 1 is its 99th percentile, and digital silence is a shut mouth.
//!
//! [`Fitter::held_out`] measures the readout where it matters, on what its fit never saw: each set
//! fitted without it, and each speaker of a set with several fitted without them, on the clean
//! audio and on degraded copies of it (other draws than the fit's), through the whole engine as
//! `emoface eval` runs it, against the loudness envelope's baseline.

pub mod copies;
mod ridge;

use std::collections::BTreeSet;

use emoface::audio::{self, Speech};
use emoface::engine::AcousticEngine;
use emoface::engine::acoustic::clip_cues;
use emoface::engine::acoustic::readout::{ArticulationModel, InputLayout, Readout, Readouts};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::lipsync::{self, ClipFigures, Performance, PerformanceClip, SetFigures, pearson};
use copies::Degradation;
pub use ridge::RidgeError;

/// The most a readout is scaled up to undo least squares' shrinkage toward the mean.
const MAX_GAIN: f64 = 1.5;
/// Digital silence reads this far below 0, so that the engine's f32 sums cannot round it open.
const SILENCE_MARGIN: f64 = 1e-4;

/// How to fit a readout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitOptions {
    /// The frames each frame's readout sees.
    pub layout: InputLayout,
    /// Ridge penalty per unit of frame weight, on standardised inputs.
    pub lambda: f64,
    /// Levels below the speech of the noisy copies, in dB.
    pub noise_db: Vec<f64>,
    /// Reverberation times of the rooms of the reverberant copies, in seconds.
    pub room_s: Vec<f64>,
    /// Weight of each copy's frames against the clean recording's.
    pub copy_weight: f64,
    /// Seed of the copies' noise and rooms.
    pub seed: u64,
}

impl Default for FitOptions {
    /// What the shipped readout was fitted with, chosen by the smallest margin over the loudness
    /// envelope across sets left out, clean and degraded: frames from 150 ms before to 33 ms after,
    /// speech activity in the 33 ms ahead and in four spans reaching 500 ms back.
    fn default() -> Self {
        Self {
            layout: InputLayout {
                offsets: (-9..=2).collect(),
                activity_spans: vec![(1, 2), (-6, -1), (-15, -7), (-30, -16)],
            },
            lambda: 0.03,
            noise_db: vec![30.0, 20.0],
            room_s: vec![0.3, 0.7],
            copy_weight: 1.0,
            seed: 0,
        }
    }
}

impl FitOptions {
    /// The degraded copies each clip is fitted on, after the clean recording.
    pub fn copies(&self) -> Vec<Degradation> {
        let noise = self
            .noise_db
            .iter()
            .map(|&db_below| Degradation::Noise { db_below });
        let rooms = self
            .room_s
            .iter()
            .map(|&rt60_s| Degradation::Room { rt60_s });
        noise.chain(rooms).collect()
    }

    fn check(&self) -> Result<()> {
        let bad = |what: String| Err(Error::Options(what));
        if !(self.lambda.is_finite() && self.lambda > 0.0) {
            return bad(format!("lambda {} must be above 0", self.lambda));
        }
        if !(self.copy_weight.is_finite() && self.copy_weight >= 0.0) {
            return bad(format!(
                "copy weight {} must be 0 or more",
                self.copy_weight
            ));
        }
        if let Some(db) = self.noise_db.iter().find(|d| !(0.0..=60.0).contains(*d)) {
            return bad(format!(
                "noise {db} dB below the speech must be within 0..60"
            ));
        }
        if let Some(s) = self.room_s.iter().find(|s| !(0.05..=3.0).contains(*s)) {
            return bad(format!("reverberation time {s} s must be within 0.05..3"));
        }
        // The layout's own checks, on a readout of its size.
        let zero = Readout {
            weights: vec![0.0; self.layout.len()],
            bias: 0.0,
        };
        ArticulationModel::new(
            self.layout.clone(),
            Readouts {
                open: zero.clone(),
                round: zero,
            },
        )
        .map(|_| ())
        .map_err(Error::from)
    }
}

/// The degraded copies the held-out figures are also measured on, each drawn anew.
pub const HELD_OUT_COPIES: [Degradation; 3] = [
    Degradation::Noise { db_below: 20.0 },
    Degradation::Room { rt60_s: 0.7 },
    Degradation::Telephone,
];

/// One clip, decoded and analysed once for every fit.
struct Prepared {
    speech: Speech,
    /// The readout's inputs of every 60 fps frame, row-major: the clean recording, then each copy.
    inputs: Vec<Vec<f32>>,
    /// The jaw and the rounding at the 60 fps frames, standardised per set.
    jaw: Vec<f64>,
    round: Vec<f64>,
}

/// A set's targets at the 60 fps frames: mean, standard deviation and 99th percentile.
#[derive(Clone, Copy, Debug)]
struct Scale {
    mean: f64,
    sd: f64,
    p99: f64,
}

impl Scale {
    fn of(values: &[f64]) -> Self {
        let n = values.len().max(1) as f64;
        let mean = values.iter().sum::<f64>() / n;
        let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        Self {
            mean,
            sd: if sd > 0.0 { sd } else { 1.0 },
            p99: percentile(values, 99.0),
        }
    }
}

/// numpy's default (linear) percentile.
fn percentile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let Some(last) = sorted.len().checked_sub(1) else {
        return 0.0;
    };
    let at = q / 100.0 * last as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (at - lo as f64)
}

/// A readout file: the readout, with where it came from and how it did on what it never saw.
/// The engine reads the file's `layout` and `readouts` and ignores the rest.
#[derive(Clone, Debug, Serialize)]
pub struct ReadoutFile {
    pub about: String,
    /// Each set and speaker the readout was fitted on.
    pub fitted_on: Vec<String>,
    /// The 60 fps frames of clean speech it was fitted on (each copy has as many).
    pub frames: usize,
    pub options: FitOptions,
    /// The scale each readout was multiplied by (see [`MAX_GAIN`]).
    pub readout_gains: Gains,
    /// [`Fitter::held_out`]'s figures, when they were measured.
    pub held_out: Vec<HeldOut>,
    #[serde(flatten)]
    pub model: ArticulationModel,
}

/// The gains of the two readouts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Gains {
    pub open: f64,
    pub round: f64,
}

/// How a held-out figure's readout was fitted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Without the whole set (every speaker and recording of it).
    WithoutSet,
    /// Without each of the set's speakers in turn; their figures pooled.
    WithoutSpeaker,
}

/// The figures of one set, on one copy of its audio, from readouts that never saw it.
#[derive(Clone, Debug, Serialize)]
pub struct HeldOut {
    pub split: Split,
    /// "clean", or the copy ([`HELD_OUT_COPIES`]).
    pub audio: String,
    pub figures: SetFigures,
    pub clips: Vec<ClipFigures>,
}

/// Performance data decoded and analysed once, for fitting readouts on any part of it.
pub struct Fitter<'a> {
    data: &'a Performance,
    options: FitOptions,
    clips: Vec<Prepared>,
    /// The inputs of digital silence.
    silence: Vec<f32>,
    sets: Vec<String>,
    scales: Vec<(Scale, Scale)>,
}

impl<'a> Fitter<'a> {
    /// Decode and analyse every clip of `data`, clean and in the options' copies;
    /// `progress(clips done, clips in all)` after each clip.
    pub fn new(
        data: &'a Performance,
        options: FitOptions,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self> {
        options.check()?;
        let sets = data.sets().into_iter().map(str::to_string).collect();
        let copies = options.copies();
        let mut clips = Vec::with_capacity(data.clips.len());
        for (i, clip) in data.clips.iter().enumerate() {
            let speech = audio::load(&clip.audio)?;
            let mut inputs = vec![inputs_of(&options.layout, &speech)];
            for (j, copy) in copies.iter().enumerate() {
                let mut rng = copy_rng(options.seed, i, j);
                let degraded = Speech::from_samples_16k(copy.apply(speech.samples(), &mut rng))?;
                inputs.push(inputs_of(&options.layout, &degraded));
            }
            let grid: Vec<f64> = (0..speech.frame_count())
                .map(|k| k as f64 / f64::from(emoface::animation::FPS))
                .collect();
            clips.push(Prepared {
                jaw: lipsync::interp(&grid, &clip.times, &clip.jaw),
                round: lipsync::interp(&grid, &clip.times, &clip.rounding),
                speech,
                inputs,
            });
            progress(i + 1, data.clips.len());
        }
        let mut this = Self {
            silence: silence_inputs(&options.layout)?,
            data,
            options,
            clips,
            sets,
            scales: Vec::new(),
        };
        this.standardise();
        Ok(this)
    }

    /// Standardise each set's targets by its own scale.
    fn standardise(&mut self) {
        self.scales = self
            .sets
            .iter()
            .map(|set| {
                let of_set = |pick: fn(&Prepared) -> &Vec<f64>| -> Vec<f64> {
                    self.members(set)
                        .flat_map(|(_, p)| pick(p).clone())
                        .collect()
                };
                (
                    Scale::of(&of_set(|p| &p.jaw)),
                    Scale::of(&of_set(|p| &p.round)),
                )
            })
            .collect();
        for (i, clip) in self.data.clips.iter().enumerate() {
            let (jaw, round) = self.scales[self.set_index(&clip.set)];
            let p = &mut self.clips[i];
            p.jaw.iter_mut().for_each(|v| *v = (*v - jaw.mean) / jaw.sd);
            p.round
                .iter_mut()
                .for_each(|v| *v = (*v - round.mean) / round.sd);
        }
    }

    fn set_index(&self, set: &str) -> usize {
        self.sets.iter().position(|s| s == set).unwrap_or(0)
    }

    fn members<'b>(
        &'b self,
        set: &'b str,
    ) -> impl Iterator<Item = (&'b PerformanceClip, &'b Prepared)> + 'b {
        self.data
            .clips
            .iter()
            .zip(&self.clips)
            .filter(move |(c, _)| c.set == set)
    }

    /// The clips' frames of clean speech.
    pub fn frames(&self) -> usize {
        self.clips.iter().map(|p| p.speech.frame_count()).sum()
    }

    /// A readout fitted on the clips `include` keeps, and its gains.
    pub fn fit(
        &self,
        include: impl Fn(&PerformanceClip) -> bool,
    ) -> Result<(ArticulationModel, Gains)> {
        let kept: Vec<usize> = (0..self.clips.len())
            .filter(|&i| include(&self.data.clips[i]))
            .collect();
        self.fit_clips(&kept)
    }

    /// A readout fitted on the clips of these indices, and its gains.
    fn fit_clips(&self, kept: &[usize]) -> Result<(ArticulationModel, Gains)> {
        let frames_of_set = |set: &str| -> usize {
            kept.iter()
                .filter(|&&i| self.data.clips[i].set == set)
                .map(|&i| self.clips[i].speech.frame_count())
                .sum()
        };
        let sets: BTreeSet<&str> = kept
            .iter()
            .map(|&i| self.data.clips[i].set.as_str())
            .collect();
        let total: usize = kept
            .iter()
            .map(|&i| self.clips[i].speech.frame_count())
            .sum();
        let mut blocks = Vec::new();
        for &i in kept {
            let p = &self.clips[i];
            let balance =
                total as f64 / (sets.len() * frames_of_set(&self.data.clips[i].set)) as f64;
            for (j, inputs) in p.inputs.iter().enumerate() {
                let copy = if j == 0 {
                    1.0
                } else {
                    self.options.copy_weight
                };
                blocks.push(ridge::Block {
                    inputs,
                    weight: copy * balance,
                    targets: vec![&p.jaw, &p.round],
                });
            }
        }
        let fitted = ridge::fit(&blocks, self.options.layout.len(), self.options.lambda)?;
        // The first set of the data (of those kept) gives the scale the engine reads.
        let reference = self
            .sets
            .iter()
            .find(|s| sets.contains(s.as_str()))
            .map(|s| self.set_index(s))
            .unwrap_or(0);
        let (jaw_scale, round_scale) = self.scales[reference];
        let reference_rows: Vec<&[f32]> = kept
            .iter()
            .filter(|&&i| self.set_index(&self.data.clips[i].set) == reference)
            .flat_map(|&i| self.clips[i].inputs[0].chunks_exact(self.options.layout.len()))
            .collect();
        let to_engine = |linear: &ridge::Linear, scale: Scale| -> (Readout, f64) {
            // Least squares shrinks the predictions toward the mean (by r); a face that only ever
            // opens 80% as wide as a real one reads as mumbling. Scale so that the readout's 99th
            // percentile on the reference set matches the performances' (a gain, so a closed mouth
            // stays closed), but at most MAX_GAIN: a weak readout would otherwise purse the lips
            // through every syllable.
            let predicted: Vec<f64> = reference_rows
                .iter()
                .map(|row| scale.mean + scale.sd * linear.apply(row))
                .collect();
            let top = percentile(&predicted, 99.0);
            let gain = if top > 0.0 {
                (scale.p99 / top).min(MAX_GAIN)
            } else {
                1.0
            };
            let weights: Vec<f64> = linear
                .weights
                .iter()
                .map(|w| gain * w * scale.sd / scale.p99)
                .collect();
            // Digital silence is a shut mouth, exactly: the performances' rest is 0.
            let silence: f64 = weights
                .iter()
                .zip(&self.silence)
                .map(|(w, &x)| w * f64::from(x))
                .sum();
            let readout = Readout {
                weights: weights.iter().map(|&w| w as f32).collect(),
                bias: (-silence - SILENCE_MARGIN) as f32,
            };
            (readout, gain)
        };
        let (open, open_gain) = to_engine(&fitted[0], jaw_scale);
        let (round, round_gain) = to_engine(&fitted[1], round_scale);
        let model = ArticulationModel::new(self.options.layout.clone(), Readouts { open, round })?;
        Ok((
            model,
            Gains {
                open: open_gain,
                round: round_gain,
            },
        ))
    }

    /// A readout fitted on every clip, as a file with its provenance and `held_out` figures.
    pub fn readout_file(&self, held_out: Vec<HeldOut>) -> Result<ReadoutFile> {
        let (model, gains) = self.fit(|_| true)?;
        let fitted_on = self
            .data
            .clips
            .iter()
            .map(|c| match &c.speaker {
                Some(speaker) => format!("{}: {speaker}", c.set),
                None => c.set.clone(),
            })
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        Ok(ReadoutFile {
            about:
                "Linear readout of the weights-free engine (jaw opening, lip rounding) from its \
                    cues; written by `emoface fit-acoustic`."
                    .into(),
            fitted_on,
            frames: self.frames(),
            options: self.options.clone(),
            readout_gains: gains,
            held_out,
            model,
        })
    }

    /// The figures of readouts on what they were not fitted on: each set (of data with several)
    /// fitted without it, and each speaker of a set with several speakers fitted without them; on
    /// the clean audio, and, with `degraded`, on [`HELD_OUT_COPIES`] of it too.
    /// `progress(fits done, fits in all)` after each fit.
    pub fn held_out(
        &self,
        degraded: bool,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<HeldOut>> {
        let mut plans: Vec<(Split, String, Vec<Vec<usize>>)> = Vec::new();
        for set in &self.sets {
            let members: Vec<usize> = (0..self.clips.len())
                .filter(|&i| &self.data.clips[i].set == set)
                .collect();
            if self.sets.len() > 1 {
                plans.push((Split::WithoutSet, set.clone(), vec![members.clone()]));
            }
            let speakers: BTreeSet<&str> = members
                .iter()
                .filter_map(|&i| self.data.clips[i].speaker.as_deref())
                .collect();
            if speakers.len() > 1
                && members
                    .iter()
                    .all(|&i| self.data.clips[i].speaker.is_some())
            {
                let groups = speakers
                    .iter()
                    .map(|s| {
                        members
                            .iter()
                            .copied()
                            .filter(|&i| self.data.clips[i].speaker.as_deref() == Some(*s))
                            .collect()
                    })
                    .collect();
                plans.push((Split::WithoutSpeaker, set.clone(), groups));
            }
        }
        let fits: usize = plans.iter().map(|(_, _, groups)| groups.len()).sum();
        let audios: Vec<Option<Degradation>> = std::iter::once(None)
            .chain(
                HELD_OUT_COPIES
                    .iter()
                    .copied()
                    .map(Some)
                    .filter(|_| degraded),
            )
            .collect();
        let mut done = 0;
        let mut out = Vec::new();
        for (split, _set, groups) in plans {
            let mut clips: Vec<Vec<ClipFigures>> = vec![Vec::new(); audios.len()];
            for group in groups {
                let rest: Vec<usize> = (0..self.clips.len())
                    .filter(|i| !group.contains(i))
                    .collect();
                let (model, _) = self.fit_clips(&rest)?;
                let engine =
                    AcousticEngine::with_readout(Default::default(), model).map_err(|source| {
                        Error::Engine {
                            audio: self.data.path.clone(),
                            engine: "acoustic".into(),
                            source,
                        }
                    })?;
                for &i in &group {
                    let clip = &self.data.clips[i];
                    for (k, audio) in audios.iter().enumerate() {
                        let speech = match audio {
                            None => self.clips[i].speech.clone(),
                            Some(copy) => {
                                // Other draws than the fit's copies.
                                let mut rng = copy_rng(self.options.seed ^ HELD_OUT_SEED, i, k);
                                Speech::from_samples_16k(
                                    copy.apply(self.clips[i].speech.samples(), &mut rng),
                                )?
                            }
                        };
                        let prediction = clip.predict(&engine, &speech)?;
                        let envelope_r = match audio {
                            None => clip.envelope_r()?,
                            Some(_) => Some(envelope_r_of(clip, &speech)?),
                        };
                        clips[k].push(ClipFigures::new(clip, clip.score(&prediction), envelope_r));
                    }
                }
                done += 1;
                progress(done, fits);
            }
            for (audio, clips) in audios.iter().zip(clips) {
                let figures = lipsync::set_figures(&clips)
                    .into_iter()
                    .next()
                    .expect("a held-out group has clips");
                out.push(HeldOut {
                    split,
                    audio: audio.map_or("clean".to_string(), |c| c.to_string()),
                    figures,
                    clips,
                });
            }
        }
        Ok(out)
    }
}

/// Mixed into the seed of the held-out copies, so that they are other draws than the fit's.
const HELD_OUT_SEED: u64 = 0x9e37_79b9_7f4a_7c15;

/// The generator of clip `clip`'s copy `copy`.
fn copy_rng(seed: u64, clip: usize, copy: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream((clip as u64) << 8 | copy as u64);
    rng
}

/// The readout's inputs of every frame of `speech`, row-major.
fn inputs_of(layout: &InputLayout, speech: &Speech) -> Vec<f32> {
    layout.clip_inputs(&clip_cues(speech))
}

/// The inputs of a frame inside a second of digital silence.
fn silence_inputs(layout: &InputLayout) -> Result<Vec<f32>> {
    let speech = Speech::from_samples_16k(vec![0.0; audio::SAMPLE_RATE as usize])?;
    let all = inputs_of(layout, &speech);
    let frames = speech.frame_count();
    let row = frames / 2 * layout.len();
    Ok(all[row..row + layout.len()].to_vec())
}

/// The envelope baseline of `clip` on other audio of the same length (a degraded copy at 16 kHz).
fn envelope_r_of(clip: &PerformanceClip, speech: &Speech) -> Result<f64> {
    let level =
        lipsync::envelope(speech.samples(), audio::SAMPLE_RATE, &clip.times).map_err(|source| {
            Error::Envelope {
                audio: clip.audio.clone(),
                source,
            }
        })?;
    Ok(pearson(&level, &clip.jaw))
}
