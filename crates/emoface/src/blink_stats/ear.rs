//! Eye aspect ratio (Soukupová and Čech, 2016), the paper's per-frame measure of eye openness:
//! `EAR = (|p2 - p6| + |p3 - p5|) / (2 |p1 - p4|)` over an eye's six landmarks, averaged over both eyes.
//! About 0.3 for an open eye, near 0 for a closed one.

use std::ops::Range;

use super::landmarks::{LANDMARK_COUNT, LandmarkTrack, Point};

/// The subject's right eye (on the image's left): points 37-42 of the 68-point layout, 1-based.
pub const RIGHT_EYE: Range<usize> = 36..42;
/// The subject's left eye: points 43-48, 1-based.
pub const LEFT_EYE: Range<usize> = 42..48;

/// The eye aspect ratios of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameEar {
    /// EAR of the subject's right eye ([`RIGHT_EYE`]).
    pub right: f64,
    /// EAR of the subject's left eye ([`LEFT_EYE`]).
    pub left: f64,
    /// Their mean: what the classifiers use.
    pub mean: f64,
}

fn distance(a: Point, b: Point) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// EAR of one eye's six points `p1..p6` (corner, two upper lids, corner, two lower lids). `None` for
/// an eye of zero width, which no real face has: the tracker put every point in one place.
pub fn eye_aspect_ratio(eye: &[Point; 6]) -> Option<f64> {
    let [p1, p2, p3, p4, p5, p6] = *eye;
    let width = distance(p1, p4);
    let ear = (distance(p2, p6) + distance(p3, p5)) / (2.0 * width);
    (width > 0.0 && ear.is_finite()).then_some(ear)
}

/// Both eyes' EAR of one face; `None` unless both eyes are measurable.
pub fn frame_ear(face: &[Point; LANDMARK_COUNT]) -> Option<FrameEar> {
    let eye = |range: Range<usize>| -> Option<f64> {
        let points: &[Point; 6] = face[range].try_into().ok()?;
        eye_aspect_ratio(points)
    };
    let right = eye(RIGHT_EYE)?;
    let left = eye(LEFT_EYE)?;
    Some(FrameEar {
        right,
        left,
        mean: (right + left) / 2.0,
    })
}

/// EAR of every frame of a track; frames without a face stay gaps.
pub fn ear_track(track: &LandmarkTrack) -> Vec<Option<FrameEar>> {
    track
        .frames
        .iter()
        .map(|f| f.as_deref().and_then(frame_ear))
        .collect()
}
