//! Emotion input: one label, or a timeline of labels with intensities, as per-frame blend weights.
//!
//! Every engine takes an [`EmotionTrack`] and asks it for [`EmotionTrack::weights_at`]: seven weights that
//! sum to one. An emotion at intensity `a` is `a` of that emotion and `1 - a` of neutral, so the neural
//! engine can blend emotion embeddings and the weights-free engine can blend expressions with one rule.

use std::fmt;
use std::str::FromStr;

use thiserror::Error;

/// The seven emotion classes of EmoFace, with the reference ids.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Emotion {
    Angry = 0,
    Disgust = 1,
    Fear = 2,
    Happy = 3,
    Neutral = 4,
    Sad = 5,
    Surprise = 6,
}

/// Number of emotion classes.
pub const EMOTION_COUNT: usize = 7;

/// Per-frame blend of the seven emotions, indexed by [`Emotion::id`]; the weights sum to one.
pub type EmotionWeights = [f32; EMOTION_COUNT];

impl Emotion {
    /// All emotions in id order.
    pub const ALL: [Emotion; EMOTION_COUNT] = [
        Emotion::Angry,
        Emotion::Disgust,
        Emotion::Fear,
        Emotion::Happy,
        Emotion::Neutral,
        Emotion::Sad,
        Emotion::Surprise,
    ];

    /// The reference id (0 angry ... 6 surprise).
    pub fn id(self) -> usize {
        self as usize
    }

    /// The emotion with a reference id.
    pub fn from_id(id: usize) -> Option<Emotion> {
        Emotion::ALL.get(id).copied()
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Emotion::Angry => "angry",
            Emotion::Disgust => "disgust",
            Emotion::Fear => "fear",
            Emotion::Happy => "happy",
            Emotion::Neutral => "neutral",
            Emotion::Sad => "sad",
            Emotion::Surprise => "surprise",
        }
    }

    /// The three-letter prefix of reference dataset file names (`ang`, `dis`, ...).
    pub fn prefix(self) -> &'static str {
        &self.name()[..3]
    }
}

impl fmt::Display for Emotion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A problem with an emotion or timeline given by the user.
#[derive(Debug, Error, PartialEq)]
pub enum EmotionError {
    #[error(
        "unknown emotion {0:?}: use angry, disgust, fear, happy, neutral, sad, surprise or an id 0-6"
    )]
    Unknown(String),
    #[error("bad intensity {0:?}: give a number from 0 to 1")]
    Intensity(String),
    #[error("bad timeline key {0:?}: write time:emotion[:intensity], e.g. 1.5:happy:0.8")]
    Key(String),
    #[error("bad time {0:?} in timeline: give seconds, 0 or more")]
    Time(String),
    #[error("timeline keys must be in increasing time order ({0} s follows {1} s)")]
    Order(f64, f64),
    #[error("the timeline is empty")]
    Empty,
    #[error("bad transition time {0}: give seconds, 0 or more")]
    Transition(f64),
    #[error("give either an emotion or a timeline, not both")]
    Both,
}

impl FromStr for Emotion {
    type Err = EmotionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().to_ascii_lowercase();
        if let Ok(id) = t.parse::<usize>() {
            return Emotion::from_id(id).ok_or_else(|| EmotionError::Unknown(s.to_string()));
        }
        Emotion::ALL
            .into_iter()
            .find(|e| e.name() == t || (t.len() >= 3 && e.name().starts_with(&t)))
            .ok_or_else(|| EmotionError::Unknown(s.to_string()))
    }
}

fn parse_intensity(s: &str) -> Result<f32, EmotionError> {
    match s.trim().parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(EmotionError::Intensity(s.to_string())),
    }
}

/// An emotion at an intensity from 0 (neutral face) to 1 (full expression).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmotionLevel {
    pub emotion: Emotion,
    pub intensity: f32,
}

impl EmotionLevel {
    /// Full intensity.
    pub fn full(emotion: Emotion) -> Self {
        Self {
            emotion,
            intensity: 1.0,
        }
    }

    /// The blend weights of this level: `intensity` of the emotion, the rest neutral.
    pub fn weights(&self) -> EmotionWeights {
        let mut w = [0.0; EMOTION_COUNT];
        w[Emotion::Neutral.id()] += 1.0 - self.intensity;
        w[self.emotion.id()] += self.intensity;
        w
    }
}

impl FromStr for EmotionLevel {
    type Err = EmotionError;

    /// `happy`, `3`, `happy:0.6`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.split_once(':') {
            Some((e, i)) => Ok(Self {
                emotion: e.parse()?,
                intensity: parse_intensity(i)?,
            }),
            None => Ok(Self::full(s.parse()?)),
        }
    }
}

/// One key of a timeline: from `time_s` on, the face moves to `level`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmotionKey {
    pub time_s: f64,
    pub level: EmotionLevel,
}

/// Default length of the cross-fade between timeline keys, in seconds.
pub const DEFAULT_TRANSITION_S: f64 = 0.5;

/// The emotion over a clip: keys in time order, with smooth (smoothstep) cross-fades of
/// `transition_s` seconds that start at each key's time. Before the first key the first key holds.
#[derive(Clone, Debug, PartialEq)]
pub struct EmotionTrack {
    keys: Vec<EmotionKey>,
    transition_s: f64,
}

impl EmotionTrack {
    /// One emotion level for the whole clip.
    pub fn constant(level: EmotionLevel) -> Self {
        Self {
            keys: vec![EmotionKey { time_s: 0.0, level }],
            transition_s: DEFAULT_TRANSITION_S,
        }
    }

    /// A timeline from keys in increasing time order.
    pub fn timeline(keys: Vec<EmotionKey>) -> Result<Self, EmotionError> {
        if keys.is_empty() {
            return Err(EmotionError::Empty);
        }
        for pair in keys.windows(2) {
            if pair[1].time_s <= pair[0].time_s {
                return Err(EmotionError::Order(pair[1].time_s, pair[0].time_s));
            }
        }
        Ok(Self {
            keys,
            transition_s: DEFAULT_TRANSITION_S,
        })
    }

    /// Parse `time:emotion[:intensity]` keys separated by commas or spaces, e.g.
    /// `0:neutral,1.5:happy:0.8,4:sad`.
    pub fn parse_timeline(s: &str) -> Result<Self, EmotionError> {
        let keys = s
            .split([',', ' ', ';'])
            .filter(|k| !k.trim().is_empty())
            .map(|k| {
                let (time, level) = k
                    .split_once(':')
                    .ok_or_else(|| EmotionError::Key(k.to_string()))?;
                let time_s = match time.trim().parse::<f64>() {
                    Ok(t) if t.is_finite() && t >= 0.0 => t,
                    _ => return Err(EmotionError::Time(time.to_string())),
                };
                Ok(EmotionKey {
                    time_s,
                    level: level.parse()?,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Self::timeline(keys)
    }

    /// Add a key after the last one, e.g. a live emotion change. A key at or before the last key's time
    /// replaces the keys from its time on, so a change is never refused for arriving late.
    pub fn with_key(mut self, key: EmotionKey) -> Result<Self, EmotionError> {
        if !(key.time_s.is_finite() && key.time_s >= 0.0) {
            return Err(EmotionError::Time(key.time_s.to_string()));
        }
        self.keys.retain(|k| k.time_s < key.time_s);
        if self.keys.is_empty() {
            // The first key holds from the start; keep it so the past frames' weights stay as they were.
            return Ok(Self {
                keys: vec![EmotionKey {
                    time_s: 0.0,
                    level: key.level,
                }],
                ..self
            });
        }
        self.keys.push(key);
        Ok(self)
    }

    /// Set the cross-fade length in seconds (0 switches at once).
    pub fn with_transition(mut self, transition_s: f64) -> Result<Self, EmotionError> {
        if !(transition_s.is_finite() && transition_s >= 0.0) {
            return Err(EmotionError::Transition(transition_s));
        }
        self.transition_s = transition_s;
        Ok(self)
    }

    /// The keys, in time order.
    pub fn keys(&self) -> &[EmotionKey] {
        &self.keys
    }

    /// Cross-fade length in seconds.
    pub fn transition_s(&self) -> f64 {
        self.transition_s
    }

    /// Blend weights at time `t` seconds.
    pub fn weights_at(&self, t: f64) -> EmotionWeights {
        let mut w = self.keys[0].level.weights();
        // Each key fades in from wherever the previous fades had got to, so the weights are continuous
        // even when a key arrives before the previous transition has finished.
        for next in &self.keys[1..] {
            if t < next.time_s {
                break;
            }
            let a = if self.transition_s == 0.0 {
                1.0
            } else {
                smoothstep(((t - next.time_s) / self.transition_s).min(1.0)) as f32
            };
            let target = next.level.weights();
            for (wi, ti) in w.iter_mut().zip(target) {
                *wi += (ti - *wi) * a;
            }
        }
        w
    }

    /// Blend weights for each of `frames` frames at `fps`.
    pub fn frame_weights(&self, frames: usize, fps: u32) -> Vec<EmotionWeights> {
        (0..frames)
            .map(|i| self.weights_at(i as f64 / f64::from(fps)))
            .collect()
    }
}

impl From<Emotion> for EmotionTrack {
    fn from(e: Emotion) -> Self {
        Self::constant(EmotionLevel::full(e))
    }
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}
