//! The weights-free engine: mouth motion from the audio itself, a whole-face expression per emotion.
//!
//! # How it works
//! 1. [`features`]: every 60 fps frame, a 32 ms Hann window of the 16 kHz signal gives the speech-band
//!    level, six mel-spaced band energies, band energies for frication and nasality, voicing and F0
//!    from the autocorrelation, and F1/F2 from the peaks of a 16th-order LPC envelope.
//! 2. [`articulation`]: causal trackers of the noise floor, the speaker's level and mean formants turn
//!    those into speaker-normalised cues: levels and formants relative to the speaker's, voicing,
//!    speech activity, frication, nasality, spreading, accent.
//! 3. [`readout`]: a linear readout, fitted on real performances (an artist's animation of Mandarin
//!    speech, video-tracked English speakers), reads jaw opening and lip rounding from the level,
//!    voicing and F1 of the frames around each frame (150 ms before to 33 ms after) and whether
//!    speech was heard in spans reaching 500 ms back and 33 ms ahead. Closure, spreading and
//!    frication are added from the frame's cues.
//! 4. [`expression`]: articulation maps to about 40 mouth controls; each emotion adds an expression over
//!    the whole face that leaves the lips free to articulate, and scales articulation (angry speech is
//!    wider, sad speech smaller), blended by the emotion track's per-frame weights. Every value is
//!    clamped to the face board's range.
//!
//! # Limits
//! It reads acoustics, not phonemes: it cannot tell /m/ from /n/ or /f/ from /th/, places the tongue only
//! roughly, and tells rounded vowels from others only weakly. Formant tracking assumes one voice
//! without heavy music or noise under it. Eye blinks and gaze come from the post-processing stage.

pub mod articulation;
pub mod expression;
pub mod features;
pub mod readout;

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::animation::{Animation, FPS, Frame};
use crate::audio::{SAMPLE_RATE, Speech, frame_count};
use crate::emotion::EmotionTrack;

use super::{Engine, EngineError, EngineStream, Progress};
use articulation::{Articulation, Cues, Dynamics, Tracker};
use expression::FaceMap;
use features::{Analyser, WINDOW, frame_centre};
use readout::ArticulationModel;

/// User settings of the weights-free engine.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AcousticSettings {
    /// How many frames earlier than the learned timing the mouth moves (0: as real mouths move
    /// against their sound; each frame is 17 ms).
    pub lead_frames: usize,
    /// Scale of all speech motion (1 = as designed).
    pub mouth_gain: f32,
}

impl Default for AcousticSettings {
    fn default() -> Self {
        Self {
            lead_frames: 0,
            mouth_gain: 1.0,
        }
    }
}

/// The weights-free engine.
pub struct AcousticEngine {
    settings: AcousticSettings,
    face: FaceMap,
    readout: ArticulationModel,
}

impl Default for AcousticEngine {
    fn default() -> Self {
        Self {
            settings: AcousticSettings::default(),
            face: FaceMap::new(),
            readout: ArticulationModel::builtin().clone(),
        }
    }
}

impl AcousticEngine {
    /// An engine with the given settings and the shipped readout.
    pub fn new(settings: AcousticSettings) -> Result<Self, EngineError> {
        Self::with_readout(settings, ArticulationModel::builtin().clone())
    }

    /// An engine with the given settings and a readout of one's own (`emoface fit-acoustic`).
    pub fn with_readout(
        settings: AcousticSettings,
        readout: ArticulationModel,
    ) -> Result<Self, EngineError> {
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
            readout,
        })
    }

    /// The engine's settings.
    pub fn settings(&self) -> &AcousticSettings {
        &self.settings
    }

    /// The readout it reads jaw opening and lip rounding with.
    pub fn readout(&self) -> &ArticulationModel {
        &self.readout
    }
}

/// The cues of every frame of a clip, as the engine's stream computes them: what a readout is fitted
/// on ([`readout::InputLayout::clip_inputs`]).
pub fn clip_cues(speech: &Speech) -> Vec<Cues> {
    let mut analyser = Analyser::new();
    let mut tracker = Tracker::default();
    (0..speech.frame_count())
        .map(|k| tracker.update(&analyser.analyse(speech.samples(), frame_centre(k))))
        .collect()
}

/// Frames either side of a frame in which speech must be heard for a silent frame to be a stop's
/// closure rather than a pause: 100 ms, the longest closure of a plosive.
pub const CLOSURE_FRAMES: i64 = 6;

/// How surely speech is heard both within [`CLOSURE_FRAMES`] before frame `t` and within as many after.
fn speech_around<'a>(t: i64, cue: &impl Fn(i64) -> &'a Cues) -> f32 {
    let loudest = |range: std::ops::RangeInclusive<i64>| {
        range.map(|j| cue(j).activity).fold(0.0f32, f32::max)
    };
    loudest(t - CLOSURE_FRAMES..=t - 1).min(loudest(t + 1..=t + CLOSURE_FRAMES))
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
/// Frame `t` is final once the analysis window of frame `t + lead_frames + L` has been heard, where
/// `L` is what the readout and the closure test read ahead (6 frames, 100 ms): the look-ahead is
/// `lead_frames + L` frames plus half a window (16 ms), and at most one frame more while a frame's
/// samples arrive. The output equals
/// [`AcousticEngine::animate`] on the whole clip, bit for bit, however the audio is cut into chunks.
pub struct AcousticStream<'a> {
    engine: &'a AcousticEngine,
    emotion: EmotionTrack,
    analyser: Analyser,
    tracker: Tracker,
    dynamics: Dynamics,
    /// Cues of frames `cues_from..analysed`.
    cues: VecDeque<Cues>,
    cues_from: usize,
    inputs: Vec<f32>,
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
            cues: VecDeque::new(),
            cues_from: 0,
            inputs: Vec::new(),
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
        let cues = self
            .tracker
            .update(&self.analyser.analyse(&self.buffer, centre));
        self.cues.push_back(cues);
        self.analysed += 1;
        // Later windows start after this one's: drop what no window needs any more.
        let keep_from = (frame_centre(self.analysed) - WINDOW as i64 / 2).max(0) as usize;
        if keep_from > self.offset {
            let drop = (keep_from - self.offset).min(self.buffer.len());
            self.buffer.drain(..drop);
            self.offset += drop;
        }
    }

    /// Frames the output reaches ahead of the frame it emits: the readout's look-ahead, or the
    /// closure test's if longer, after the lead.
    fn reach(&self) -> usize {
        let ahead = self
            .engine
            .readout
            .layout()
            .lookahead()
            .max(CLOSURE_FRAMES as usize);
        self.engine.settings.lead_frames + ahead
    }

    /// Frames before the frame it reads that an output needs: the readout's history, or the
    /// closure test's if longer.
    fn history(&self) -> usize {
        self.engine
            .readout
            .layout()
            .history()
            .max(CLOSURE_FRAMES as usize)
    }

    /// Emit the next frame; its cues and those around it are analysed, and frames past `last` (the
    /// clip's last frame at its end) stand in for the frames after it.
    fn emit(&mut self, last: usize) -> Frame {
        let t = self.emitted;
        let k = (t + self.engine.settings.lead_frames).min(last);
        let (cues, from) = (&self.cues, self.cues_from);
        let cue = |j: i64| &cues[j.clamp(0, last as i64) as usize - from];
        let readout = &self.engine.readout;
        readout.layout().inputs(k as i64, cue, &mut self.inputs);
        let shape = readout.shape(&self.inputs);
        let around = speech_around(k as i64, &cue);
        let articulation = self
            .dynamics
            .step(Articulation::new(shape, cue(k as i64), around));
        let weights = self.emotion.weights_at(t as f64 / f64::from(FPS));
        self.emitted += 1;
        // The next frame reads from its own frame minus the history on: drop what is older.
        let keep_from = (self.emitted + self.engine.settings.lead_frames)
            .min(last)
            .saturating_sub(self.history());
        while self.cues_from < keep_from {
            self.cues.pop_front();
            self.cues_from += 1;
        }
        self.engine
            .face
            .frame(&articulation, &weights, self.engine.settings.mouth_gain)
    }
}

impl EngineStream for AcousticStream<'_> {
    fn push(&mut self, samples: &[f32]) -> Result<Vec<Frame>, EngineError> {
        self.buffer.extend_from_slice(samples);
        self.received += samples.len();
        let reach = self.reach();
        // Frames that exist for certain, and frames whose analysis window has been heard whole.
        let existing = frame_count(self.received);
        let received = self.received as i64;
        let heard = |k: usize| frame_centre(k) + WINDOW as i64 / 2 <= received;
        let mut out = Vec::new();
        loop {
            let k = self.emitted + reach;
            if k >= existing || !heard(k) {
                break;
            }
            while self.analysed <= k {
                self.analyse_next();
            }
            // Everything frame `emitted` reads lies at or before `k`: nothing is clamped at the end.
            out.push(self.emit(k));
        }
        Ok(out)
    }

    fn finish(&mut self) -> Result<Vec<Frame>, EngineError> {
        let frames = frame_count(self.received);
        if frames == 0 {
            return Ok(Vec::new());
        }
        while self.analysed < frames {
            self.analyse_next();
        }
        let mut out = Vec::new();
        while self.emitted < frames {
            // Near the end, the frames the readout reads ahead do not exist: the last one stands in.
            out.push(self.emit(frames - 1));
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
        self.reach() as f64 / f64::from(FPS) + (WINDOW / 2) as f64 / f64::from(SAMPLE_RATE)
    }
}
