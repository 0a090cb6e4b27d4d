//! Audio input: decode a file or a byte buffer, mix to mono, resample to 16 kHz.
//!
//! This is step 1 of the EmoFace pre-processing; [`normalise`] is step 2 and [`frame_count`] step 3
//! (see the spec's "Pre-processing"). [`Speech`] holds the result un-normalised, so that other stages
//! (the acoustic engine, loudness-driven effects) see the real signal level.
//!
//! Decoding goes through symphonia and accepts WAV (8/16/24/32-bit integer, 32-bit float, MS/IMA
//! ADPCM), AIFF/AIFC, CAF, FLAC, MP1/MP2/MP3, Ogg (Vorbis, Opus), MP4/M4A/MOV (AAC, ALAC, and the
//! codecs above) and Matroska/WebM. Opus, which symphonia 0.6 demuxes but does not decode, goes
//! through the pure-Rust `opus-decoder` crate (see `opus.rs`), and MP4 edit lists, which its MP4
//! reader ignores, are applied here (see `mp4_edits.rs`), so that AAC's encoder priming is cut. The
//! format is probed from the content; a file extension is only a hint. In a video file the default
//! audio track (the first, unless another is flagged default) is decoded and the video ignored; a
//! file with no audio track is an [`AudioError::NoAudioTrack`]. All channels are averaged into one.
//!
//! What happens with damaged input:
//! - A file whose audio data stops before its header says it should (an interrupted download or
//!   recording, or a WAV data-chunk size that is simply wrong) decodes to the samples that are there,
//!   dropping a trailing partial sample. The audio that is present is intact, and refusing it would
//!   help no one.
//!   Cut short, the containers differ (symphonia 0.6's readers): WAV, MP1/MP2/MP3 and Ogg decode as
//!   far as they go; AIFF, CAF, Matroska/WebM and an MP4 whose index (moov box) comes last are
//!   refused as an [`AudioError::CorruptHeader`]; an MP4 with its index first stops with an
//!   [`AudioError::Decode`].
//! - A packet that fails to decode in the middle of a stream becomes silence of the packet's length,
//!   so that what follows stays in time with the original; a stream in which no packet decodes is a
//!   [`AudioError::Decode`].
//! - A header that cannot be parsed, or one that claims an impossible layout (0 channels, a sample
//!   rate outside 1-768 kHz), is an [`AudioError::CorruptHeader`]. So is an Ogg file with no audio
//!   stream symphonia knows (its Ogg reader runs out of file looking for one, which it cannot tell
//!   from a truncated header). Random bytes are an [`AudioError::UnsupportedFormat`].
//! - NaN or infinite samples are refused ([`AudioError::NonFinite`]): they would poison the
//!   normalisation of the whole clip. So are samples beyond [`MAX_SAMPLE`] ([`AudioError::OutOfRange`]),
//!   which no recording holds and whose squares overflow the engines' arithmetic.
//! - A clip longer than [`DecodeLimits::max_s`] stops decoding as soon as that much has come out
//!   ([`AudioError::TooLong`]), before any of the excess is resampled: a few kilobytes of FLAC of
//!   constant blocks can claim hours of audio. Decoding keeps only the 16 kHz samples (each packet is
//!   resampled as it is decoded), so memory follows the clip's length at 16 kHz whatever its rate.
//! - A file that holds less audio than its header declares decodes, and says so
//!   ([`Speech::truncation`]), so that a command can warn that the file was cut short.
//! - A panic inside the decoder (symphonia can panic on some malformed input) is caught and becomes
//!   an [`AudioError::Decode`].

mod decode;
mod mp4_edits;
mod opus;
pub mod pcm;
mod resample;
mod sink;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use thiserror::Error;

pub use decode::{decode, decode_with, load, load_mono, load_with};
pub use resample::{LIVE_BLOCK_OUT, StreamResampler, resample_to_16k};

use crate::animation::FPS;

/// Sample rate of everything after decoding (Hz): wav2vec 2.0 was trained on 16 kHz audio.
pub const SAMPLE_RATE: u32 = 16_000;

/// The shortest clip that yields one 60 fps frame: 267 samples at 16 kHz (1/60 s rounded up).
pub const MIN_SAMPLES: usize = (SAMPLE_RATE as usize).div_ceil(FPS as usize);

/// The largest sample magnitude accepted: 2^24, so that even float files written with the scale of
/// 24-bit integers are read. Full scale is 1; the engines' sums of squares stay finite in f32 up to
/// this level (tested), and nothing a microphone records comes near it.
pub const MAX_SAMPLE: f32 = 16_777_216.0;

/// Longest clip [`load`] and [`decode`] accept: one hour. Its 16 kHz samples take 230 MB, and its
/// animation 150 MB more; longer input is refused before it takes more.
pub const DEFAULT_MAX_CLIP_S: f64 = 3600.0;

/// Bounds of one decode.
#[derive(Clone, Debug)]
pub struct DecodeLimits {
    /// Longest clip accepted, in seconds; decoding stops as soon as more has come out.
    pub max_s: f64,
    /// Decoding stops with [`AudioError::Cancelled`] once this is set (by whoever no longer wants
    /// the result, such as a request that timed out).
    pub cancel: Option<Arc<AtomicBool>>,
}

impl Default for DecodeLimits {
    fn default() -> Self {
        Self {
            max_s: DEFAULT_MAX_CLIP_S,
            cancel: None,
        }
    }
}

impl DecodeLimits {
    /// At most `max_s` seconds, not cancellable.
    pub fn max_s(max_s: f64) -> Self {
        Self {
            max_s,
            cancel: None,
        }
    }

    fn cancelled(&self) -> bool {
        self.cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::Relaxed))
    }
}

/// A file that holds less audio than its header declares.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Truncation {
    /// Seconds the header declares.
    pub declared_s: f64,
    /// Seconds the file holds.
    pub decoded_s: f64,
}

impl std::fmt::Display for Truncation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the header declares {:.2} s of audio but the file holds {:.2} s: it was probably cut short",
            self.declared_s, self.decoded_s
        )
    }
}

/// Everything that can go wrong turning a file or buffer into [`Speech`].
///
/// `file` is the path when the audio came from [`load`], and `None` for [`decode`] of bytes.
#[derive(Debug, Error)]
pub enum AudioError {
    /// The file does not exist or cannot be read.
    #[error("cannot read audio file {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Zero bytes of input.
    #[error("{}audio input is empty (0 bytes)", origin(.file))]
    Empty { file: Option<PathBuf> },
    /// Not a container or codec that can be decoded (random bytes, AC-3, WMA, ...).
    #[error(
        "{}unrecognised or unsupported audio format ({detail}); supported are WAV, AIFF, CAF, FLAC, MP1/MP2/MP3, Ogg (Vorbis, Opus), MP4/M4A/MOV (AAC, ALAC) and MKV/WebM",
        origin(.file)
    )]
    UnsupportedFormat {
        file: Option<PathBuf>,
        detail: String,
    },
    /// The container was recognised but its header is truncated, malformed or impossible.
    #[error("{}corrupt or truncated header: {detail}", origin(.file))]
    CorruptHeader {
        file: Option<PathBuf>,
        detail: String,
    },
    /// The container holds no audio track.
    #[error("{}no audio track in the file", origin(.file))]
    NoAudioTrack { file: Option<PathBuf> },
    /// The audio data could not be decoded.
    #[error("{}cannot decode audio: {detail}", origin(.file))]
    Decode {
        file: Option<PathBuf>,
        detail: String,
    },
    /// A NaN or infinite sample; `index` counts mono samples at the stream's own rate.
    #[error(
        "{}sample {index} (at {seconds:.3} s) is {value}; audio samples must be finite",
        origin(.file)
    )]
    NonFinite {
        file: Option<PathBuf>,
        index: usize,
        seconds: f64,
        value: f32,
    },
    /// A sample beyond [`MAX_SAMPLE`]; `index` counts mono samples at the stream's own rate.
    #[error(
        "{}sample {index} (at {seconds:.3} s) is {value:e}; audio samples must lie within +-{:e} (full scale is 1)",
        origin(.file),
        MAX_SAMPLE
    )]
    OutOfRange {
        file: Option<PathBuf>,
        index: usize,
        seconds: f64,
        value: f32,
    },
    /// More audio than [`DecodeLimits::max_s`].
    #[error(
        "{}the clip is longer than the limit of {limit_s} s (decoding stopped there)",
        origin(.file)
    )]
    TooLong { file: Option<PathBuf>, limit_s: f64 },
    /// [`DecodeLimits::cancel`] was set.
    #[error("{}decoding was cancelled", origin(.file))]
    Cancelled { file: Option<PathBuf> },
    /// Less audio than one animation frame.
    #[error(
        "{}clip is {samples} samples ({:.1} ms) at 16 kHz, shorter than one 60 fps frame (minimum {MIN_SAMPLES} samples, 1/60 s)",
        origin(.file),
        *.samples as f64 * 1000.0 / f64::from(SAMPLE_RATE)
    )]
    TooShort {
        file: Option<PathBuf>,
        samples: usize,
    },
    /// The resampler refused the input or failed.
    #[error("cannot resample from {rate} Hz to 16 kHz: {detail}")]
    Resample { rate: u32, detail: String },
}

/// `"path: "` when the file is known, so messages read "speech.wav: clip is ...".
fn origin(file: &Option<PathBuf>) -> String {
    file.as_ref()
        .map(|path| format!("{}: ", path.display()))
        .unwrap_or_default()
}

impl AudioError {
    /// The same error, naming `path` as the file it happened in.
    fn in_file(mut self, path: &Path) -> Self {
        match &mut self {
            Self::Empty { file }
            | Self::UnsupportedFormat { file, .. }
            | Self::CorruptHeader { file, .. }
            | Self::NoAudioTrack { file }
            | Self::Decode { file, .. }
            | Self::NonFinite { file, .. }
            | Self::OutOfRange { file, .. }
            | Self::TooLong { file, .. }
            | Self::Cancelled { file }
            | Self::TooShort { file, .. } => *file = Some(path.to_path_buf()),
            Self::Io { .. } | Self::Resample { .. } => {}
        }
        self
    }
}

/// A speech clip ready for the engines: mono, 16 kHz, finite, at least one 60 fps frame long.
///
/// The samples are not normalised; [`Speech::normalised`] gives the network's input.
#[derive(Clone, Debug, PartialEq)]
pub struct Speech {
    samples: Vec<f32>,
    truncation: Option<Truncation>,
}

impl Speech {
    /// Wrap mono samples that are already at 16 kHz, checking that they are finite, within
    /// [`MAX_SAMPLE`], and that there are at least [`MIN_SAMPLES`] of them.
    pub fn from_samples_16k(samples: Vec<f32>) -> Result<Self, AudioError> {
        check_samples(&samples, SAMPLE_RATE, 0)?;
        if samples.len() < MIN_SAMPLES {
            return Err(AudioError::TooShort {
                file: None,
                samples: samples.len(),
            });
        }
        Ok(Self {
            samples,
            truncation: None,
        })
    }

    /// Set when the file held less audio than its header declared.
    pub fn truncation(&self) -> Option<Truncation> {
        self.truncation
    }

    fn with_truncation(mut self, truncation: Option<Truncation>) -> Self {
        self.truncation = truncation;
        self
    }

    /// The mono 16 kHz samples, as decoded (not normalised).
    pub fn samples(&self) -> &[f32] {
        &self.samples
    }

    /// Number of 60 fps animation frames this clip gives (see [`frame_count`]).
    pub fn frame_count(&self) -> usize {
        frame_count(self.samples.len())
    }

    /// Length in seconds.
    pub fn duration_s(&self) -> f64 {
        self.samples.len() as f64 / f64::from(SAMPLE_RATE)
    }

    /// Zero mean, unit variance samples: the network's input (see [`normalise`]).
    pub fn normalised(&self) -> Vec<f32> {
        normalise(&self.samples)
    }
}

/// Animation frames for `samples_16k` samples at 16 kHz: `floor(samples / 16000 * 60)`, computed
/// exactly in integers (`samples * 3 / 800`), as the reference does.
pub fn frame_count(samples_16k: usize) -> usize {
    (samples_16k as u64 * u64::from(FPS) / u64::from(SAMPLE_RATE)) as usize
}

/// The variance floor of [`normalise`] (the wav2vec 2.0 feature extractor's).
pub const NORMALISE_EPS: f64 = 1e-7;

/// `(x - mean) / sqrt(var + 1e-7)` with the population variance: the wav2vec 2.0 feature
/// extractor's `do_normalize`. Sums run in f64 so that long clips lose no precision.
pub fn normalise(samples: &[f32]) -> Vec<f32> {
    if samples.is_empty() {
        return Vec::new();
    }
    let n = samples.len() as f64;
    let mean = samples.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    // Two passes: the one-pass E[x^2] - mean^2 cancels badly for signals with a DC offset.
    let var = samples
        .iter()
        .map(|&x| (f64::from(x) - mean).powi(2))
        .sum::<f64>()
        / n;
    let std = (var + NORMALISE_EPS).sqrt();
    samples
        .iter()
        .map(|&x| ((f64::from(x) - mean) / std) as f32)
        .collect()
}

/// The first NaN, infinite or out-of-range sample, as an error; `offset` is the index of
/// `samples[0]` in its stream, and `rate` turns indices into seconds.
pub(crate) fn check_samples(samples: &[f32], rate: u32, offset: usize) -> Result<(), AudioError> {
    let Some(i) = samples
        .iter()
        .position(|x| !x.is_finite() || x.abs() > MAX_SAMPLE)
    else {
        return Ok(());
    };
    let (index, value) = (offset + i, samples[i]);
    let seconds = index as f64 / f64::from(rate);
    Err(if value.is_finite() {
        AudioError::OutOfRange {
            file: None,
            index,
            seconds,
            value,
        }
    } else {
        AudioError::NonFinite {
            file: None,
            index,
            seconds,
            value,
        }
    })
}
