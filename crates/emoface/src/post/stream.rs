//! Post-processing on a live stream of frames, equal to [`super::apply`] on the whole clip.
//!
//! Smoothing is the one step that looks ahead: a frame is final once the `window / 2` frames after it
//! have arrived, so the stream holds back that many frames (7 at the paper's window of 15, 117 ms at
//! 60 fps). Blinks and gaze walk the same seeded sequences as offline and need no look-ahead.

use std::collections::VecDeque;

use crate::animation::Frame;
use crate::rig::{CONTROL_COUNT, Rig};

use super::blink::{Blink, Blinks, LEFT_BLINK, RIGHT_BLINK, blink_value};
use super::gaze::{GAZE_X, GAZE_Y, GazeMove, GazeMoves};
use super::savgol::{savgol_coefficients, smooth_point};
use super::{PostError, PostSettings};

/// Frames in, post-processed frames out, in order.
pub struct PostStream {
    smoothing: Option<Smoothing>,
    clamp: bool,
    blink: Option<BlinkWalk>,
    gaze: Option<GazeWalk>,
    /// Index of the next frame to leave the stream.
    emitted: usize,
}

struct Smoothing {
    coefficients: Vec<f64>,
    /// Frames from index `first` on; the first frame is kept for the "nearest" start padding.
    frames: VecDeque<Frame>,
    first: usize,
    start_frame: Option<Frame>,
    received: usize,
}

struct BlinkWalk {
    blinks: Blinks,
    next: Option<Blink>,
    profile: Vec<f32>,
    columns: [usize; 2],
}

struct GazeWalk {
    moves: GazeMoves,
    current: Option<GazeMove>,
    next: Option<GazeMove>,
    move_frames: usize,
    columns: [usize; 2],
}

impl PostStream {
    /// A stream for frames at `fps` with these (validated) settings.
    pub fn new(settings: &PostSettings, fps: u32) -> Result<Self, PostError> {
        settings.validate()?;
        let rig = Rig::metahuman();
        let smoothing = settings.smooth.as_ref().map(|s| Smoothing {
            coefficients: savgol_coefficients(s.window, s.order),
            frames: VecDeque::new(),
            first: 0,
            start_frame: None,
            received: 0,
        });
        let blink = match &settings.blink {
            Some(b) => {
                let mut blinks = Blinks::new(b, fps, settings.seed)?;
                let next = blinks.next();
                Some(BlinkWalk {
                    blinks,
                    next,
                    profile: b.profile.clone(),
                    columns: [rig.column(LEFT_BLINK), rig.column(RIGHT_BLINK)],
                })
            }
            None => None,
        };
        let gaze = match &settings.gaze {
            Some(g) => {
                let mut moves = GazeMoves::new(g, settings.seed)?;
                let next = moves.next();
                Some(GazeWalk {
                    moves,
                    current: None,
                    next,
                    move_frames: g.move_frames,
                    columns: [rig.column(GAZE_X), rig.column(GAZE_Y)],
                })
            }
            None => None,
        };
        Ok(Self {
            clamp: smoothing.is_some(),
            smoothing,
            blink,
            gaze,
            emitted: 0,
        })
    }

    /// Frames the stream holds back before they are final.
    pub fn delay_frames(&self) -> usize {
        self.smoothing
            .as_ref()
            .map_or(0, |s| s.coefficients.len() / 2)
    }

    /// Add frames; returns the frames that are now final.
    pub fn push(&mut self, frames: &[Frame]) -> Vec<Frame> {
        let Some(s) = &mut self.smoothing else {
            return frames.iter().map(|f| self.finish_frame(*f)).collect();
        };
        for f in frames {
            s.start_frame.get_or_insert(*f);
            s.frames.push_back(*f);
            s.received += 1;
        }
        let ready = s.received.saturating_sub(s.coefficients.len() / 2);
        self.drain(ready)
    }

    /// The clip has ended: the last frames, smoothed with the last frame repeated as the "nearest"
    /// padding.
    pub fn finish(&mut self) -> Vec<Frame> {
        let received = self.smoothing.as_ref().map_or(0, |s| s.received);
        self.drain(received)
    }

    /// Smooth and emit the frames before `ready`; indices past the frames received so far are clamped
    /// to the last one, which is right only once the clip has ended (or never reached before it).
    fn drain(&mut self, ready: usize) -> Vec<Frame> {
        let mut out = Vec::new();
        while self.emitted < ready {
            let i = self.emitted;
            let Some(s) = &mut self.smoothing else { break };
            let half = s.coefficients.len() / 2;
            let (first, last) = (s.first, s.received - 1);
            let (frames, start) = (&s.frames, s.start_frame.unwrap_or([0.0; CONTROL_COUNT]));
            let at = |k: usize| match k.min(last).checked_sub(first) {
                Some(j) => frames[j],
                None => start,
            };
            let mut smoothed = [0.0f32; CONTROL_COUNT];
            for (c, v) in smoothed.iter_mut().enumerate() {
                *v = smooth_point(&s.coefficients, |j| at((i + j).saturating_sub(half))[c]);
            }
            // The next frame's window starts at i + 1 - half; keep the last frame for the end padding.
            while s.first < (i + 1).saturating_sub(half) && s.frames.len() > 1 {
                s.frames.pop_front();
                s.first += 1;
            }
            out.push(self.finish_frame(smoothed));
        }
        out
    }

    /// Clamp (after smoothing), blink and gaze for the next frame, and count it.
    fn finish_frame(&mut self, mut frame: Frame) -> Frame {
        let i = self.emitted;
        if self.clamp {
            for (v, c) in frame.iter_mut().zip(Rig::metahuman().controls()) {
                *v = c.clamp(*v);
            }
        }
        if let Some(b) = &mut self.blink {
            while let Some(next) = &b.next {
                if i < next.start + b.profile.len() {
                    break;
                }
                b.next = b.blinks.next();
            }
            if let Some(next) = &b.next
                && i >= next.start
            {
                let k = b.profile[i - next.start];
                for &c in &b.columns {
                    frame[c] = blink_value(frame[c], k);
                }
            }
        }
        if let Some(g) = &mut self.gaze {
            while g.next.as_ref().is_some_and(|n| n.start <= i) {
                g.current = g.next.take();
                g.next = g.moves.next();
            }
            let point = g
                .current
                .as_ref()
                .map_or([0.0, 0.0], |m| m.point_at(i - m.start + 1, g.move_frames));
            frame[g.columns[0]] = point[0] as f32;
            frame[g.columns[1]] = point[1] as f32;
        }
        self.emitted += 1;
        frame
    }
}
