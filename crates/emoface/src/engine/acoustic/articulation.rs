//! From acoustic features to articulation: causal trackers turn each frame's features into
//! speaker-normalised [`Cues`]; the learned [`readout`](super::readout) reads jaw opening and lip rounding
//! from a window of them, and [`Articulation::new`] adds closure, spreading, frication and accent.
//!
//! Every tracker here is causal (it sees only the present and past frames), so the same code runs
//! offline and on a live stream and gives the same numbers.

use super::features::FrameFeatures;
use super::readout::Shape;

/// What one frame tells, relative to the speaker and the room. The speech level, voicing and F1 are
/// the learned readout's inputs; activity is too, averaged over spans; the rest drive the parts of
/// the mouth the readout does not.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Cues {
    /// Speech-band (300-4000 Hz) level against the speaker's level, dB, floored at -50.
    pub speech_rel: f32,
    /// Speech is present, 0 to 1: the speech level within about 30 dB of the speaker's.
    pub activity: f32,
    /// Lip spreading (i, e): F2 high against the speaker's mean F2, in voiced frames.
    pub spread: f32,
    /// Frication (s, sh, f): energy above 2.5 kHz dominates.
    pub fricative: f32,
    /// Of the frication, how much is post-alveolar (sh) rather than alveolar (s).
    pub postalveolar: f32,
    /// Nasal murmur (m, n): strong below 400 Hz, little in the formant band, voiced.
    pub nasal: f32,
    /// Pitch and loudness accent (stressed syllables).
    pub accent: f32,
    /// How surely the frame is voiced speech, 0 to 1.
    pub voiced: f32,
    /// F1 against the speaker's mean F1, as a natural log, times `voiced` (0 where no formant was
    /// found): high for open vowels, low for close ones.
    pub f1_rel: f32,
}

/// The mouth's state in one frame, each part from 0 to 1.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Articulation {
    /// Jaw and lip opening.
    pub open: f32,
    /// Lip rounding and protrusion (u, o, w).
    pub round: f32,
    /// Lip spreading (i, e).
    pub spread: f32,
    /// Lips together: closures inside speech (p, b, m), nasal murmur, lightly at rest.
    pub close: f32,
    /// Frication: the teeth come together, the jaw stays nearly shut.
    pub fricative: f32,
    /// Of the frication, how much is post-alveolar (sh: lips funnel forward).
    pub postalveolar: f32,
    /// Speech is present in this frame.
    pub active: f32,
    /// Pitch and loudness accent, which lifts the brows.
    pub accent: f32,
}

/// Lips lightly together at rest: an artist's neutral mouth has them just touching.
const REST_CLOSE: f32 = 0.15;

/// How much frication closes the jaw the model opened: a loud /s/ is as loud as a vowel, but the teeth
/// come together for it. Half, because more lowered jaw r on the real performances (0.836 -> 0.832).
const FRICATIVE_SHUT: f32 = 0.5;
/// How much a spread vowel (high F2: i, e) takes from the readout's rounding, which reads no F2
/// (F2 followed the rounding of a set left out of the fit worse than F1 and the level do). At 0.65 a
/// sustained /i/ purses the lips about half as much as an /u/; held out (each set fitted without
/// it), rounding r was 0.322 and 0.332, against 0.325 and 0.328 at a half and 0.318 and 0.334 at
/// 0.8. Mandarin's /y/ is rounded and spread at once, so spreading never unrounds wholly.
const SPREAD_UNROUNDS: f32 = 0.65;

impl Articulation {
    /// The articulation of a frame from the model's shape, the frame's cues, and `around`: how surely
    /// speech both precedes and follows the frame within 100 ms (a gap there is a stop's closure).
    pub fn new(shape: Shape, cues: &Cues, around: f32) -> Self {
        let active = cues.activity;
        let open = shape.open * (1.0 - FRICATIVE_SHUT * cues.fricative);
        // Lips meet in a silent gap inside speech (a stop's closure: the jaw of fluent speech hardly
        // rises for a /p/, the lips do the closing), where the jaw nearly shuts while speaking, and on
        // a nasal murmur, unless air is being forced through them; at rest they only touch.
        let gap = around * (1.0 - active);
        let shut = 1.0 - smoothstep(open / 0.25);
        let closure = (gap.max(shut * active) + 0.6 * cues.nasal) * (1.0 - 0.85 * cues.fricative);
        let close = (REST_CLOSE * (1.0 - active.max(around)) + closure).clamp(0.0, 1.0);
        Articulation {
            open,
            round: (shape.round * (1.0 - SPREAD_UNROUNDS * cues.spread)).clamp(0.0, 1.0),
            spread: cues.spread * (1.0 - shape.round),
            close,
            fricative: cues.fricative,
            postalveolar: cues.postalveolar * cues.fricative,
            active,
            accent: cues.accent,
        }
    }
}

/// Hermite smoothstep of `x` clamped to 0..1.
pub(super) fn smoothstep(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

fn db_to_power(db: f32) -> f32 {
    10f32.powf(db / 10.0)
}

/// Running statistics of the speaker and the room, updated frame by frame.
#[derive(Clone, Debug)]
pub struct Tracker {
    /// Noise floor in dB: follows minima at once, rises slowly (3 dB/s).
    floor_db: f32,
    /// Speaker's speech-band level in dB: fast attack, slow release (about 4 s), from frames clearly
    /// above the noise floor only, so that a long noisy pause does not pull it down to the noise.
    level_db: Option<f32>,
    /// Slow average of the relative speech level, for syllable contrast.
    speech_slow: f32,
    /// Average F1 and F2 of voiced speech in Hz.
    f1_ref: f32,
    f2_ref: f32,
    /// Average pitch of voiced speech, semitones re 100 Hz.
    f0_ref: f32,
}

impl Default for Tracker {
    fn default() -> Self {
        Self {
            floor_db: -70.0,
            level_db: None,
            speech_slow: -12.0,
            f1_ref: 500.0,
            f2_ref: 1500.0,
            f0_ref: 6.0,
        }
    }
}

/// The speaker's level assumed before the first frame of speech (dBFS, speech band).
const DEFAULT_LEVEL_DB: f32 = -20.0;
/// Nothing below this is speech (dBFS).
const LEVEL_MIN_DB: f32 = -60.0;
/// A frame updates the speaker's level when it stands this far above the noise floor.
const LEVEL_ABOVE_FLOOR_DB: f32 = 12.0;
/// Relative speech level at which activity is one half, and its width (dB for a factor e).
const ACTIVE_REL_DB: f32 = -30.0;
const ACTIVE_WIDTH_DB: f32 = 1.5;
/// Floor of the relative speech level: quieter than this is silence, however quiet.
const SPEECH_REL_FLOOR_DB: f32 = -50.0;

impl Tracker {
    /// The cues of one frame; updates the running statistics.
    pub fn update(&mut self, f: &FrameFeatures) -> Cues {
        self.floor_db = if f.speech_db < self.floor_db {
            f.speech_db
        } else {
            self.floor_db + 0.05
        };
        if f.speech_db > LEVEL_MIN_DB.max(self.floor_db + LEVEL_ABOVE_FLOOR_DB) {
            self.level_db = Some(match self.level_db {
                None => f.speech_db,
                Some(l) if f.speech_db > l => l + 0.3 * (f.speech_db - l),
                Some(l) => l + 0.004 * (f.speech_db - l),
            });
        }
        let level = self.level_db.unwrap_or(DEFAULT_LEVEL_DB);
        let speech_rel = (f.speech_db - level).max(SPEECH_REL_FLOOR_DB);
        let activity = 1.0 / (1.0 + (-(speech_rel - ACTIVE_REL_DB) / ACTIVE_WIDTH_DB).exp());

        let (low, son, mid, high) = (
            db_to_power(f.low_db),
            db_to_power(f.sonorant_db),
            db_to_power(f.mid_db),
            db_to_power(f.high_db),
        );
        let fricative =
            smoothstep(((mid + high) / (low + son + mid + high + 1e-12) - 0.45) / 0.35) * activity;
        let postalveolar = smoothstep((0.55 - high / (mid + high + 1e-12)) / 0.3);
        let nasal =
            smoothstep((10.0 * (low / (son + 1e-12)).log10() - 14.0) / 10.0) * f.voicing * activity;

        let voiced = smoothstep((f.voicing - 0.45) / 0.3) * activity;
        let (mut spread, mut f1_rel) = (0.0, 0.0);
        if voiced > 0.0 && f.f1_hz > 0.0 && f.f2_hz > 0.0 {
            // The references adapt over seconds, to the speaker rather than to the current vowel.
            self.f1_ref += 0.005 * voiced * (f.f1_hz - self.f1_ref);
            self.f2_ref += 0.005 * voiced * (f.f2_hz - self.f2_ref);
            let (f1, f2) = (f.f1_hz / self.f1_ref, f.f2_hz / self.f2_ref);
            spread = smoothstep((f2 - 1.1) / 0.35) * voiced;
            f1_rel = f1.ln() * voiced;
        }

        self.speech_slow += 0.12 * (speech_rel - self.speech_slow);
        let syllable = speech_rel - self.speech_slow;
        let mut accent = smoothstep((syllable - 2.0) / 8.0) * 0.5 * activity;
        if voiced > 0.0 && f.f0_hz > 0.0 {
            let st = 12.0 * (f.f0_hz / 100.0).log2();
            self.f0_ref += 0.01 * voiced * (st - self.f0_ref);
            accent += smoothstep((st - self.f0_ref - 1.5) / 5.0) * voiced * 0.7;
        }

        Cues {
            speech_rel,
            activity,
            spread,
            fricative,
            postalveolar,
            nasal,
            accent: accent.clamp(0.0, 1.0),
            voiced,
            f1_rel,
        }
    }
}

/// Inertia of the parts the model does not smooth itself: each moves toward its target at a rate per
/// frame, faster when it grows than when it shrinks. Jaw opening and rounding come smooth from the
/// model, which sees a window of frames.
#[derive(Clone, Debug, Default)]
pub struct Dynamics {
    state: Option<Articulation>,
}

impl Dynamics {
    /// The next smoothed articulation.
    pub fn step(&mut self, target: Articulation) -> Articulation {
        let Some(prev) = self.state else {
            self.state = Some(target);
            return target;
        };
        let follow =
            |y: f32, x: f32, up: f32, down: f32| y + (x - y) * if x > y { up } else { down };
        let next = Articulation {
            open: target.open,
            round: target.round,
            spread: follow(prev.spread, target.spread, 0.35, 0.3),
            close: follow(prev.close, target.close, 0.7, 0.6),
            fricative: follow(prev.fricative, target.fricative, 0.5, 0.4),
            postalveolar: follow(prev.postalveolar, target.postalveolar, 0.5, 0.4),
            active: follow(prev.active, target.active, 0.5, 0.3),
            accent: follow(prev.accent, target.accent, 0.3, 0.1),
        };
        self.state = Some(next);
        next
    }
}
