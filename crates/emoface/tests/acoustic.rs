//! The weights-free engine on synthesised speech: what a mouth must do on any speech (closures between
//! syllables, a shut jaw on a sibilant and in silence, rounded and spread vowels), emotions that change
//! the whole face but leave the mouth free to articulate, and every value inside the face board's
//! ranges.

use std::path::{Path, PathBuf};

use emoface::audio::{self, Speech};
use emoface::engine::{AcousticEngine, Engine};
use emoface::{Animation, Emotion, EmotionLevel, EmotionTrack, Rig};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn animate(speech: &Speech, emotion: Emotion) -> Animation {
    AcousticEngine::default()
        .animate(speech, &EmotionTrack::from(emotion))
        .unwrap()
}

fn animate_file(name: &str) -> Animation {
    animate(&audio::load(&fixture(name)).unwrap(), Emotion::Neutral)
}

fn curve(anim: &Animation, name: &str) -> Vec<f32> {
    anim.channel(Rig::metahuman().column(name))
}

fn both(anim: &Animation, part: &str) -> Vec<f32> {
    let l = curve(anim, &format!("CTRL_L_{part}-translateY"));
    let r = curve(anim, &format!("CTRL_R_{part}-translateY"));
    l.iter().zip(&r).map(|(a, b)| 0.5 * (a + b)).collect()
}

fn mean(x: &[f32]) -> f32 {
    x.iter().sum::<f32>() / x.len() as f32
}

/// Peaks that rise at least `prominence` above the lowest point on both sides before a higher peak.
fn prominent_peaks(x: &[f32], prominence: f32) -> Vec<usize> {
    let mut peaks = Vec::new();
    for i in 1..x.len() - 1 {
        if !(x[i] > x[i - 1] && x[i] >= x[i + 1]) {
            continue;
        }
        let side_min = |range: &mut dyn Iterator<Item = usize>| {
            let mut lo = x[i];
            for j in range {
                if x[j] > x[i] {
                    break;
                }
                lo = lo.min(x[j]);
            }
            lo
        };
        let left = side_min(&mut (0..i).rev());
        let right = side_min(&mut (i + 1..x.len()));
        if x[i] - left.max(right) >= prominence {
            peaks.push(i);
        }
    }
    peaks
}

/// RMS of the 16 kHz samples in each 60 fps frame: the loudness envelope.
fn loudness(speech: &Speech) -> Vec<f32> {
    let s = speech.samples();
    (0..speech.frame_count())
        .map(|t| {
            let (a, b) = (t * 800 / 3, ((t + 1) * 800 / 3).min(s.len()));
            (s[a..b].iter().map(|v| v * v).sum::<f32>() / (b - a) as f32).sqrt()
        })
        .collect()
}

#[test]
fn output_has_one_frame_per_sixtieth_of_a_second() {
    let speech = Speech::from_samples_16k(vec![0.0; 16_000 * 2 + 500]).unwrap();
    let anim = animate(&speech, Emotion::Happy);
    assert_eq!(anim.len(), 121);
    assert_eq!(anim.fps(), 60);
}

// The clips below are synthetic (espeak-ng). They check physical properties a mouth must have on any
// speech, not how well the engine follows real speakers: that is measured on real performances (the
// dev-set excerpt's tests in emoface-train, and `emoface eval`).

#[test]
fn lips_meet_between_pa_syllables_and_part_on_each_vowel() {
    let anim = animate_file("phonetic/papapa.wav");
    let jaw = curve(&anim, "CTRL_C_jaw-translateY");
    let together = both(&anim, "mouth_lipsTogetherD");
    let peaks = prominent_peaks(&jaw, 0.15);
    assert_eq!(peaks.len(), 5, "five openings: {jaw:?}");
    for pair in peaks.windows(2) {
        // Between two vowels the /p/ closes the lips: they meet more than at either vowel.
        let (a, b) = (pair[0], pair[1]);
        let closure = (a..=b).map(|i| together[i]).fold(0.0, f32::max);
        let at_vowels = together[a].max(together[b]);
        assert!(
            closure > 0.35 && closure > 2.0 * at_vowels,
            "lips together {closure} between frames {a} and {b}, {at_vowels} at the vowels"
        );
    }
    let max = jaw.iter().cloned().fold(0.0, f32::max);
    assert!(
        max > 0.2 && max <= 0.5,
        "the jaw opens into an artist's range (up to about 0.45): {max}"
    );
}

#[test]
fn silence_keeps_the_mouth_shut() {
    let speech = audio::load(&fixture("phonetic/papapa.wav")).unwrap();
    let anim = animate(&speech, Emotion::Neutral);
    let jaw = curve(&anim, "CTRL_C_jaw-translateY");
    // The clip has 0.3 s of padding either side: the first and last 12 frames are silent.
    assert!(jaw[..12].iter().all(|&v| v < 0.01), "{:?}", &jaw[..12]);
    assert!(
        jaw[jaw.len() - 12..].iter().all(|&v| v < 0.01),
        "{:?}",
        &jaw[jaw.len() - 12..]
    );
    let silent = Speech::from_samples_16k(vec![0.0; 16_000]).unwrap();
    let anim = animate(&silent, Emotion::Neutral);
    assert!(
        curve(&anim, "CTRL_C_jaw-translateY")
            .iter()
            .all(|&v| v == 0.0)
    );
}

#[test]
fn a_loud_sibilant_keeps_the_jaw_nearly_shut_while_a_vowel_opens_it() {
    let vowel = audio::load(&fixture("phonetic/aa.wav")).unwrap();
    let sibilant = audio::load(&fixture("phonetic/ss.wav")).unwrap();
    let loud = |s: &Speech| loudness(s).iter().cloned().fold(0.0, f32::max);
    // Loudness alone would open the jaw for both: the sibilant is not much quieter than the vowel.
    assert!(
        loud(&sibilant) > 0.25 * loud(&vowel),
        "{} vs {}",
        loud(&sibilant),
        loud(&vowel)
    );
    let jaw_of = |s: &Speech| {
        let jaw = curve(&animate(s, Emotion::Neutral), "CTRL_C_jaw-translateY");
        let env = loudness(s);
        let peak = env.iter().cloned().fold(0.0, f32::max);
        let voiced: Vec<f32> = jaw
            .iter()
            .zip(&env)
            .filter(|(_, e)| **e > 0.3 * peak)
            .map(|(j, _)| *j)
            .collect();
        mean(&voiced)
    };
    let (a, s) = (jaw_of(&vowel), jaw_of(&sibilant));
    assert!(a > 0.2, "open vowel opens the jaw: {a}");
    assert!(
        s < 0.5 * a,
        "the teeth come together for a sibilant: jaw {s} vs vowel {a}"
    );
}

#[test]
fn rounded_vowels_purse_the_lips_and_spread_vowels_stretch_them() {
    let middle = |anim: &Animation, part: &str| {
        let c = both(anim, part);
        let n = c.len();
        mean(&c[n / 3..2 * n / 3])
    };
    let uu = animate_file("phonetic/uu.wav");
    let ii = animate_file("phonetic/ii.wav");
    let aa = animate_file("phonetic/aa.wav");
    let purse = |a: &Animation| middle(a, "mouth_purseU");
    assert!(
        purse(&uu) > 1.5 * purse(&ii).max(purse(&aa)),
        "u purses more than i and a: {} vs {} and {}",
        purse(&uu),
        purse(&ii),
        purse(&aa)
    );
    assert!(middle(&ii, "mouth_stretch") > 2.0 * middle(&uu, "mouth_stretch").max(0.01));
    let jaw = |a: &Animation| {
        let c = curve(a, "CTRL_C_jaw-translateY");
        let n = c.len();
        mean(&c[n / 3..2 * n / 3])
    };
    assert!(
        jaw(&aa) > 1.3 * jaw(&ii),
        "a is more open than i: {} vs {}",
        jaw(&aa),
        jaw(&ii)
    );
}

#[test]
fn emotions_change_the_upper_face() {
    let speech = audio::load(&fixture("phonetic/papapa.wav")).unwrap();
    let upper = |e: Emotion| {
        let anim = animate(&speech, e);
        let rig = Rig::metahuman();
        let cols: Vec<usize> = rig.region_indices(emoface::Region::Eye);
        let n = anim.len() as f32;
        cols.iter()
            .map(|&c| anim.channel(c).iter().sum::<f32>() / n)
            .collect::<Vec<f32>>()
    };
    let faces: Vec<Vec<f32>> = Emotion::ALL.iter().map(|&e| upper(e)).collect();
    for i in 0..faces.len() {
        for j in i + 1..faces.len() {
            let dist: f32 = faces[i]
                .iter()
                .zip(&faces[j])
                .map(|(a, b)| (a - b).abs())
                .sum();
            assert!(
                dist > 0.2,
                "{} and {} look alike above the mouth ({dist})",
                Emotion::ALL[i],
                Emotion::ALL[j]
            );
        }
    }
    let brow = |e: Emotion| mean(&both(&animate(&speech, e), "brow_down"));
    assert!(brow(Emotion::Angry) > brow(Emotion::Neutral) + 0.3);
    let corner = |e: Emotion| mean(&both(&animate(&speech, e), "mouth_cornerPull"));
    assert!(corner(Emotion::Happy) > corner(Emotion::Sad) + 0.2);
}

#[test]
fn an_angry_face_still_articulates_and_presses_its_lips_only_between_vowels() {
    let speech = audio::load(&fixture("speech/speech_16k.wav")).unwrap();
    let neutral = animate(&speech, Emotion::Neutral);
    let angry = animate(&speech, Emotion::Angry);
    let jaw_n = curve(&neutral, "CTRL_C_jaw-translateY");
    let jaw_a = curve(&angry, "CTRL_C_jaw-translateY");
    // The same articulation, only wider (angry speech's gain): the jaw curves are proportional.
    let ratios: Vec<f32> = jaw_n
        .iter()
        .zip(&jaw_a)
        .filter(|(n, _)| **n > 0.05)
        .map(|(n, a)| a / n)
        .collect();
    let (lo, hi) = ratios
        .iter()
        .fold((f32::MAX, f32::MIN), |(lo, hi), r| (lo.min(*r), hi.max(*r)));
    assert!(
        lo > 1.0 && hi - lo < 0.02,
        "angry jaw / neutral jaw {lo}..{hi}"
    );
    // The expression's pressed, tightened lips give way on open vowels and hold in the gaps.
    let press = both(&angry, "mouth_pressD");
    let (open, shut): (Vec<_>, Vec<_>) = jaw_a.iter().zip(&press).partition(|(j, _)| **j > 0.2);
    let mean_of = |v: &[(&f32, &f32)]| v.iter().map(|(_, p)| **p).sum::<f32>() / v.len() as f32;
    assert!(!open.is_empty() && !shut.is_empty());
    assert!(
        mean_of(&open) < 0.3 * mean_of(&shut),
        "press {} on open vowels, {} elsewhere",
        mean_of(&open),
        mean_of(&shut)
    );
    // The expression adds little to the lips' closing: lips together on average (closures and the
    // light rest contact of neutral speech included) at most 0.02 above neutral speech's. An artist's
    // angry take averages about 0.07; the angry expression before issue 17 held 0.33.
    let together = |anim: &Animation| mean(&both(anim, "mouth_lipsTogetherD"));
    assert!(
        together(&angry) < together(&neutral) + 0.02 && together(&angry) < 0.15,
        "lips together {} on average when angry, {} when neutral",
        together(&angry),
        together(&neutral)
    );
}

#[test]
fn intensity_scales_the_expression() {
    let speech = Speech::from_samples_16k(vec![0.0; 16_000]).unwrap();
    let brow_at = |i: f32| {
        let track = EmotionTrack::constant(EmotionLevel {
            emotion: Emotion::Angry,
            intensity: i,
        });
        let anim = AcousticEngine::default().animate(&speech, &track).unwrap();
        mean(&both(&anim, "brow_down"))
    };
    let (zero, half, full) = (brow_at(0.0), brow_at(0.5), brow_at(1.0));
    assert_eq!(zero, 0.0);
    assert!((half - 0.5 * full).abs() < 1e-6, "{half} vs {full}");
}

#[test]
fn a_timeline_moves_the_face_smoothly_from_one_emotion_to_the_next() {
    let speech = Speech::from_samples_16k(vec![0.0; 16_000 * 3]).unwrap();
    let track = EmotionTrack::parse_timeline("0:neutral,1:happy,2:sad:0.5").unwrap();
    let anim = AcousticEngine::default().animate(&speech, &track).unwrap();
    let corner = both(&anim, "mouth_cornerPull");
    assert_eq!(corner[30], 0.0);
    assert!(corner[100] > 0.3, "{}", corner[100]);
    assert!(corner[170] < 0.05, "{}", corner[170]);
    let largest_step = corner
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f32::max);
    assert!(largest_step < 0.05, "no jumps: {largest_step}");
}

#[test]
fn values_stay_inside_the_face_board_ranges() {
    let speech = audio::load(&fixture("phonetic/papapa.wav")).unwrap();
    let rig = Rig::metahuman();
    for e in Emotion::ALL {
        let anim = AcousticEngine::default()
            .animate(&speech, &EmotionTrack::from(e))
            .unwrap();
        for frame in anim.frames() {
            for (v, c) in frame.iter().zip(rig.controls()) {
                assert!(
                    v.is_finite() && *v >= c.min && *v <= c.max,
                    "{e}: {} = {v}",
                    c.name
                );
            }
        }
    }
}
