//! The windowed long-audio path, the default above 60 s, on the tiny fixture model and the committed
//! sentence tiled to 75 s (as the README measures it): `Auto` switches to the default windows past
//! 60 s and not before, every frame comes out, the distance from the exact path stays within the
//! README's figure, and each frame is a blend of the windows' own outputs whose weights sum to 1.

mod common;
use common::fixture;

use std::path::Path;

use emoface::emotion::EmotionWeights;
use emoface::{Emotion, EmotionTrack, Frame};
use emoface_neural::engine::{AUTO_EXACT_MAX_S, DEFAULT_OVERLAP_S, DEFAULT_WINDOW_S, plan_windows};
use emoface_neural::{EmoFace, LongAudio, NeuralEngine};

/// The README ("Long audio"): tiny fixture model, 75 s, 5 windows of 20 s / 2 s, max 0.0020 and
/// mean 0.00037; the bounds are the largest values that round to those figures.
const README_SECONDS: f64 = 75.0;
const README_MAX: f32 = 0.00205;
const README_MEAN: f64 = 0.000375;

fn model() -> EmoFace {
    EmoFace::load(&fixture("tiny_a.pth")).unwrap()
}

/// The committed sentence at 16 kHz, tiled to `n` samples and normalised, with happy weights.
fn tiled(n: usize) -> (Vec<f32>, Vec<EmotionWeights>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface/tests/fixtures/speech/speech_16k.wav");
    let clip = emoface::audio::load(&path).unwrap();
    let samples: Vec<f32> = clip.samples().iter().copied().cycle().take(n).collect();
    let t = emoface::audio::frame_count(n);
    let weights = EmotionTrack::from(Emotion::Happy).frame_weights(t, 60);
    (emoface::audio::normalise(&samples), weights)
}

fn run(long: LongAudio, x: &[f32], w: &[EmotionWeights]) -> Vec<Frame> {
    NeuralEngine::new(model(), long)
        .unwrap()
        .run(x, w, &mut |_, _| {})
        .unwrap()
}

fn defaults() -> LongAudio {
    LongAudio::Windowed {
        window_s: DEFAULT_WINDOW_S,
        overlap_s: DEFAULT_OVERLAP_S,
    }
}

#[test]
fn auto_runs_exactly_up_to_60_s_and_in_default_windows_past_it() {
    let limit = (AUTO_EXACT_MAX_S * 16_000.0) as usize;
    // At the limit Auto is not the default windows (LongAudio has no third way: it ran exactly; the
    // other test shows the windows differ from the exact path); a sample more and it is them.
    let (x, w) = tiled(limit);
    assert_ne!(run(LongAudio::Auto, &x, &w), run(defaults(), &x, &w));
    let (x, w) = tiled(limit + 1);
    let auto = run(LongAudio::Auto, &x, &w);
    assert_eq!(auto.len(), emoface::audio::frame_count(limit + 1));
    assert_eq!(auto, run(defaults(), &x, &w));
}

#[test]
fn windowed_75_s_is_within_the_readmes_distance_and_blends_the_windows_to_one() {
    let n = (README_SECONDS * 16_000.0) as usize;
    let (x, w) = tiled(n);
    let t = emoface::audio::frame_count(n);
    let windowed = run(LongAudio::Auto, &x, &w);
    let exact = run(LongAudio::Exact, &x, &w);
    assert_eq!((windowed.len(), exact.len()), (t, t));
    assert_eq!(t, 4500);

    let (mut max, mut sum) = (0f32, 0f64);
    for (a, b) in exact.iter().zip(&windowed) {
        for (p, q) in a.iter().zip(b) {
            max = max.max((p - q).abs());
            sum += f64::from((p - q).abs());
        }
    }
    let mean = sum / (t * emoface::CONTROL_COUNT) as f64;
    eprintln!("75 s: windowed against exact, max {max:.5}, mean {mean:.6}");
    assert!(max > 0.0, "the windows changed nothing: not windowed");
    assert!(
        max <= README_MAX && mean <= README_MEAN,
        "max {max} (README {README_MAX}), mean {mean} (README {README_MEAN})"
    );

    // Each window's own output, decoded here from the clip's features, and per frame the blend
    // weights that give the engine's output: least squares over the 174 controls.
    let model = model();
    let windows = plan_windows(t, 1200, 120);
    assert_eq!(windows.len(), 5);
    let features = model.features(&x, t).unwrap();
    let outputs: Vec<Vec<f32>> = windows
        .iter()
        .map(|&(s, e)| {
            let y = model
                .decode(&features.narrow(0, s, e - s).unwrap(), s, &w[s..e])
                .unwrap();
            y.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        })
        .collect();
    let mut worst = 0f64;
    for (f, got) in windowed.iter().enumerate() {
        let covering: Vec<(usize, &[f32])> = windows
            .iter()
            .zip(&outputs)
            .filter(|((s, e), _)| (*s..*e).contains(&f))
            .map(|(&(s, _), y)| {
                let row = (f - s) * emoface::CONTROL_COUNT;
                (s, &y[row..row + emoface::CONTROL_COUNT])
            })
            .collect();
        let weights = blend_weights(&covering.iter().map(|c| c.1).collect::<Vec<_>>(), got);
        let total: f64 = weights.iter().sum();
        worst = worst.max((total - 1.0).abs());
        assert!(
            (total - 1.0).abs() < 1e-5 && weights.iter().all(|&a| a > -1e-3),
            "frame {f}: the windows {:?} blend with weights {weights:?} (sum {total})",
            covering.iter().map(|c| c.0).collect::<Vec<_>>()
        );
    }
    eprintln!("blend weights sum to 1 within {worst:.1e}");
}

/// The weights `a` that make `sum_k a_k y_k` closest to `out` (normal equations, at most 3
/// windows cover a frame).
fn blend_weights(ys: &[&[f32]], out: &[f32]) -> Vec<f64> {
    let k = ys.len();
    assert!((1..=3).contains(&k), "{k} windows cover a frame");
    let mut m = vec![vec![0f64; k + 1]; k];
    for i in 0..k {
        for j in 0..k {
            m[i][j] = ys[i]
                .iter()
                .zip(ys[j])
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum();
        }
        m[i][k] = ys[i]
            .iter()
            .zip(out)
            .map(|(a, b)| f64::from(*a) * f64::from(*b))
            .sum();
    }
    // Gaussian elimination with partial pivoting.
    for c in 0..k {
        let p = (c..k)
            .max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs()))
            .unwrap();
        m.swap(c, p);
        let pivot = m[c].clone();
        for (r, row) in m.iter_mut().enumerate() {
            if r != c {
                let factor = row[c] / pivot[c];
                for (x, p) in row.iter_mut().zip(&pivot).skip(c) {
                    *x -= factor * p;
                }
            }
        }
    }
    (0..k).map(|i| m[i][k] / m[i][i]).collect()
}
