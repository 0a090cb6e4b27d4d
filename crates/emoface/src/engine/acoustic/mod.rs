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

use crate::animation::{Animation, FPS, Frame};
use crate::audio::{SAMPLE_RATE, Speech, frame_count};
use crate::emotion::EmotionTrack;

use super::{Engine, EngineError, EngineStream, Progress};
use articulation::{Dynamics, Tracker};
use expression::FaceMap;
use features::{Analyser, WINDOW, frame_centre};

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

/// Progress is reported every this many samples (one second).
const PROGRESS_STEP: usize = SAMPLE_RATE as usize;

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
        // Offline is the stream fed the whole clip: one code path, so the two cannot drift apart.
        let mut stream = AcousticStream::new(self, emotion.clone());
        let mut out = Vec::with_capacity(frames);
        for chunk in samples.chunks(PROGRESS_STEP) {
            out.extend(stream.push(chunk)?);
            progress(out.len(), frames);
        }
        out.extend(stream.finish()?);
        progress(frames, frames);
        Ok(Animation::new(FPS, out))
    }

    fn stream(&self, emotion: EmotionTrack) -> Result<Box<dyn EngineStream + '_>, EngineError> {
        Ok(Box::new(AcousticStream::new(self, emotion)))
    }
}

/// The weights-free engine on a live stream: 16 kHz samples in, frames out as soon as they are final.
///
/// Frame `t` is final once the analysis window of frame `t + lead_frames` has been heard: the look-ahead
/// is `lead_frames` frames plus half a window (16 ms), and at most one frame more while a frame's
/// samples arrive. The output equals [`AcousticEngine::animate`] on the whole clip, bit for bit, however
/// the audio is cut into chunks.
pub struct AcousticStream<'a> {
    engine: &'a AcousticEngine,
    emotion: EmotionTrack,
    analyser: Analyser,
    tracker: Tracker,
    dynamics: Dynamics,
    latest: articulation::Articulation,
    /// Samples from absolute index `offset` on.
    buffer: Vec<f32>,
    offset: usize,
    received: usize,
    analysed: usize,
    emitted: usize,
}

impl<'a> AcousticStream<'a> {
    fn new(engine: &'a AcousticEngine, emotion: EmotionTrack) -> Self {
        Self {
            engine,
            emotion,
            analyser: Analyser::new(),
            tracker: Tracker::default(),
            dynamics: Dynamics::default(),
            latest: articulation::REST,
            buffer: Vec::new(),
            offset: 0,
            received: 0,
            analysed: 0,
            emitted: 0,
        }
    }

    /// Analyse frame `k`, in order; windows reaching past the received samples see zeros there.
    fn analyse_next(&mut self) {
        let centre = frame_centre(self.analysed) - self.offset as i64;
        self.latest = self
            .tracker
            .update(&self.analyser.analyse(&self.buffer, centre));
        self.analysed += 1;
        // Later windows start after this one's: drop what no window needs any more.
        let keep_from = (frame_centre(self.analysed) - WINDOW as i64 / 2).max(0) as usize;
        if keep_from > self.offset {
            let drop = (keep_from - self.offset).min(self.buffer.len());
            self.buffer.drain(..drop);
            self.offset += drop;
        }
    }

    fn emit(&mut self) -> Frame {
        let t = self.emitted;
        let articulation = self.dynamics.step(self.latest);
        let weights = self.emotion.weights_at(t as f64 / f64::from(FPS));
        self.emitted += 1;
        self.engine
            .face
            .frame(&articulation, &weights, self.engine.settings.mouth_gain)
    }
}

impl EngineStream for AcousticStream<'_> {
    fn push(&mut self, samples: &[f32]) -> Result<Vec<Frame>, EngineError> {
        self.buffer.extend_from_slice(samples);
        self.received += samples.len();
        let lead = self.engine.settings.lead_frames;
        // Frames that exist for certain, and frames whose analysis window has been heard whole.
        let existing = frame_count(self.received);
        let received = self.received as i64;
        let heard = |k: usize| frame_centre(k) + WINDOW as i64 / 2 <= received;
        let mut out = Vec::new();
        loop {
            let k = self.emitted + lead;
            if k >= existing || !heard(k) {
                break;
            }
            while self.analysed <= k {
                self.analyse_next();
            }
            out.push(self.emit());
        }
        Ok(out)
    }

    fn finish(&mut self) -> Result<Vec<Frame>, EngineError> {
        let frames = frame_count(self.received);
        let lead = self.engine.settings.lead_frames;
        let mut out = Vec::new();
        while self.emitted < frames {
            // Near the end, frame t + lead does not exist: the clip's last frame drives the rest.
            let k = (self.emitted + lead).min(frames - 1);
            while self.analysed <= k {
                self.analyse_next();
            }
            out.push(self.emit());
        }
        Ok(out)
    }

    fn set_emotion(&mut self, emotion: EmotionTrack) {
        self.emotion = emotion;
    }

    fn emotion(&self) -> &EmotionTrack {
        &self.emotion
    }

    fn frames_out(&self) -> usize {
        self.emitted
    }

    fn lookahead_s(&self) -> f64 {
        self.engine.settings.lead_frames as f64 / f64::from(FPS)
            + (WINDOW / 2) as f64 / f64::from(SAMPLE_RATE)
    }
}
