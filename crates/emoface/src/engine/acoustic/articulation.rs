//! From acoustic features to articulation: how open, rounded, spread and closed the mouth is, frame by
//! frame. Every tracker here is causal (it sees only the present and past frames), so the same code runs
//! offline and on a live stream and gives the same numbers.

use super::features::FrameFeatures;

/// The mouth's state in one frame, each part from 0 to 1.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Articulation {
    /// Jaw and lip opening: sonorant energy relative to the speaker's level, syllable peaks emphasised,
    /// scaled by F1 (open vowels have a high F1), reduced in fricatives and nasals.
    pub open: f32,
    /// Lip rounding and protrusion (u, o, w): F2 low against the speaker's mean F2.
    pub round: f32,
    /// Lip spreading (i, e): F2 high against the speaker's mean F2.
    pub spread: f32,
    /// Lips together: closures between syllables (p, b, m), nasal murmur, and rest in silence.
    pub close: f32,
    /// Frication (s, sh, f): the teeth come together, the jaw stays nearly shut.
    pub fricative: f32,
    /// Of the frication, how much is post-alveolar (sh: lips funnel forward) rather than alveolar (s).
    pub postalveolar: f32,
    /// Speech is present in this frame.
    pub active: f32,
    /// Pitch and loudness accent (stressed syllables), which lifts the brows.
    pub accent: f32,
}

/// Articulation at rest: mouth closed, lips lightly together.
pub const REST: Articulation = Articulation {
    open: 0.0,
    round: 0.0,
    spread: 0.0,
    close: REST_CLOSE,
    fricative: 0.0,
    postalveolar: 0.0,
    active: 0.0,
    accent: 0.0,
};

/// Lips lightly together in silence.
const REST_CLOSE: f32 = 0.3;

/// Hermite smoothstep of `x` clamped to 0..1.
fn smoothstep(x: f32) -> f32 {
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
    /// Speech level (sonorant band, dB): fast attack, slow release; None until speech is heard.
    level_db: Option<f32>,
    /// Slow average of the relative sonorant level, for syllable contrast.
    sonorant_slow: f32,
    /// Average F1 and F2 of voiced speech in Hz.
    f1_ref: f32,
    f2_ref: f32,
    /// Average pitch of voiced speech, semitones re 100 Hz.
    f0_ref: f32,
    /// Recent speech activity (decays over ~150 ms), so that pauses inside speech read as closures.
    context: f32,
}

impl Default for Tracker {
    fn default() -> Self {
        Self {
            floor_db: -70.0,
            level_db: None,
            sonorant_slow: -12.0,
            f1_ref: 500.0,
            f2_ref: 1500.0,
            f0_ref: 6.0,
            context: 0.0,
        }
    }
}

/// Speech must stand this far above the noise floor.
const ACTIVE_ABOVE_FLOOR_DB: f32 = 9.0;
/// Absolute floor below which nothing is speech (dBFS).
const ACTIVE_MIN_DB: f32 = -62.0;
/// ... and no more than this far below the speaker's level.
const ACTIVE_BELOW_LEVEL_DB: f32 = 40.0;
/// Relative sonorant level (dB below the speaker's level) at which the jaw is shut; it is fully open at
/// the speaker's level.
const OPEN_SHUT_DB: f32 = -30.0;
/// The speaker's level assumed before the first voiced frame (dBFS, sonorant band).
const DEFAULT_LEVEL_DB: f32 = -20.0;

impl Tracker {
    /// The articulation of one frame; updates the running statistics.
    pub fn update(&mut self, f: &FrameFeatures) -> Articulation {
        // Noise floor: instant fall, slow rise.
        self.floor_db = if f.level_db < self.floor_db {
            f.level_db
        } else {
            self.floor_db + 0.05
        };
        let level = self.level_db.unwrap_or(DEFAULT_LEVEL_DB);
        let threshold = (self.floor_db + ACTIVE_ABOVE_FLOOR_DB)
            .max(ACTIVE_MIN_DB)
            .max(level - ACTIVE_BELOW_LEVEL_DB);
        let active = smoothstep((f.level_db - threshold) / 8.0);
        self.context += (active - self.context) * if active > self.context { 0.5 } else { 0.1 };
        if active < 0.05 {
            return Articulation {
                close: REST_CLOSE + (1.0 - REST_CLOSE) * self.context,
                active,
                ..REST
            };
        }

        // Speaker level: voiced sonorant frames only (a hiss says nothing of how loud the vowels are);
        // follows loud frames quickly, decays slowly.
        let voiced = smoothstep((f.voicing - 0.45) / 0.3) * active;
        if voiced > 0.5 {
            self.level_db = Some(match self.level_db {
                None => f.sonorant_db,
                Some(l) if f.sonorant_db > l => l + 0.3 * (f.sonorant_db - l),
                Some(l) => l + 0.004 * (f.sonorant_db - l),
            });
        }
        let level = self.level_db.unwrap_or(DEFAULT_LEVEL_DB);

        let sonorant = f.sonorant_db - level;
        self.sonorant_slow += 0.12 * (sonorant - self.sonorant_slow);
        let syllable = sonorant - self.sonorant_slow;
        // Syllable nuclei stand out from the transitions around them; the curve keeps loud vowels apart
        // instead of saturating them all.
        let x = ((sonorant - OPEN_SHUT_DB) / -OPEN_SHUT_DB + 0.02 * syllable).clamp(0.0, 1.0);
        let mut open = 0.65 * x * x.sqrt();

        let (low, son, mid, high) = (
            db_to_power(f.low_db),
            db_to_power(f.sonorant_db),
            db_to_power(f.mid_db),
            db_to_power(f.high_db),
        );
        let fricative =
            smoothstep(((mid + high) / (low + son + mid + high + 1e-12) - 0.45) / 0.35) * active;
        let postalveolar = smoothstep((0.55 - high / (mid + high + 1e-12)) / 0.3);
        // Nasal murmur: strong below 400 Hz, little in the formant band, and voiced.
        let nasal = smoothstep((10.0 * (low / (son + 1e-12)).log10() - 14.0) / 10.0) * f.voicing;

        let mut round = 0.0;
        let mut spread = 0.0;
        if voiced > 0.0 && f.f1_hz > 0.0 && f.f2_hz > 0.0 {
            // The references adapt over seconds, to the speaker rather than to the current vowel.
            self.f1_ref += 0.005 * voiced * (f.f1_hz - self.f1_ref);
            self.f2_ref += 0.005 * voiced * (f.f2_hz - self.f2_ref);
            let f1 = f.f1_hz / self.f1_ref;
            let f2 = f.f2_hz / self.f2_ref;
            open *= (1.0 + 0.9 * (f1 - 1.0)).clamp(0.6, 1.3);
            // Rounded vowels (o, u) have a low F2 without the high F1 of an open back /a/.
            round = smoothstep((0.8 - f2) / 0.2) * smoothstep((1.3 - f1) / 0.3) * voiced;
            spread = smoothstep((f2 - 1.1) / 0.35) * voiced;
        }
        open = (open * (1.0 - 0.85 * fricative) * (1.0 - 0.5 * nasal)).clamp(0.0, 1.0);

        let mut accent = smoothstep((syllable - 2.0) / 8.0) * 0.5;
        if voiced > 0.0 && f.f0_hz > 0.0 {
            let st = 12.0 * (f.f0_hz / 100.0).log2();
            self.f0_ref += 0.01 * voiced * (st - self.f0_ref);
            accent += smoothstep((st - self.f0_ref - 1.5) / 5.0) * voiced * 0.7;
        }

        // Lips meet where the mouth nearly shuts inside speech, unless air is being forced through them.
        let shut = 1.0 - smoothstep(open / 0.3);
        let close = ((shut * (0.4 + 0.6 * self.context) + 0.6 * nasal) * (1.0 - 0.85 * fricative))
            .clamp(0.0, 1.0);

        Articulation {
            open,
            round,
            spread,
            close,
            fricative,
            postalveolar: postalveolar * fricative,
            active,
            accent: accent.clamp(0.0, 1.0),
        }
    }
}

/// Articulator inertia: each part moves toward its target at a rate per frame, faster when it grows
/// (muscles open the mouth quickly) than when it shrinks.
///
/// Jaw opening also gets its syllable-rate movement boosted against a short running average: the
/// paper's Savitzky-Golay smoothing (15 frames) that follows would otherwise flatten fast unstressed
/// syllables into their neighbours.
#[derive(Clone, Debug, Default)]
pub struct Dynamics {
    state: Option<Articulation>,
    open_average: f32,
}

/// Boost of jaw movement against its running average.
const SYLLABLE_BOOST: f32 = 0.8;
/// Rate of that running average per frame (about 80 ms).
const SYLLABLE_AVERAGE_RATE: f32 = 0.2;

impl Dynamics {
    /// The next smoothed articulation.
    pub fn step(&mut self, target: Articulation) -> Articulation {
        let Some(prev) = self.state else {
            self.state = Some(target);
            self.open_average = target.open;
            return target;
        };
        let follow =
            |y: f32, x: f32, up: f32, down: f32| y + (x - y) * if x > y { up } else { down };
        let next = Articulation {
            open: follow(prev.open, target.open, 0.8, 0.6),
            round: follow(prev.round, target.round, 0.35, 0.3),
            spread: follow(prev.spread, target.spread, 0.35, 0.3),
            close: follow(prev.close, target.close, 0.7, 0.6),
            fricative: follow(prev.fricative, target.fricative, 0.5, 0.4),
            postalveolar: follow(prev.postalveolar, target.postalveolar, 0.5, 0.4),
            active: follow(prev.active, target.active, 0.5, 0.3),
            accent: follow(prev.accent, target.accent, 0.3, 0.1),
        };
        self.state = Some(next);
        self.open_average += SYLLABLE_AVERAGE_RATE * (next.open - self.open_average);
        let boosted = (next.open + SYLLABLE_BOOST * (next.open - self.open_average)).max(0.0);
        // A soft ceiling: loud onsets approach a fully open jaw without flat plateaus.
        let open = boosted / (1.0 + boosted.powi(4)).powf(0.25);
        Articulation { open, ..next }
    }
}
