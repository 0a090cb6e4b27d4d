//! How far the windowed long-audio path is from the exact one:
//! `cargo run --release -p emoface-neural --example window_distance -- MODEL AUDIO SECONDS [WINDOW_S OVERLAP_S]`
//! tiles AUDIO to SECONDS, runs both paths and prints the max and mean absolute distance of the
//! 174 outputs before post-processing, overall and within 1 s of the window seams.

use std::path::Path;
use std::time::Instant;

use emoface_neural::engine::{DEFAULT_OVERLAP_S, DEFAULT_WINDOW_S, plan_windows};
use emoface_neural::{EmoFace, LongAudio, NeuralEngine};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err("usage: window_distance MODEL AUDIO SECONDS [WINDOW_S OVERLAP_S]".into());
    }
    let seconds: f64 = args[2].parse()?;
    let window_s: f64 = args.get(3).map_or(Ok(DEFAULT_WINDOW_S), |s| s.parse())?;
    let overlap_s: f64 = args.get(4).map_or(Ok(DEFAULT_OVERLAP_S), |s| s.parse())?;
    let clip = emoface::audio::load(Path::new(&args[1]))?;
    let n = (seconds * 16_000.0) as usize;
    let samples: Vec<f32> = clip.samples().iter().copied().cycle().take(n).collect();
    let x = emoface::audio::normalise(&samples);
    let t = emoface::audio::frame_count(n);
    let weights = emoface::EmotionTrack::from(emoface::Emotion::Happy).frame_weights(t, 60);
    let run = |long| -> Result<_, Box<dyn std::error::Error>> {
        let engine = NeuralEngine::new(EmoFace::load(Path::new(&args[0]))?, long)?;
        let t0 = Instant::now();
        let y = engine.run(&x, &weights, &mut |_, _| {})?;
        Ok((y, t0.elapsed().as_secs_f64()))
    };
    let (exact, te) = run(LongAudio::Exact)?;
    let (windowed, tw) = run(LongAudio::Windowed {
        window_s,
        overlap_s,
    })?;
    let windows = plan_windows(t, (window_s * 60.0) as usize, (overlap_s * 60.0) as usize);
    let near_seam = |f: usize| {
        windows
            .iter()
            .skip(1)
            .any(|&(s, _)| f + 60 >= s && f < s + (overlap_s * 60.0) as usize + 60)
    };
    let (mut max, mut sum, mut seam_max) = (0f32, 0f64, 0f32);
    for (f, (a, b)) in exact.iter().zip(&windowed).enumerate() {
        for (x, y) in a.iter().zip(b) {
            let d = (x - y).abs();
            max = max.max(d);
            sum += f64::from(d);
            if near_seam(f) {
                seam_max = seam_max.max(d);
            }
        }
    }
    let range = exact.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
    println!(
        "{seconds} s, {} windows of {window_s} s / {overlap_s} s overlap: max abs distance {max:.4} \
         (near seams {seam_max:.4}), mean {:.5}; output max |y| {range:.3}; exact {te:.1} s, windowed {tw:.1} s",
        windows.len(),
        sum / (exact.len() * emoface::CONTROL_COUNT) as f64
    );
    Ok(())
}
