//! Opus for symphonia: its Ogg and Matroska/WebM readers demux Opus, but 0.6 has no Opus decoder.
//! This one wraps the pure-Rust `opus-decoder` crate (RFC 8251 conformant, no C) in symphonia's
//! decoder interface, so that Opus goes through the same decode loop as every other codec.
//!
//! Output is at 48 kHz, the rate every Opus stream is decoded at (RFC 7845 section 5.1). The
//! identification header (OpusHead) that both containers carry as the track's extra data gives the
//! channel mapping, the output gain and the pre-skip.

use opus_decoder::{OpusError, OpusMultistreamDecoder};
use symphonia::core::audio::{
    AsGenericAudioBufferRef, AudioBuffer, AudioMut, AudioSpec, Channels, GenericAudioBufferRef,
};
use symphonia::core::codecs::CodecInfo;
use symphonia::core::codecs::audio::well_known::CODEC_ID_OPUS;
use symphonia::core::codecs::audio::{
    AudioCodecParameters, AudioDecoder, AudioDecoderOptions, FinalizeResult,
};
use symphonia::core::codecs::registry::{RegisterableAudioDecoder, SupportedAudioCodec};
use symphonia::core::errors::{Error, Result};
use symphonia::core::packet::PacketRef;

/// Every Opus stream decodes at 48 kHz, whatever rate the OpusHead says the input had.
const RATE: u32 = 48_000;

/// The longest Opus packet: 120 ms at 48 kHz (RFC 6716 section 3.2.5).
const MAX_PACKET_FRAMES: usize = 5_760;

const SUPPORTED: &[SupportedAudioCodec] = &[SupportedAudioCodec {
    id: CODEC_ID_OPUS,
    info: CodecInfo {
        short_name: "opus",
        long_name: "Opus (opus-decoder, pure Rust)",
        profiles: &[],
    },
}];

/// The fields of an Opus identification header (RFC 7845 section 5.1) that decoding needs.
#[derive(Debug, PartialEq)]
struct OpusHead {
    channels: usize,
    /// Samples at 48 kHz to drop from the start of the decoded stream (the encoder's look-ahead).
    pre_skip: usize,
    /// Gain to apply to the output, in dB.
    gain_db: f32,
    streams: usize,
    coupled: usize,
    /// For each output channel, the decoded channel it takes (255: silence).
    mapping: Vec<u8>,
}

impl OpusHead {
    fn parse(bytes: &[u8]) -> std::result::Result<Self, &'static str> {
        const CUT: &str = "opus: the OpusHead header is cut short";
        let fixed = bytes.get(..19).ok_or(CUT)?;
        if &fixed[..8] != b"OpusHead" {
            return Err("opus: the track's header is not an OpusHead");
        }
        // Versions 0-15 share this layout; a higher major version would not.
        if fixed[8] > 15 {
            return Err("opus: unsupported OpusHead version");
        }
        let channels = usize::from(fixed[9]);
        if channels == 0 {
            return Err("opus: the OpusHead claims 0 channels");
        }
        let pre_skip = usize::from(u16::from_le_bytes([fixed[10], fixed[11]]));
        let gain = i16::from_le_bytes([fixed[16], fixed[17]]);
        let (streams, coupled, mapping) = match fixed[18] {
            0 if channels > 2 => return Err("opus: mapping family 0 allows 1 or 2 channels only"),
            0 => (1, channels - 1, (0..channels as u8).collect()),
            // Families 1 and 255: stream counts and a mapping table follow (section 5.1.1).
            _ => {
                let table = bytes.get(19..21 + channels).ok_or(CUT)?;
                (
                    usize::from(table[0]),
                    usize::from(table[1]),
                    table[2..].to_vec(),
                )
            }
        };
        Ok(Self {
            channels,
            pre_skip,
            // Q7.8 fixed point.
            gain_db: f32::from(gain) / 256.0,
            streams,
            coupled,
            mapping,
        })
    }
}

/// A symphonia [`AudioDecoder`] for Opus.
pub(super) struct OpusDecoder {
    params: AudioCodecParameters,
    decoder: OpusMultistreamDecoder,
    channels: usize,
    gain: f32,
    pre_skip: usize,
    /// Pre-skip frames still to drop. Ogg's reader trims the pre-skip itself (as the first
    /// packets' `trim_start`); the Matroska reader only shifts timestamps by the CodecDelay, so
    /// when the first packet comes untrimmed the decoder drops the pre-skip.
    skip_left: usize,
    started: bool,
    interleaved: Vec<f32>,
    buf: AudioBuffer<f32>,
}

impl OpusDecoder {
    fn try_new(params: &AudioCodecParameters) -> Result<Self> {
        if params.codec != CODEC_ID_OPUS {
            return Err(Error::Unsupported("opus: not an Opus track"));
        }
        let head = params
            .extra_data
            .as_deref()
            .ok_or(Error::DecodeError("opus: the track has no OpusHead header"))
            .and_then(|bytes| OpusHead::parse(bytes).map_err(Error::DecodeError))?;
        let decoder = OpusMultistreamDecoder::new(
            RATE,
            head.channels,
            head.streams,
            head.coupled,
            &head.mapping,
        )
        .map_err(|_| Error::DecodeError("opus: the OpusHead's channel mapping is invalid"))?;
        let spec = AudioSpec::new(RATE, Channels::Discrete(head.channels as u16));
        Ok(Self {
            params: params.clone(),
            decoder,
            channels: head.channels,
            gain: 10f32.powf(head.gain_db / 20.0),
            pre_skip: head.pre_skip,
            skip_left: 0,
            started: false,
            interleaved: vec![0.0; MAX_PACKET_FRAMES * head.channels],
            buf: AudioBuffer::new(spec, MAX_PACKET_FRAMES),
        })
    }

    fn decode_packet(&mut self, packet: &PacketRef<'_>) -> Result<()> {
        self.buf.clear();
        let frames = self
            .decoder
            .decode_float(packet.data, &mut self.interleaved, false)
            .map_err(|e| {
                Error::DecodeError(match e {
                    OpusError::InvalidPacket => "opus: invalid packet",
                    OpusError::BufferTooSmall => "opus: packet longer than 120 ms",
                    OpusError::InternalError | OpusError::InvalidArgument(_) => {
                        "opus: the decoder cannot decode this packet"
                    }
                })
            })?;
        if frames > MAX_PACKET_FRAMES {
            return Err(Error::DecodeError("opus: packet longer than 120 ms"));
        }
        if !self.started {
            self.started = true;
            if packet.trim_start.is_zero() {
                self.skip_left = self.pre_skip;
            }
        }
        self.buf.render_uninit(Some(frames));
        for ch in 0..self.channels {
            if let Some(plane) = self.buf.plane_mut(ch) {
                for (out, frame) in plane
                    .iter_mut()
                    .zip(self.interleaved.chunks_exact(self.channels))
                {
                    *out = frame[ch] * self.gain;
                }
            }
        }
        let skip = self.skip_left.min(frames);
        self.skip_left -= skip;
        let start = (packet.trim_start.get() as usize).max(skip);
        self.buf.trim(start, packet.trim_end.get() as usize);
        Ok(())
    }
}

impl AudioDecoder for OpusDecoder {
    fn reset(&mut self) {
        self.decoder.reset();
        // After a seek the stream no longer starts at its first sample: no pre-skip to drop.
        self.started = true;
        self.skip_left = 0;
    }

    fn codec_info(&self) -> &CodecInfo {
        &SUPPORTED[0].info
    }

    fn codec_params(&self) -> &AudioCodecParameters {
        &self.params
    }

    fn decode_ref(&mut self, packet: &PacketRef<'_>) -> Result<GenericAudioBufferRef<'_>> {
        match self.decode_packet(packet) {
            Ok(()) => Ok(self.buf.as_generic_audio_buffer_ref()),
            Err(e) => {
                // The trait's contract: nothing from a failed packet stays in the buffer.
                self.buf.clear();
                Err(e)
            }
        }
    }

    fn finalize(&mut self) -> FinalizeResult {
        FinalizeResult::default()
    }

    fn last_decoded(&self) -> GenericAudioBufferRef<'_> {
        self.buf.as_generic_audio_buffer_ref()
    }
}

impl RegisterableAudioDecoder for OpusDecoder {
    fn try_registry_new(
        params: &AudioCodecParameters,
        _opts: &AudioDecoderOptions,
    ) -> Result<Box<dyn AudioDecoder>> {
        Ok(Box::new(Self::try_new(params)?))
    }

    fn supported_codecs() -> &'static [SupportedAudioCodec] {
        SUPPORTED
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An OpusHead as RFC 7845 section 5.1 lays it out.
    fn head(channels: u8, pre_skip: u16, gain: i16, family: u8, rest: &[u8]) -> Vec<u8> {
        let mut bytes = b"OpusHead".to_vec();
        bytes.push(1);
        bytes.push(channels);
        bytes.extend_from_slice(&pre_skip.to_le_bytes());
        bytes.extend_from_slice(&48_000u32.to_le_bytes());
        bytes.extend_from_slice(&gain.to_le_bytes());
        bytes.push(family);
        bytes.extend_from_slice(rest);
        bytes
    }

    #[test]
    fn opus_head_fields_are_read_as_rfc_7845_lays_them_out() {
        let parsed = OpusHead::parse(&head(2, 312, -512, 0, &[])).unwrap();
        assert_eq!(
            parsed,
            OpusHead {
                channels: 2,
                pre_skip: 312,
                gain_db: -2.0,
                streams: 1,
                coupled: 1,
                mapping: vec![0, 1],
            }
        );
        // Family 1 (5.1 surround): 4 streams, 2 of them coupled, the Vorbis channel order.
        let parsed = OpusHead::parse(&head(6, 0, 0, 1, &[4, 2, 0, 4, 1, 2, 3, 5])).unwrap();
        assert_eq!((parsed.streams, parsed.coupled), (4, 2));
        assert_eq!(parsed.mapping, vec![0, 4, 1, 2, 3, 5]);
    }

    #[test]
    fn bad_opus_heads_are_refused() {
        let good = head(1, 312, 0, 0, &[]);
        for cut in 0..good.len() {
            assert!(OpusHead::parse(&good[..cut]).is_err(), "cut at {cut}");
        }
        assert!(OpusHead::parse(&head(0, 0, 0, 0, &[])).is_err());
        assert!(OpusHead::parse(&head(3, 0, 0, 0, &[])).is_err());
        // Family 1 without its mapping table.
        assert!(OpusHead::parse(&head(6, 0, 0, 1, &[4, 2, 0])).is_err());
        let mut wrong_magic = good.clone();
        wrong_magic[0] = b'o';
        assert!(OpusHead::parse(&wrong_magic).is_err());
        let mut version_16 = good;
        version_16[8] = 16;
        assert!(OpusHead::parse(&version_16).is_err());
    }
}
