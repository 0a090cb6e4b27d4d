//! Demuxing and decoding through symphonia, down to mono samples at the stream's own rate.

use std::any::Any;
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
use super::resample::RATES;
use super::{AudioError, Speech, check_finite, resample_to_16k};

/// Longest packet of any codec here (FLAC's largest block); a damaged packet claiming more is not
/// believed when its length is filled with silence.
const MAX_PACKET_FRAMES: u64 = 65_535;

/// Decode the audio file at `path` into [`Speech`].
///
/// The format is probed from the content; the extension is only a hint.
pub fn load(path: &Path) -> Result<Speech, AudioError> {
    let (mono, rate) = load_mono(path)?;
    to_speech(&mono, rate).map_err(|e| e.in_file(path))
}

/// Decode the audio file at `path` to its mono mix (the channels averaged) at the file's own sample
/// rate, before any resampling: for measures defined on the recording as it is. The samples are
/// finite; there may be none.
pub fn load_mono(path: &Path) -> Result<(Vec<f32>, u32), AudioError> {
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
    decode_native(Box::new(file), hint).map_err(|e| e.in_file(path))
}

/// Decode an audio file held in memory into [`Speech`].
///
/// `extension_hint` (such as `"wav"` or `".mp3"`) only helps the probe; the content decides.
pub fn decode(bytes: Vec<u8>, extension_hint: Option<&str>) -> Result<Speech, AudioError> {
    if bytes.is_empty() {
        return Err(AudioError::Empty { file: None });
    }
    let (mono, rate) = decode_native(Box::new(Cursor::new(bytes)), extension_hint)?;
    to_speech(&mono, rate)
}

/// Finite mono samples at their own rate, resampled to 16 kHz.
fn to_speech(mono: &[f32], rate: u32) -> Result<Speech, AudioError> {
    Speech::from_samples_16k(resample_to_16k(mono, rate)?)
}

/// The mono mix at the stream's own rate, checked finite.
fn decode_native(
    mut source: Box<dyn MediaSource>,
    extension_hint: Option<&str>,
) -> Result<(Vec<f32>, u32), AudioError> {
    let edits = mp4_edits::read(&mut *source);
    // The decoder's state is dropped whole if it panics, so nothing half-updated is observed.
    quiet_decoder_panics();
    DECODING.with(|d| d.set(true));
    let caught = panic::catch_unwind(AssertUnwindSafe(|| {
        decode_mono(source, extension_hint, &edits)
    }));
    DECODING.with(|d| d.set(false));
    let (mono, rate) = caught.unwrap_or_else(|payload| {
        Err(AudioError::Decode {
            file: None,
            detail: format!("the decoder panicked: {}", panic_message(&*payload)),
        })
    })?;
    // Checked before resampling: the sinc filter would smear one NaN over hundreds of samples.
    check_finite(&mono, rate)?;
    Ok((mono, rate))
}

/// All of the default audio track (the first, unless another is flagged default), averaged over
/// channels, cut to its MP4 edit list if it has one, and its sample rate.
fn decode_mono(
    source: Box<dyn MediaSource>,
    extension_hint: Option<&str>,
    edits: &HashMap<u32, Edit>,
) -> Result<(Vec<f32>, u32), AudioError> {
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
    let params = track
        .codec_params
        .as_ref()
        .and_then(|params| params.audio())
        .ok_or(AudioError::NoAudioTrack { file: None })?;
    let corrupt = |detail: &str| AudioError::CorruptHeader {
        file: None,
        detail: detail.into(),
    };
    if params.channels.as_ref().is_some_and(|c| c.count() == 0) {
        return Err(corrupt("the header claims 0 channels"));
    }
    if let Some(rate) = params.sample_rate {
        check_rate(rate)?;
    }
    let mut decoder = codecs()
        .make_audio_decoder(params, &AudioDecoderOptions::default())
        .map_err(|e| AudioError::UnsupportedFormat {
            file: None,
            detail: format!("{} audio, {e}", codec_name(params.codec)),
        })?;

    let mut mono = Vec::new();
    let mut rate = params.sample_rate;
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
                let channels = spec.channels().count();
                if channels == 0 {
                    return Err(corrupt("the stream has 0 channels"));
                }
                check_rate(spec.rate())?;
                match rate {
                    Some(r) if r != spec.rate() => {
                        return Err(AudioError::Decode {
                            file: None,
                            detail: format!(
                                "the sample rate changes mid-stream from {r} Hz to {} Hz",
                                spec.rate()
                            ),
                        });
                    }
                    _ => rate = Some(spec.rate()),
                }
                buffer.copy_to_vec_interleaved(&mut interleaved);
                mix_into(&mut mono, &interleaved, channels);
                decoded_packets += 1;
            }
            // One bad packet: keep the timeline by putting silence where it was.
            Err(e @ (SymphoniaError::DecodeError(_) | SymphoniaError::IoError(_))) => {
                let gap = packet.dur.get().min(MAX_PACKET_FRAMES) as usize;
                mono.resize(mono.len() + gap, 0.0);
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
    if let (Some(edit), Some(rate)) = (edits.get(&track_id), rate) {
        edit.apply(&mut mono, rate);
    }
    match rate {
        Some(rate) => Ok((mono, rate)),
        None if mono.is_empty() => Ok((mono, super::SAMPLE_RATE)),
        None => Err(corrupt("the stream has no sample rate")),
    }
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

/// A sample rate from a header, refused as corrupt when no real recording could have it.
fn check_rate(rate: u32) -> Result<(), AudioError> {
    if RATES.contains(&rate) {
        return Ok(());
    }
    Err(AudioError::CorruptHeader {
        file: None,
        detail: format!(
            "the header claims a sample rate of {rate} Hz (supported: {} to {} Hz)",
            RATES.start(),
            RATES.end()
        ),
    })
}

/// Append the average of each frame of `interleaved` (`channels` samples per frame) to `mono`.
fn mix_into(mono: &mut Vec<f32>, interleaved: &[f32], channels: usize) {
    if channels == 1 {
        mono.extend_from_slice(interleaved);
        return;
    }
    let scale = 1.0 / channels as f32;
    mono.extend(
        interleaved
            .chunks_exact(channels)
            .map(|frame| frame.iter().sum::<f32>() * scale),
    );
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

/// The text of a panic, which is a `&str` or a `String` for every `panic!` with a message.
fn panic_message(payload: &(dyn Any + Send)) -> &str {
    payload
        .downcast_ref::<&str>()
        .copied()
        .or_else(|| payload.downcast_ref::<String>().map(String::as_str))
        .unwrap_or("no message")
}
