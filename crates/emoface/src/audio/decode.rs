//! Demuxing and decoding through symphonia; the samples go to a [`MonoSink`].
//!
//! Codecs are symphonia's, and Opus (which symphonia 0.6 demuxes but does not decode) through
//! [`super::opus`]. An MP4 track's edit list, which symphonia does not apply, is read first and
//! applied by the sink ([`super::mp4_edits`]).

use std::cell::Cell;
use std::collections::HashMap;
use std::fs::File;
use std::io::{Cursor, ErrorKind};
use std::panic::{self, AssertUnwindSafe};
use std::path::Path;
use std::sync::{LazyLock, Once};

use symphonia::core::codecs::audio::well_known::{
    CODEC_ID_AAC, CODEC_ID_AC3, CODEC_ID_ALAC, CODEC_ID_MP1, CODEC_ID_MP2, CODEC_ID_OPUS,
    CODEC_ID_SPEEX, CODEC_ID_WAVPACK, CODEC_ID_WMA,
};
use symphonia::core::codecs::audio::{AudioCodecId, AudioDecoderOptions};
use symphonia::core::codecs::registry::CodecRegistry;
use symphonia::core::errors::Error as SymphoniaError;
use symphonia::core::formats::probe::Hint;
use symphonia::core::formats::{FormatOptions, TrackType};
use symphonia::core::io::{MediaSource, MediaSourceStream};
use symphonia::core::meta::MetadataOptions;

use super::mp4_edits::{self, Edit};
use super::sink::{MonoSink, Output};
use super::{AudioError, DecodeLimits, Speech, Truncation};
use crate::error::panic_message;

/// Longest packet of any codec here (FLAC's largest block); a damaged packet claiming more is not
/// believed when its length is filled with silence.
const MAX_PACKET_FRAMES: u64 = 65_535;

/// Decode the audio file at `path` into [`Speech`], up to [`super::DEFAULT_MAX_CLIP_S`].
///
/// The format is probed from the content; the extension is only a hint.
pub fn load(path: &Path) -> Result<Speech, AudioError> {
    load_with(path, &DecodeLimits::default())
}

/// [`load`] within `limits`.
pub fn load_with(path: &Path, limits: &DecodeLimits) -> Result<Speech, AudioError> {
    let (samples, _, truncation) = load_as(path, limits, Output::Speech)?;
    to_speech(samples, truncation).map_err(|e| e.in_file(path))
}

/// Decode the audio file at `path` to its mono mix (the channels averaged) at the file's own sample
/// rate, before any resampling, up to [`super::DEFAULT_MAX_CLIP_S`]: for measures defined on the
/// recording as it is. The samples are finite; there may be none.
pub fn load_mono(path: &Path) -> Result<(Vec<f32>, u32), AudioError> {
    let (samples, rate, _) = load_as(path, &DecodeLimits::default(), Output::Native)?;
    Ok((samples, rate))
}

fn load_as(
    path: &Path,
    limits: &DecodeLimits,
    output: Output,
) -> Result<(Vec<f32>, u32, Option<Truncation>), AudioError> {
    let io_error = |source| AudioError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io_error)?;
    let meta = file.metadata().map_err(io_error)?;
    // Opening a directory succeeds on Unix; say what is wrong instead of failing in the probe.
    if meta.is_dir() {
        return Err(io_error(ErrorKind::IsADirectory.into()));
    }
    if meta.len() == 0 {
        return Err(AudioError::Empty { file: None }.in_file(path));
    }
    let hint = path.extension().and_then(|ext| ext.to_str());
    decode_source(Box::new(file), hint, limits, output).map_err(|e| e.in_file(path))
}

/// Decode an audio file held in memory into [`Speech`], up to [`super::DEFAULT_MAX_CLIP_S`].
///
/// `extension_hint` (such as `"wav"` or `".mp3"`) only helps the probe; the content decides.
pub fn decode(
    bytes: impl AsRef<[u8]> + Send + Sync + 'static,
    extension_hint: Option<&str>,
) -> Result<Speech, AudioError> {
    decode_with(bytes, extension_hint, &DecodeLimits::default())
}

/// [`decode`] within `limits`.
pub fn decode_with(
    bytes: impl AsRef<[u8]> + Send + Sync + 'static,
    extension_hint: Option<&str>,
    limits: &DecodeLimits,
) -> Result<Speech, AudioError> {
    if bytes.as_ref().is_empty() {
        return Err(AudioError::Empty { file: None });
    }
    let (samples, _, truncation) = decode_source(
        Box::new(Cursor::new(bytes)),
        extension_hint,
        limits,
        Output::Speech,
    )?;
    to_speech(samples, truncation)
}

/// 16 kHz samples from the sink as [`Speech`].
fn to_speech(samples: Vec<f32>, truncation: Option<Truncation>) -> Result<Speech, AudioError> {
    Ok(Speech::from_samples_16k(samples)?.with_truncation(truncation))
}

fn decode_source(
    mut source: Box<dyn MediaSource>,
    extension_hint: Option<&str>,
    limits: &DecodeLimits,
    output: Output,
) -> Result<(Vec<f32>, u32, Option<Truncation>), AudioError> {
    let edits = mp4_edits::read(&mut *source);
    // The decoder's state is dropped whole if it panics, so nothing half-updated is observed.
    quiet_decoder_panics();
    DECODING.with(|d| d.set(true));
    let caught = panic::catch_unwind(AssertUnwindSafe(|| {
        decode_mono(source, extension_hint, limits, output, &edits)
    }));
    DECODING.with(|d| d.set(false));
    caught.unwrap_or_else(|payload| {
        Err(AudioError::Decode {
            file: None,
            detail: format!("the decoder panicked: {}", panic_message(&*payload)),
        })
    })
}

/// All of the default audio track (the first, unless another is flagged default), averaged over
/// channels, cut to its MP4 edit list if it has one, as `output` asks (resampled to 16 kHz, or at
/// its own rate); its rate; and whether the file held less than its header declared.
fn decode_mono(
    source: Box<dyn MediaSource>,
    extension_hint: Option<&str>,
    limits: &DecodeLimits,
    output: Output,
    edits: &HashMap<u32, Edit>,
) -> Result<(Vec<f32>, u32, Option<Truncation>), AudioError> {
    let mut hint = Hint::new();
    if let Some(ext) = extension_hint {
        hint.with_extension(&ext.trim_start_matches('.').to_ascii_lowercase());
    }
    let stream = MediaSourceStream::new(source, Default::default());
    let mut format = symphonia::default::get_probe()
        .probe(
            &hint,
            stream,
            FormatOptions::default(),
            MetadataOptions::default(),
        )
        .map_err(probe_error)?;

    let track = format
        .default_track(TrackType::Audio)
        .or_else(|| format.first_track(TrackType::Audio))
        .ok_or(AudioError::NoAudioTrack { file: None })?;
    let track_id = track.id;
    let declared_frames = track.num_frames;
    let params = track
        .codec_params
        .as_ref()
        .and_then(|params| params.audio())
        .ok_or(AudioError::NoAudioTrack { file: None })?;
    if params.channels.as_ref().is_some_and(|c| c.count() == 0) {
        return Err(AudioError::CorruptHeader {
            file: None,
            detail: "the header claims 0 channels".into(),
        });
    }
    let mut sink = MonoSink::new(limits, output, edits.get(&track_id).copied());
    if let Some(rate) = params.sample_rate {
        sink.set_rate(rate)?;
    }
    let mut decoder = codecs()
        .make_audio_decoder(params, &AudioDecoderOptions::default())
        .map_err(|e| AudioError::UnsupportedFormat {
            file: None,
            detail: format!("{} audio, {e}", codec_name(params.codec)),
        })?;

    let mut interleaved: Vec<f32> = Vec::new();
    let mut decoded_packets = 0usize;
    let mut first_failure = None;
    loop {
        let packet = match format.next_packet() {
            Ok(Some(packet)) => packet,
            // End of stream; a chained Ogg stream's next link is a new file as far as we care.
            Ok(None) | Err(SymphoniaError::ResetRequired) => break,
            // Data shorter than the header promised: keep what was there (see the module docs).
            Err(SymphoniaError::IoError(e)) if e.kind() == ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(decode_error(&e)),
        };
        if packet.track_id != track_id {
            continue;
        }
        match decoder.decode(&packet) {
            Ok(buffer) => {
                let spec = buffer.spec();
                sink.set_rate(spec.rate())?;
                buffer.copy_to_vec_interleaved(&mut interleaved);
                sink.push(&interleaved, spec.channels().count())?;
                decoded_packets += 1;
            }
            // One bad packet: keep the timeline by putting silence where it was.
            Err(e @ (SymphoniaError::DecodeError(_) | SymphoniaError::IoError(_))) => {
                sink.push_silence(packet.dur.get().min(MAX_PACKET_FRAMES))?;
                first_failure.get_or_insert(e);
            }
            Err(e) => return Err(decode_error(&e)),
        }
    }
    if decoded_packets == 0
        && let Some(e) = first_failure
    {
        return Err(decode_error(&e));
    }
    let truncation = match (declared_frames, sink.rate()) {
        (Some(declared), Some(rate)) => truncation(declared, sink.frames(), rate),
        _ => None,
    };
    let (samples, rate) = sink.finish()?;
    Ok((samples, rate, truncation))
}

/// symphonia's decoders, and Opus, which symphonia 0.6 demuxes but does not decode.
fn codecs() -> &'static CodecRegistry {
    static CODECS: LazyLock<CodecRegistry> = LazyLock::new(|| {
        let mut registry = CodecRegistry::new();
        symphonia::default::register_enabled_codecs(&mut registry);
        registry.register_audio_decoder::<super::opus::OpusDecoder>();
        registry
    });
    &CODECS
}

/// A shortfall of decoded frames against the declared count, when it is more than container
/// rounding (encoder delay and padding, a partial last block): 1 % of the clip and 50 ms.
fn truncation(declared: u64, decoded: u64, rate: u32) -> Option<Truncation> {
    let tolerance = (declared / 100).max(u64::from(rate) / 20);
    (decoded.saturating_add(tolerance) < declared).then(|| Truncation {
        declared_s: declared as f64 / f64::from(rate),
        decoded_s: decoded as f64 / f64::from(rate),
    })
}

/// A failed probe: nothing recognised the bytes, or a recognised container's header is broken.
fn probe_error(e: SymphoniaError) -> AudioError {
    match e {
        // The container was recognised, but the part that indexes its tracks is not in the file:
        // an MP4 whose moov box comes last, or a Matroska file, cut short.
        SymphoniaError::Unsupported(
            what @ ("isomp4: missing moov atom" | "mkv: missing segment element"),
        ) => AudioError::CorruptHeader {
            file: None,
            detail: format!(
                "{what}: the index of the tracks is not in the file (cut short, or a recording that was never finished)"
            ),
        },
        SymphoniaError::Unsupported(what) => AudioError::UnsupportedFormat {
            file: None,
            detail: what.to_string(),
        },
        SymphoniaError::IoError(io) if io.kind() == ErrorKind::UnexpectedEof => {
            AudioError::CorruptHeader {
                file: None,
                // Also what symphonia's Ogg reader reports for a file with no audio stream it knows.
                detail: "the file ends before the headers of a decodable audio stream are complete"
                    .into(),
            }
        }
        other => AudioError::CorruptHeader {
            file: None,
            detail: other.to_string(),
        },
    }
}

/// A readable name for the codecs people are likely to try that symphonia does not decode here.
fn codec_name(id: AudioCodecId) -> String {
    let name = match id {
        CODEC_ID_OPUS => "Opus",
        CODEC_ID_AAC => "AAC",
        CODEC_ID_ALAC => "ALAC",
        CODEC_ID_MP1 => "MPEG layer I",
        CODEC_ID_MP2 => "MPEG layer II",
        CODEC_ID_AC3 => "AC-3",
        CODEC_ID_WMA => "WMA",
        CODEC_ID_SPEEX => "Speex",
        CODEC_ID_WAVPACK => "WavPack",
        _ => return format!("codec id {id}"),
    };
    name.to_string()
}

fn decode_error(e: &SymphoniaError) -> AudioError {
    AudioError::Decode {
        file: None,
        detail: e.to_string(),
    }
}

thread_local! {
    /// True while this thread runs the decoder inside `catch_unwind`.
    static DECODING: Cell<bool> = const { Cell::new(false) };
}

/// Keep the panic hook quiet for decoder panics, which are caught and returned as `AudioError::Decode`:
/// a damaged file must give one clear error, not a panic message on stderr. Every other panic still
/// goes to the hook that was installed before.
fn quiet_decoder_panics() {
    static INSTALL: Once = Once::new();
    INSTALL.call_once(|| {
        let previous = panic::take_hook();
        panic::set_hook(Box::new(move |info| {
            if !DECODING.with(Cell::get) {
                previous(info);
            }
        }));
    });
}
