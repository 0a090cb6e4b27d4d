//! From per-frame EAR to closed frames, blinks and the intervals between blinks.
//!
//! A blink is a run of at least `min_closed` (the paper: 3) consecutive closed frames. The interval
//! between two blinks runs from the first closed frame of one to the first closed frame of the next,
//! in frames; it is measured only when every frame from the one before the first blink up to the start
//! of the second was classified, so that neither onset hides in a gap and no blink can have been missed
//! in between.

use std::fmt::Write as _;

use super::ear::{FrameEar, ear_track};
use super::landmarks::LandmarkTrack;
use super::svm::{EarWindow, HALF_WINDOW, LinearSvm, WINDOW};
use super::{BlinkStatsError, Result};

/// Consecutive closed frames that make a blink (the paper's rule).
pub const DEFAULT_MIN_CLOSED: usize = 3;

/// EAR below which the threshold rule calls an eye closed (Soukupová and Čech's usual value).
pub const DEFAULT_THRESHOLD: f64 = 0.2;

/// How a frame is judged closed.
#[derive(Clone, Debug, PartialEq)]
pub enum EyeClosure {
    /// The paper's classifier over the 7-frame EAR window centred on the frame. The first and last
    /// three frames of a track, and frames within three of a gap, are not classified.
    Svm(LinearSvm),
    /// The plain rule: closed when the frame's EAR is below the threshold (0.2 is the usual value).
    Threshold(f64),
}

impl EyeClosure {
    /// Score of every frame, positive for closed (the SVM's decision value, or threshold minus EAR),
    /// with whether it is closed; `None` for frames that cannot be classified.
    pub fn classify(&self, ears: &[Option<f64>]) -> Vec<Option<(f64, bool)>> {
        match self {
            Self::Threshold(t) => ears.iter().map(|e| e.map(|e| (t - e, e < *t))).collect(),
            Self::Svm(svm) => (0..ears.len())
                .map(|t| {
                    let start = t.checked_sub(HALF_WINDOW)?;
                    let frames = ears.get(start..start + WINDOW)?;
                    let mut window: EarWindow = [0.0; WINDOW];
                    for (w, e) in window.iter_mut().zip(frames) {
                        *w = (*e)?;
                    }
                    Some((svm.decision(&window), svm.is_closed(&window)))
                })
                .collect(),
        }
    }

    fn validate(&self) -> Result<()> {
        match self {
            Self::Threshold(t) if !(t.is_finite() && *t > 0.0) => Err(BlinkStatsError::Input(
                format!("the EAR threshold must be a positive number, got {t}"),
            )),
            _ => Ok(()),
        }
    }
}

/// One blink: a run of closed frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Blink {
    /// Index of its first closed frame in the track.
    pub start: usize,
    /// Closed frames in the run.
    pub len: usize,
}

/// Runs of at least `min_closed` consecutive closed frames; a gap ends a run.
pub fn blink_runs(closed: &[Option<bool>], min_closed: usize) -> Vec<Blink> {
    let mut blinks = Vec::new();
    let mut run_start = None;
    // One step past the end closes a run that reaches it.
    for (t, c) in closed.iter().chain([&None]).enumerate() {
        match (c, run_start) {
            (Some(true), None) => run_start = Some(t),
            (Some(true), Some(_)) => {}
            (_, Some(start)) => {
                if t - start >= min_closed {
                    blinks.push(Blink {
                        start,
                        len: t - start,
                    });
                }
                run_start = None;
            }
            (_, None) => {}
        }
    }
    blinks
}

/// Frames from each blink's start to the next one's, where nothing between was a gap (see the module
/// documentation).
pub fn intervals_between(blinks: &[Blink], closed: &[Option<bool>]) -> Vec<usize> {
    blinks
        .windows(2)
        .filter(|pair| {
            pair[0].start > 0
                && closed[pair[0].start - 1..=pair[1].start]
                    .iter()
                    .all(Option::is_some)
        })
        .map(|pair| pair[1].start - pair[0].start)
        .collect()
}

/// Everything measured on one track.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub ears: Vec<Option<FrameEar>>,
    /// Classifier score per frame, positive for closed ([`EyeClosure::classify`]).
    pub scores: Vec<Option<f64>>,
    pub closed: Vec<Option<bool>>,
    pub blinks: Vec<Blink>,
    /// Intervals between blinks, in frames.
    pub intervals: Vec<usize>,
}

/// EAR, closed frames, blinks and intervals of a track.
pub fn detect_blinks(
    track: &LandmarkTrack,
    closure: &EyeClosure,
    min_closed: usize,
) -> Result<Detection> {
    closure.validate()?;
    if min_closed == 0 {
        return Err(BlinkStatsError::Input(
            "a blink needs at least 1 closed frame".into(),
        ));
    }
    let ears = ear_track(track);
    let means: Vec<Option<f64>> = ears.iter().map(|e| e.map(|e| e.mean)).collect();
    let classified = closure.classify(&means);
    let closed: Vec<Option<bool>> = classified.iter().map(|c| c.map(|c| c.1)).collect();
    let blinks = blink_runs(&closed, min_closed);
    let intervals = intervals_between(&blinks, &closed);
    Ok(Detection {
        scores: classified.iter().map(|c| c.map(|c| c.0)).collect(),
        ears,
        closed,
        blinks,
        intervals,
    })
}

impl Detection {
    /// Frames that could be classified.
    pub fn classified_frames(&self) -> usize {
        self.closed.iter().filter(|c| c.is_some()).count()
    }

    /// A per-frame CSV table: `frame,time_s,ear_right,ear_left,ear,score,closed,blink`. `frame` is the
    /// tracker's frame number; `time_s` comes from the track's timestamps, else from `fps`, else is
    /// empty; `closed` is 1 or 0; `blink` is the 1-based number of the blink a frame belongs to. Empty
    /// fields are values a frame does not have (no face, not classified, not in a blink).
    pub fn to_csv(&self, track: &LandmarkTrack, fps: Option<f64>) -> String {
        let mut blink_of = vec![None; self.closed.len()];
        for (n, b) in self.blinks.iter().enumerate() {
            for slot in &mut blink_of[b.start..b.start + b.len] {
                *slot = Some(n + 1);
            }
        }
        let opt = |v: Option<String>| v.unwrap_or_default();
        let mut out = String::from("frame,time_s,ear_right,ear_left,ear,score,closed,blink\n");
        for (t, ear) in self.ears.iter().enumerate() {
            let time = track
                .timestamps
                .as_ref()
                .and_then(|ts| ts.get(t).copied().flatten())
                .or_else(|| fps.map(|f| t as f64 / f));
            // Writing to a String cannot fail.
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{},{}",
                track.first_frame + t as u64,
                opt(time.map(|v| format!("{v:.4}"))),
                opt(ear.map(|e| format!("{:.6}", e.right))),
                opt(ear.map(|e| format!("{:.6}", e.left))),
                opt(ear.map(|e| format!("{:.6}", e.mean))),
                opt(self.scores[t].map(|s| format!("{s:.6}"))),
                opt(self.closed[t].map(|c| u8::from(c).to_string())),
                opt(blink_of[t].map(|n| n.to_string())),
            );
        }
        out
    }
}
