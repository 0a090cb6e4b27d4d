//! Raw little-endian PCM as it arrives (a WebSocket's messages, a pipe's reads): pieces of any
//! size, a sample split between two pieces kept for the next. The samples are not checked here;
//! [`crate::live::LiveStream::push`] refuses non-finite or out-of-range ones.

/// How the samples are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PcmEncoding {
    /// Signed 16-bit integers, scaled to [-1, 1).
    S16,
    /// 32-bit floats, taken as they are.
    F32,
}

impl PcmEncoding {
    /// Bytes a sample.
    pub fn width(self) -> usize {
        match self {
            PcmEncoding::S16 => 2,
            PcmEncoding::F32 => 4,
        }
    }
}

/// Turns bytes into samples, keeping a partial sample between calls.
#[derive(Clone, Debug)]
pub struct PcmDecoder {
    encoding: PcmEncoding,
    pending: Vec<u8>,
}

impl PcmDecoder {
    /// A decoder of `encoding` with nothing pending.
    pub fn new(encoding: PcmEncoding) -> Self {
        Self {
            encoding,
            pending: Vec::new(),
        }
    }

    /// The samples that `bytes`, after whatever was left over, complete.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<f32> {
        self.pending.extend_from_slice(bytes);
        let width = self.encoding.width();
        let whole = self.pending.len() / width * width;
        let samples = self.pending[..whole]
            .chunks_exact(width)
            .map(|b| match self.encoding {
                PcmEncoding::S16 => f32::from(i16::from_le_bytes([b[0], b[1]])) / 32768.0,
                PcmEncoding::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            })
            .collect();
        self.pending.drain(..whole);
        samples
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sample_split_between_pieces_is_joined() {
        let mut s16 = PcmDecoder::new(PcmEncoding::S16);
        // -16384 is 0x_C000: low byte first.
        assert_eq!(s16.push(&[0x00]), Vec::<f32>::new());
        assert_eq!(s16.push(&[0xC0, 0xFF]), vec![-0.5]);
        assert_eq!(s16.push(&[0x7F]), vec![32767.0 / 32768.0]);
        let mut f32s = PcmDecoder::new(PcmEncoding::F32);
        let bytes = 0.25f32.to_le_bytes();
        assert!(f32s.push(&bytes[..3]).is_empty());
        assert_eq!(f32s.push(&bytes[3..]), vec![0.25]);
    }
}
