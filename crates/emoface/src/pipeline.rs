//! The one road from speech to a finished animation: engine, then post-processing, checked finite.
//!
//! Every caller takes it: the CLI's `animate`, each batch item and the server's `/v1/animate`.
//! [`EmotionSpec`] is the one place that turns what a user typed (an emotion, or a timeline, plus a
//! transition) into the [`EmotionTrack`] an engine reads.

use crate::animation::Animation;
use crate::audio::Speech;
use crate::emotion::{EmotionError, EmotionLevel, EmotionTrack};
use crate::engine::{Engine, Progress};
use crate::error::Result;
use crate::post::{self, PostSettings};

/// An emotion as a user gives it, not yet parsed.
#[derive(Clone, Debug, PartialEq)]
pub enum EmotionSpec {
    /// One emotion for the whole clip (`happy:0.6`).
    Constant(String),
    /// A timeline (`0:neutral,1.5:happy`).
    Timeline(String),
}

impl EmotionSpec {
    /// From the two optional fields of a request or a manifest row: neither is neutral, both is an
    /// error.
    pub fn from_fields(
        emotion: Option<&str>,
        timeline: Option<&str>,
    ) -> Result<Self, EmotionError> {
        match (emotion, timeline) {
            (Some(_), Some(_)) => Err(EmotionError::Both),
            (_, Some(t)) => Ok(Self::Timeline(t.to_string())),
            (e, None) => Ok(Self::Constant(e.unwrap_or("neutral").to_string())),
        }
    }

    /// The track it asks for, cross-fading over `transition_s` seconds.
    pub fn track(&self, transition_s: f64) -> Result<EmotionTrack, EmotionError> {
        let track = match self {
            Self::Constant(e) => EmotionTrack::constant(e.parse::<EmotionLevel>()?),
            Self::Timeline(t) => EmotionTrack::parse_timeline(t)?,
        };
        track.with_transition(transition_s)
    }
}

/// Animate `speech` on `engine` with `emotion`, then apply `post`: the finished animation, every
/// value finite (an engine that made a NaN is an error here, before anything is written).
pub fn animate(
    engine: &dyn Engine,
    speech: &Speech,
    emotion: &EmotionTrack,
    post: &PostSettings,
) -> Result<Animation> {
    animate_with_progress(engine, speech, emotion, post, &mut |_, _| {})
}

/// [`animate`], reporting the engine's progress (frames done, frames in all).
pub fn animate_with_progress(
    engine: &dyn Engine,
    speech: &Speech,
    emotion: &EmotionTrack,
    post: &PostSettings,
    progress: Progress<'_>,
) -> Result<Animation> {
    let mut anim = engine.animate_with_progress(speech, emotion, progress)?;
    post::apply(&mut anim, post)?;
    anim.check_finite()?;
    Ok(anim)
}
