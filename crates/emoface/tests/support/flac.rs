//! FLAC files of constant blocks, written by the format's specification (RFC 9639): a few bytes per
//! 65535 samples, so that kilobytes declare and hold hours of audio. Tests and the load bench use
//! them as decompression bombs; `tests/fuzz/corpus/audio/README.md` says how one was checked
//! against libsndfile.

/// Mono 16-bit FLAC at `rate` Hz holding `samples` samples of `value`, in blocks of `block`
/// samples (16 to 65535). `declared` is the total the header states (0: unknown).
pub fn constant_flac(rate: u32, samples: u64, value: i16, block: u16, declared: u64) -> Vec<u8> {
    assert!(block >= 16 && rate > 0 && rate < (1 << 20));
    let mut out = b"fLaC".to_vec();
    // STREAMINFO, the last metadata block.
    let mut info = Bits::default();
    info.put(u64::from(block), 16);
    info.put(u64::from(block), 16);
    info.put(0, 24);
    info.put(0, 24);
    info.put(u64::from(rate), 20);
    info.put(0, 3); // one channel
    info.put(15, 5); // 16 bits per sample
    info.put(declared, 36);
    info.put(0, 64); // MD5 unknown
    info.put(0, 64);
    let info = info.bytes();
    out.extend_from_slice(&[0x80, 0, 0, info.len() as u8]);
    out.extend_from_slice(&info);
    let mut left = samples;
    let mut number = 0u64;
    while left > 0 {
        let n = left.min(u64::from(block));
        out.extend_from_slice(&frame(number, n as u16, value));
        left -= n;
        number += 1;
    }
    out
}

/// One frame of `n` samples of `value`, fixed block size, numbered `number`.
fn frame(number: u64, n: u16, value: i16) -> Vec<u8> {
    let mut head = Bits::default();
    head.put(0b11_1111_1111_1110, 14); // sync
    head.put(0, 1);
    head.put(0, 1); // fixed block size
    head.put(0b0111, 4); // block size - 1 in 16 bits after the number
    head.put(0b0000, 4); // rate from STREAMINFO
    head.put(0b0000, 4); // mono
    head.put(0b000, 3); // sample size from STREAMINFO
    head.put(0, 1);
    let mut bytes = head.bytes();
    bytes.extend_from_slice(&utf8_number(number));
    bytes.extend_from_slice(&(n - 1).to_be_bytes());
    bytes.push(crc8(&bytes));
    // The constant subframe: zero bit, type 000000, no wasted bits, then the value.
    bytes.push(0);
    bytes.extend_from_slice(&value.to_be_bytes());
    let crc = crc16(&bytes);
    bytes.extend_from_slice(&crc.to_be_bytes());
    bytes
}

/// The frame number in FLAC's UTF-8-like code (up to 36 bits in 7 bytes).
fn utf8_number(n: u64) -> Vec<u8> {
    if n < 0x80 {
        return vec![n as u8];
    }
    let len = (2..=7u32)
        .find(|&len| n < 1 << ((7 - len) + 6 * (len - 1)))
        .expect("a frame number of at most 36 bits");
    let lead = (0xffu16 << (8 - len)) as u8;
    let mut out = vec![lead | (n >> (6 * (len - 1))) as u8];
    out.extend(
        (0..len - 1)
            .rev()
            .map(|i| 0x80 | ((n >> (6 * i)) & 0x3f) as u8),
    );
    out
}

fn crc8(data: &[u8]) -> u8 {
    data.iter().fold(0u8, |mut crc, &b| {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x07
            } else {
                crc << 1
            };
        }
        crc
    })
}

fn crc16(data: &[u8]) -> u16 {
    data.iter().fold(0u16, |mut crc, &b| {
        crc ^= u16::from(b) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x8005
            } else {
                crc << 1
            };
        }
        crc
    })
}

/// Big-endian bit writer.
#[derive(Default)]
struct Bits {
    bytes: Vec<u8>,
    used: u32,
}

impl Bits {
    fn put(&mut self, value: u64, width: u32) {
        for i in (0..width).rev() {
            if self.used == 0 {
                self.bytes.push(0);
            }
            let bit = ((value >> i) & 1) as u8;
            let last = self.bytes.len() - 1;
            self.bytes[last] |= bit << (7 - self.used);
            self.used = (self.used + 1) % 8;
        }
    }

    fn bytes(self) -> Vec<u8> {
        self.bytes
    }
}
