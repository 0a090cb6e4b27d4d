//! The engine's output: `T` frames of the 174 face-board controls at a fixed frame rate.

use thiserror::Error;

use crate::rig::{CONTROL_COUNT, Rig};

/// Frame rate of EmoFace animation (frames per second).
pub const FPS: u32 = 60;

/// One frame: a value for every column of the [`Rig`], in column order.
pub type Frame = [f32; CONTROL_COUNT];

/// A NaN or infinite value where a finished animation is written or sent. Inputs are checked so
/// that none arises; every writer checks again, so that none ever reaches a file or a client.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("frame {frame}, control {control}: {value} is not a finite number; nothing was written")]
pub struct NonFiniteValue {
    pub frame: usize,
    pub control: String,
    pub value: f32,
}

/// The first NaN or infinite value of `frames`, as an error; `first` is the number of `frames[0]`.
pub fn check_finite(frames: &[Frame], first: usize) -> Result<(), NonFiniteValue> {
    for (t, frame) in frames.iter().enumerate() {
        if let Some(c) = frame.iter().position(|v| !v.is_finite()) {
            return Err(NonFiniteValue {
                frame: first + t,
                control: Rig::metahuman().column_key(c).into_owned(),
                value: frame[c],
            });
        }
    }
    Ok(())
}

/// A `T x 174` animation.
#[derive(Clone, Debug, PartialEq)]
pub struct Animation {
    fps: u32,
    frames: Vec<Frame>,
}

impl Animation {
    /// An animation from frames at `fps` frames per second.
    pub fn new(fps: u32, frames: Vec<Frame>) -> Self {
        Self { fps, frames }
    }

    /// `len` frames of zeros at the EmoFace rate.
    pub fn zeros(len: usize) -> Self {
        Self::new(FPS, vec![[0.0; CONTROL_COUNT]; len])
    }

    /// Frames per second.
    pub fn fps(&self) -> u32 {
        self.fps
    }

    /// Number of frames `T`.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True when there are no frames.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Length in seconds.
    pub fn duration_s(&self) -> f64 {
        self.frames.len() as f64 / f64::from(self.fps)
    }

    /// The frames, in time order.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// The frames, mutable.
    pub fn frames_mut(&mut self) -> &mut [Frame] {
        &mut self.frames
    }

    /// Take the frames out.
    pub fn into_frames(self) -> Vec<Frame> {
        self.frames
    }

    /// One control's curve over time.
    pub fn channel(&self, column: usize) -> Vec<f32> {
        self.frames.iter().map(|f| f[column]).collect()
    }

    /// Replace one control's curve; `values` must have one value per frame.
    pub fn set_channel(&mut self, column: usize, values: &[f32]) {
        assert_eq!(values.len(), self.frames.len(), "one value per frame");
        for (frame, &v) in self.frames.iter_mut().zip(values) {
            frame[column] = v;
        }
    }

    /// The first NaN or infinite value, as an error.
    pub fn check_finite(&self) -> Result<(), NonFiniteValue> {
        check_finite(&self.frames, 0)
    }

    /// Clamp every value into the face board's range for its control.
    pub fn clamp_to_rig(&mut self) {
        let rig = Rig::metahuman();
        for frame in &mut self.frames {
            for (v, c) in frame.iter_mut().zip(rig.controls()) {
                *v = c.clamp(*v);
            }
        }
    }
}
