//! Builders of small synthetic datasets for the tests, and where the real-speech dev set is.
#![allow(dead_code)] // each test file uses its own subset

use std::path::{Path, PathBuf};

use emoface::CONTROL_COUNT;

/// The real-speech dev set (real speech with performance curves, gathered from other public
/// repositories and so never committed here): the folder `$EMOFACE_REALDATA` names, or else
/// `shared/realdata` beside the workspace root (`../shared/realdata` from it, where CI has it).
/// `None` where it has no `MANIFEST.csv`, after one line saying why the test skips; under `CI=true`
/// the test fails instead, naming the folder.
pub fn realdata() -> Option<PathBuf> {
    let named = std::env::var_os("EMOFACE_REALDATA");
    let dir = match &named {
        Some(dir) => PathBuf::from(dir),
        None => {
            let root = Path::new(env!("CARGO_MANIFEST_DIR"))
                .ancestors()
                .nth(2)
                .expect("the crate is two folders below the workspace root");
            root.parent()
                .unwrap_or(Path::new(".."))
                .join("shared/realdata")
        }
    };
    if dir.join("MANIFEST.csv").is_file() {
        return Some(dir);
    }
    let what = if named.is_some() {
        format!(
            "{} (EMOFACE_REALDATA: real speech with performance curves) is not here",
            dir.display()
        )
    } else {
        format!(
            "{} (../shared/realdata: real speech with performance curves) is not here; set \
             EMOFACE_REALDATA to its folder",
            dir.display()
        )
    };
    assert!(
        std::env::var_os("CI").is_none_or(|v| v != "true"),
        "{what}, and CI=true: CI has ../shared beside the clone, so the test fails instead of skipping"
    );
    eprintln!("skipped: {what}");
    None
}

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

/// Samples of one segment of a synthetic clip (100 ms at 16 kHz).
pub const SEGMENT: usize = 1600;
/// Segment kinds of [`synthetic_dataset`]: silence, a low voiced tone, a high tone, a noise burst.
pub const KINDS: usize = 4;

/// A small deterministic generator (xorshift64*), so the data needs no RNG crate.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// One synthetic segment's samples (16 kHz).
fn segment(kind: usize, rng: &mut Rng, level: f64) -> Vec<f64> {
    (0..SEGMENT)
        .map(|i| {
            let t = i as f64 / 16_000.0;
            let noise = rng.unit() * 2.0 - 1.0;
            let tau = std::f64::consts::TAU;
            level
                * match kind {
                    0 => 0.01 * noise,
                    1 => (1..6)
                        .map(|k| (tau * 180.0 * k as f64 * t).sin() / k as f64)
                        .sum::<f64>(),
                    2 => (tau * 1300.0 * t).sin() + 0.5 * (tau * 2100.0 * t).sin(),
                    _ => 0.8 * noise,
                }
        })
        .collect()
}

fn write_samples(path: &Path, samples: &[f64]) {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16_000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).expect("create wav");
    for &v in samples {
        w.write_sample((v.clamp(-1.0, 1.0) * 20_000.0) as i16)
            .expect("write sample");
    }
    w.finalize().expect("finish wav");
}

/// A synthetic dataset in the reference layout under `root`: `clips` clips of `segments` segments
/// of 100 ms (silence, a low tone, a high tone or a noise burst, at a random level), named
/// `hap_NNN`, `sad_NNN`, `neu_NNN` in turn. Each frame's 174 labels are a fixed pattern of the
/// segment kind under the frame's centre (silence 0) plus a fixed pattern of the clip's emotion,
/// so they follow from the audio and the emotion and a network can learn them.
pub fn synthetic_dataset(root: &Path, clips: usize, segments: usize, seed: u64) {
    std::fs::create_dir_all(root.join("WAV")).expect("mkdir WAV");
    std::fs::create_dir_all(root.join("VALID_CTR")).expect("mkdir VALID_CTR");
    // The patterns depend on nothing but a fixed seed, so that every dataset shares them.
    let mut p = Rng::new(0xFACE);
    let kind_pattern: Vec<Vec<f32>> = (0..KINDS)
        .map(|k| {
            (0..CONTROL_COUNT)
                .map(|_| {
                    if k == 0 {
                        0.0
                    } else {
                        (p.unit() * 0.6 - 0.3) as f32
                    }
                })
                .collect()
        })
        .collect();
    let emotion_pattern: Vec<Vec<f32>> = (0..3)
        .map(|_| {
            (0..CONTROL_COUNT)
                .map(|_| (p.unit() * 0.2 - 0.1) as f32)
                .collect()
        })
        .collect();
    let mut rng = Rng::new(seed);
    for c in 0..clips {
        let e = c % 3;
        let name = format!("{}_{c:03}", ["hap", "sad", "neu"][e]);
        let kinds: Vec<usize> = (0..segments).map(|_| rng.below(KINDS)).collect();
        let mut samples = Vec::with_capacity(segments * SEGMENT);
        for &k in &kinds {
            let level = 0.3 + 0.6 * rng.unit();
            samples.extend(segment(k, &mut rng, level));
        }
        write_samples(&root.join(format!("WAV/{name}.wav")), &samples);
        let frames = samples.len() * 60 / 16_000;
        write_controls(
            &root.join(format!("VALID_CTR/{name}.txt")),
            frames,
            |r, col| {
                let t = (r as f64 + 0.5) / 60.0;
                let s = ((t * 16_000.0) as usize / SEGMENT).min(segments - 1);
                kind_pattern[kinds[s]][col] + emotion_pattern[e][col]
            },
        );
    }
}
