//! Builders of small synthetic datasets for the tests.
#![allow(dead_code)] // each test file uses its own subset

use std::path::{Path, PathBuf};

use emoface::CONTROL_COUNT;

/// Write a 16-bit mono WAV of `samples` samples at `rate` Hz: a 220 Hz tone at half scale, so that
/// the decoder has real signal (16 kHz files decode bit-exact, so the length is exactly `samples`).
pub fn write_wav(path: &Path, samples: usize, rate: u32) {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).expect("create wav");
    for i in 0..samples {
        let t = i as f64 / f64::from(rate);
        let v = (t * 220.0 * std::f64::consts::TAU).sin() * 16_000.0;
        w.write_sample(v as i16).expect("write sample");
    }
    w.finalize().expect("finish wav");
}

/// Write `rows` lines of the reference format, the value of (row, column) given by `value`.
pub fn write_controls(path: &Path, rows: usize, value: impl Fn(usize, usize) -> f32) {
    let mut text = String::new();
    for r in 0..rows {
        let line: Vec<String> = (0..CONTROL_COUNT)
            .map(|c| format!("{:.6}", value(r, c)))
            .collect();
        text.push_str(&line.join(","));
        text.push('\n');
    }
    std::fs::write(path, text).expect("write controls");
}

/// `ROOT/WAV` and `ROOT/VALID_CTR` under a fresh temporary folder.
pub fn layout() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().expect("tempdir");
    let wav = dir.path().join("WAV");
    let ctr = dir.path().join("VALID_CTR");
    std::fs::create_dir(&wav).expect("mkdir WAV");
    std::fs::create_dir(&ctr).expect("mkdir VALID_CTR");
    (dir, wav, ctr)
}

/// A clip of the reference layout: `samples` at 16 kHz and `rows` rows of `value`.
pub fn add_clip(
    root: &Path,
    name: &str,
    samples: usize,
    rows: usize,
    value: impl Fn(usize, usize) -> f32,
) {
    write_wav(
        &root.join("WAV").join(format!("{name}.wav")),
        samples,
        16_000,
    );
    write_controls(
        &root.join("VALID_CTR").join(format!("{name}.txt")),
        rows,
        value,
    );
}
