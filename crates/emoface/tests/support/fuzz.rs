//! A bounded, deterministic mutation fuzzer that runs under plain `cargo test` (no nightly, no
//! cargo-fuzz), shared by the fuzz tests of every crate.
//!
//! Each target mutates its seed inputs (committed fixtures and its regression corpus) a fixed
//! number of times with a fixed generator seed, so CI runs the same inputs every time and stays
//! within its time. Longer or different runs: `EMOFACE_FUZZ_ITERATIONS=100000` (iterations per
//! target) and `EMOFACE_FUZZ_SEED=7`. An input whose check panics is saved under
//! `target/tmp/fuzz-failures/<target>/` and named in the failure; once fixed, it goes into the
//! target's corpus folder, where every later run replays it.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

/// Largest input a mutation may grow to.
const MAX_LEN: usize = 1 << 20;

/// The files of a corpus folder (its README excepted), in name order; none while it has none.
pub fn corpus(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.file_name().is_some_and(|n| n != "README.md"))
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect()
}

/// Replay the corpus of `target` through `check`, then mutate `seeds` (and the corpus) for the
/// target's iterations (`default_iterations` unless `EMOFACE_FUZZ_ITERATIONS` says otherwise).
pub fn fuzz(
    target: &str,
    corpus_dir: &Path,
    mut seeds: Vec<Vec<u8>>,
    default_iterations: usize,
    mut check: impl FnMut(&[u8]),
) {
    for (path, bytes) in corpus(corpus_dir) {
        if catch_unwind(AssertUnwindSafe(|| check(&bytes))).is_err() {
            panic!(
                "fuzz target {target}: corpus input {} fails",
                path.display()
            );
        }
        seeds.push(bytes);
    }
    assert!(!seeds.is_empty(), "fuzz target {target} has no seeds");
    let iterations = std::env::var("EMOFACE_FUZZ_ITERATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default_iterations);
    let seed = std::env::var("EMOFACE_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x18);
    let mut rng = SplitMix(seed ^ fnv(target.as_bytes()));
    for _ in 0..iterations {
        let input = mutate(&mut rng, &seeds);
        if catch_unwind(AssertUnwindSafe(|| check(&input))).is_err() {
            let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
                .join("fuzz-failures")
                .join(target);
            let _ = std::fs::create_dir_all(&dir);
            let path = dir.join(format!("{:016x}", fnv(&input)));
            let _ = std::fs::write(&path, &input);
            panic!(
                "fuzz target {target} fails on the input saved at {} (add it to {} once fixed)",
                path.display(),
                corpus_dir.display()
            );
        }
    }
}

/// SplitMix64: small, fast and the same on every platform.
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Numbers that break parsers and arithmetic, for text inputs.
const NUMBERS: [&str; 12] = [
    "0",
    "-1",
    "1e308",
    "-1e308",
    "NaN",
    "inf",
    "4294967296",
    "18446744073709551616",
    "99999999999999999999",
    "1e-320",
    "0.5",
    "1000000001",
];

/// Byte values that break binary parsers.
const BYTES: [u8; 6] = [0, 1, 0x7f, 0x80, 0xfe, 0xff];

/// One to four mutations of a seed; half the time confined to its first 512 bytes (the headers).
pub fn mutate(rng: &mut SplitMix, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut x = seeds[rng.below(seeds.len())].clone();
    for _ in 0..1 + rng.below(4) {
        let span = if rng.below(2) == 0 {
            x.len().min(512)
        } else {
            x.len()
        };
        let at = |rng: &mut SplitMix| if span == 0 { 0 } else { rng.below(span) };
        match rng.below(9) {
            0 if !x.is_empty() => {
                let i = at(rng);
                x[i] ^= 1 << rng.below(8);
            }
            1 if !x.is_empty() => {
                let i = at(rng);
                x[i] = BYTES[rng.below(BYTES.len())];
            }
            2 if x.len() >= 8 => {
                // A length or count field set to something absurd, either byte order.
                let i = at(rng).min(x.len() - 4);
                let v: u32 = [0, 1, 0x7fff_ffff, u32::MAX, 0x8000_0000, 65_535][rng.below(6)];
                let b = if rng.below(2) == 0 {
                    v.to_le_bytes()
                } else {
                    v.to_be_bytes()
                };
                x[i..i + 4].copy_from_slice(&b);
            }
            3 if !x.is_empty() => {
                let i = at(rng);
                let n = 1 + rng.below((x.len() - i).min(64));
                x.drain(i..i + n);
            }
            4 if !x.is_empty() => {
                let i = at(rng);
                let n = 1 + rng.below((x.len() - i).min(256));
                let copy = x[i..i + n].to_vec();
                x.splice(i..i, copy);
            }
            5 => {
                let i = at(rng);
                let n = 1 + rng.below(16);
                let noise: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
                x.splice(i..i, noise);
            }
            6 if !x.is_empty() => {
                x.truncate(rng.below(x.len()));
            }
            7 => {
                // The start of this input, the rest of another.
                let other = &seeds[rng.below(seeds.len())];
                let cut = if x.is_empty() { 0 } else { rng.below(x.len()) };
                let from = if other.is_empty() {
                    0
                } else {
                    rng.below(other.len())
                };
                x.truncate(cut);
                x.extend_from_slice(&other[from..]);
            }
            _ => replace_number(rng, &mut x),
        }
    }
    x.truncate(MAX_LEN);
    x
}

/// Replace a run of ASCII digits with one of [`NUMBERS`].
fn replace_number(rng: &mut SplitMix, x: &mut Vec<u8>) {
    let digits: Vec<usize> = (0..x.len()).filter(|&i| x[i].is_ascii_digit()).collect();
    if digits.is_empty() {
        return;
    }
    let mut start = digits[rng.below(digits.len())];
    while start > 0 && (x[start - 1].is_ascii_digit() || x[start - 1] == b'.') {
        start -= 1;
    }
    let mut end = start;
    while end < x.len() && (x[end].is_ascii_digit() || x[end] == b'.') {
        end += 1;
    }
    let number = NUMBERS[rng.below(NUMBERS.len())].as_bytes().to_vec();
    x.splice(start..end, number);
}
