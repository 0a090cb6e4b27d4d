//! The weights-free engine: mouth motion from the audio itself, a whole-face expression per emotion.
//!
//! # How it works
//! 1. [`features`]: every 60 fps frame, a 32 ms Hann window of the 16 kHz signal gives band energies
//!    (60-400 Hz, 400-2500 Hz, 2500-4500 Hz, 4500-8000 Hz), voicing and F0 from the autocorrelation,
//!    and F1/F2 from the peaks of a 16th-order LPC envelope.
//! 2. [`articulation`]: causal trackers of the noise floor, the speaker's level and mean formants turn
//!    those into jaw opening (sonorant energy against the speaker's level, syllable nuclei emphasised
//!    against a 150 ms average, scaled by F1), rounding (low F2), spreading (high F2), closure (pauses
//!    inside speech, nasal murmur, rest in silence), frication (s vs sh from the high bands) and accent
//!    (pitch and loudness peaks). Articulation is read `lead_frames` ahead, since the lips move before
//!    the sound they shape is heard, then given inertia.
//! 3. [`expression`]: articulation maps to about 40 mouth controls; each emotion adds an expression over
//!    the whole face and scales articulation (angry speech is wider, sad speech smaller), blended by the
//!    emotion track's per-frame weights. Every value is clamped to the face board's range.
//!
//! # Limits
//! It reads acoustics, not phonemes: it cannot tell /m/ from /n/ or /f/ from /th/, places the tongue only
//! roughly, and has no coarticulation model beyond inertia. Formant tracking assumes one voice without
//! heavy music or noise under it. Eye blinks and gaze come from the post-processing stage.

pub mod articulation;
pub mod expression;
pub mod features;

use serde::{Deserialize, Serialize};

use crate::animation::{Animation, FPS};
use crate::audio::Speech;
use crate::emotion::EmotionTrack;

use super::{Engine, EngineError, Progress};
use articulation::{Dynamics, Tracker};
use expression::FaceMap;
use features::{Analyser, frame_centre};

/// User settings of the weights-free engine.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AcousticSettings {
    /// How many frames ahead of the sound the mouth moves (2 frames = 33 ms).
    pub lead_frames: usize,
    /// Scale of all speech motion (1 = as designed).
    pub mouth_gain: f32,
}

impl Default for AcousticSettings {
    fn default() -> Self {
        Self {
            lead_frames: 2,
            mouth_gain: 1.0,
        }
    }
}

/// The weights-free engine.
#[derive(Default)]
pub struct AcousticEngine {
    settings: AcousticSettings,
    face: FaceMap,
}

impl AcousticEngine {
    /// An engine with the given settings.
    pub fn new(settings: AcousticSettings) -> Result<Self, EngineError> {
        if !(settings.mouth_gain.is_finite() && (0.0..=3.0).contains(&settings.mouth_gain)) {
            return Err(EngineError::Settings(format!(
                "mouth_gain {} must be within 0..3",
                settings.mouth_gain
            )));
        }
        if settings.lead_frames > 30 {
            return Err(EngineError::Settings(format!(
                "lead_frames {} must be at most 30",
                settings.lead_frames
            )));
        }
        Ok(Self {
            settings,
            face: FaceMap::new(),
        })
    }

    /// The engine's settings.
    pub fn settings(&self) -> &AcousticSettings {
        &self.settings
    }
}

/// Progress is reported every this many frames.
const PROGRESS_STEP: usize = 600;

impl Engine for AcousticEngine {
    fn name(&self) -> &str {
        "acoustic"
    }

    fn animate_with_progress(
        &self,
        speech: &Speech,
        emotion: &EmotionTrack,
        progress: Progress<'_>,
    ) -> Result<Animation, EngineError> {
        let samples = speech.samples();
        let frames = speech.frame_count();
        let lead = self.settings.lead_frames;
        let mut analyser = Analyser::new();
        let mut tracker = Tracker::default();
        let mut dynamics = Dynamics::default();
        // Articulation of frame t + lead drives output frame t; the last frames hold the clip's end. The
        // trackers run in frame order, so a stream with `lead` frames of look-ahead gives the same output.
        let mut latest = articulation::REST;
        let mut analysed = 0;
        let mut out = Vec::with_capacity(frames);
        for t in 0..frames {
            while analysed <= (t + lead).min(frames - 1) {
                latest = tracker.update(&analyser.analyse(samples, frame_centre(analysed)));
                analysed += 1;
            }
            let articulation = dynamics.step(latest);
            let weights = emotion.weights_at(t as f64 / f64::from(FPS));
            out.push(
                self.face
                    .frame(&articulation, &weights, self.settings.mouth_gain),
            );
            if t % PROGRESS_STEP == 0 {
                progress(t, frames);
            }
        }
        progress(frames, frames);
        Ok(Animation::new(FPS, out))
    }
}
