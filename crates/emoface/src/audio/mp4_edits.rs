//! MP4/M4A/MOV edit lists, which symphonia 0.6's isomp4 reader does not apply.
//!
//! An AAC track starts with the encoder's priming (1024 samples from ffmpeg, 2112 from Apple's
//! encoders) and ends with padding; the track's edit list (`moov/trak/edts/elst`, ISO/IEC 14496-12
//! section 8.6.6) says which span of the decoded samples is the recording. Without it every phone
//! memo and video take would start 21-44 ms late and run up to two animation frames long.
//!
//! Only the edit lists recorders write are applied: optional empty edits (the track starts later
//! than the movie: silence) followed by one edit at normal rate. Anything else (several spans, a
//! different rate) leaves the track as decoded.

use std::collections::HashMap;
use std::io::SeekFrom;

use symphonia::core::io::MediaSource;

/// A moov box larger than this is not read (real ones are kilobytes; a long take's index a few MB).
const MAX_MOOV_BYTES: u64 = 64 << 20;

/// The span of one track's decoded samples that its edit list presents.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Edit {
    /// Silence before the track starts, in the movie's time scale.
    delay: u64,
    /// Where the presented span starts, in the track's (media) time scale.
    media_time: u64,
    /// How long it lasts, in the movie's time scale; 0 for "to the end".
    duration: u64,
    movie_scale: u32,
    media_scale: u32,
}

impl Edit {
    /// The span in frames of a track decoded at `rate` Hz, to apply as the samples arrive.
    pub(super) fn window(&self, rate: u32) -> Window {
        let frames = |t: u64, scale: u32| {
            (u128::from(t) * u128::from(rate) / u128::from(scale)).min(u128::from(u64::MAX)) as u64
        };
        Window {
            skip: frames(self.media_time, self.media_scale),
            left: (self.duration > 0).then(|| frames(self.duration, self.movie_scale)),
            delay: frames(self.delay, self.movie_scale),
        }
    }
}

/// An edit's span in frames at the decoded rate: the priming to drop, how much to keep, and the
/// silence to put before it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Window {
    /// Frames still to drop before the presented span.
    skip: u64,
    /// Frames of the span still to keep; `None` to the end.
    left: Option<u64>,
    /// Frames of silence before the span (empty edits).
    delay: u64,
}

impl Window {
    /// Of the next `n` decoded frames, the ones presented (a range within them).
    pub(super) fn take(&mut self, n: usize) -> std::ops::Range<usize> {
        let n = n as u64;
        let start = self.skip.min(n);
        self.skip -= start;
        let mut end = n;
        if let Some(left) = &mut self.left {
            end = start + (*left).min(n - start);
            *left -= end - start;
        }
        start as usize..end as usize
    }

    /// Frames of silence to put first when `kept` frames were presented: none when the delay is
    /// longer than the audio itself, which is not a recording's (left out rather than allocated).
    pub(super) fn delay(&self, kept: u64) -> u64 {
        if self.delay <= kept { self.delay } else { 0 }
    }
}

/// The edits of every track that has a usable edit list, by track id (symphonia's track ids are
/// the `tkhd` ids). Empty for anything that is not an ISO media file, or whose boxes do not parse;
/// the source is left at its start either way.
pub(super) fn read(source: &mut dyn MediaSource) -> HashMap<u32, Edit> {
    let edits = find_moov(source).map(|moov| parse_moov(&moov));
    // A source that cannot seek back fails again in the probe, which reports it.
    let _ = source.seek(SeekFrom::Start(0));
    edits.unwrap_or_default()
}

/// The body of the top-level `moov` box, if the file is an ISO media file with one.
fn find_moov(source: &mut dyn MediaSource) -> Option<Vec<u8>> {
    let mut at = 0u64;
    for index in 0.. {
        source.seek(SeekFrom::Start(at)).ok()?;
        let mut header = [0u8; 16];
        source.read_exact(&mut header[..8]).ok()?;
        let kind: [u8; 4] = header[4..8].try_into().ok()?;
        // The first box of an MP4 is ftyp; old QuickTime files may open with others.
        if index == 0 && ![b"ftyp", b"moov", b"mdat", b"free", b"skip", b"wide"].contains(&&kind) {
            return None;
        }
        let (size, header_len) = match u32::from_be_bytes(header[..4].try_into().ok()?) {
            1 => {
                source.read_exact(&mut header[8..]).ok()?;
                (u64::from_be_bytes(header[8..].try_into().ok()?), 16)
            }
            size => (u64::from(size), 8),
        };
        // Size 0 (to the end of the file) or too small to hold its own header: nothing further.
        if size < header_len {
            return None;
        }
        if &kind == b"moov" {
            let body = size - header_len;
            if body > MAX_MOOV_BYTES {
                return None;
            }
            let mut moov = vec![0u8; body as usize];
            source.read_exact(&mut moov).ok()?;
            return Some(moov);
        }
        at = at.checked_add(size)?;
    }
    None
}

/// The boxes directly inside `body`, as (type, contents); stops at the first malformed one.
fn boxes(body: &[u8]) -> impl Iterator<Item = (&[u8], &[u8])> {
    let mut rest = body;
    std::iter::from_fn(move || {
        let size = u32::from_be_bytes(rest.get(..4)?.try_into().ok()?) as usize;
        let kind = rest.get(4..8)?;
        let (header, size) = match size {
            1 => (
                16,
                usize::try_from(u64::from_be_bytes(rest.get(8..16)?.try_into().ok()?)).ok()?,
            ),
            0 => (8, rest.len()),
            size => (8, size),
        };
        let contents = rest.get(header..size)?;
        rest = &rest[size..];
        Some((kind, contents))
    })
}

fn child<'a>(body: &'a [u8], kind: &[u8]) -> Option<&'a [u8]> {
    boxes(body).find(|(k, _)| *k == kind).map(|(_, c)| c)
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_be_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_be_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// The time scale of an `mvhd` or `mdhd` box (both: version, flags, times, then the scale).
fn time_scale(full_box: &[u8]) -> Option<u32> {
    let at = if *full_box.first()? == 1 { 20 } else { 12 };
    u32_at(full_box, at).filter(|&scale| scale > 0)
}

fn parse_moov(moov: &[u8]) -> HashMap<u32, Edit> {
    let Some(movie_scale) = child(moov, b"mvhd").and_then(time_scale) else {
        return HashMap::new();
    };
    boxes(moov)
        .filter(|(kind, _)| *kind == b"trak")
        .filter_map(|(_, trak)| {
            let tkhd = child(trak, b"tkhd")?;
            let id = u32_at(tkhd, if *tkhd.first()? == 1 { 20 } else { 12 })?;
            let media_scale = child(trak, b"mdia")
                .and_then(|mdia| child(mdia, b"mdhd"))
                .and_then(time_scale)?;
            let elst = child(trak, b"edts").and_then(|edts| child(edts, b"elst"))?;
            let edit = parse_elst(elst, movie_scale, media_scale)?;
            Some((id, edit))
        })
        .collect()
}

fn parse_elst(elst: &[u8], movie_scale: u32, media_scale: u32) -> Option<Edit> {
    let wide = *elst.first()? == 1;
    let count = u32_at(elst, 4)? as usize;
    let entry_len = if wide { 20 } else { 12 };
    let mut delay = 0u64;
    for i in 0..count {
        let at = 8 + i * entry_len;
        let (duration, media_time, rate) = if wide {
            let rate = u32_at(elst, at + 16)?;
            (u64_at(elst, at)?, u64_at(elst, at + 8)? as i64, rate)
        } else {
            let rate = u32_at(elst, at + 8)?;
            (
                u64::from(u32_at(elst, at)?),
                i64::from(u32_at(elst, at + 4)? as i32),
                rate,
            )
        };
        match media_time {
            // An empty edit: the movie runs this long before the track starts.
            -1 => delay = delay.checked_add(duration)?,
            // The one span, at rate 1.0 (16.16 fixed point), and nothing after it.
            start if start >= 0 && rate == 0x0001_0000 && i + 1 == count => {
                return Some(Edit {
                    delay,
                    media_time: start as u64,
                    duration,
                    movie_scale,
                    media_scale,
                });
            }
            _ => return None,
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn edit(delay: u64, media_time: u64, duration: u64) -> Edit {
        Edit {
            delay,
            media_time,
            duration,
            movie_scale: 1000,
            media_scale: 48_000,
        }
    }

    /// `mono` through the edit's window in packets of 1000 frames, as the decoder's sink applies it.
    fn apply(edit: Edit, mono: &mut Vec<f32>, rate: u32) {
        let mut window = edit.window(rate);
        let mut kept: Vec<f32> = mono
            .chunks(1000)
            .flat_map(|packet| packet[window.take(packet.len())].to_vec())
            .collect();
        let delay = window.delay(kept.len() as u64) as usize;
        kept.splice(0..0, std::iter::repeat_n(0.0, delay));
        *mono = kept;
    }

    #[test]
    fn an_edit_keeps_its_span_after_the_priming() {
        // ffmpeg's AAC: 1024 samples of priming, then 4634 ms (movie time scale 1000).
        let mut mono: Vec<f32> = (0..224_256).map(|i| i as f32).collect();
        apply(edit(0, 1024, 4634), &mut mono, 48_000);
        assert_eq!(mono.len(), 222_432);
        assert_eq!(mono[0], 1024.0);
        // "To the end".
        let mut mono: Vec<f32> = (0..5000).map(|i| i as f32).collect();
        apply(edit(0, 2112, 0), &mut mono, 48_000);
        assert_eq!((mono.len(), mono[0]), (2888, 2112.0));
        // 10 ms of movie before the track starts: 480 samples of silence first.
        let mut mono = vec![1.0f32; 48_000];
        apply(edit(10, 0, 0), &mut mono, 48_000);
        assert_eq!(mono.len(), 48_480);
        assert!(mono[..480].iter().all(|&v| v == 0.0) && mono[480] == 1.0);
        // Media time past the end, and a delay longer than what is left: nothing is invented.
        let mut mono = vec![1.0f32; 100];
        apply(edit(1_000_000_000, 1_000_000, 0), &mut mono, 48_000);
        assert!(mono.is_empty());
    }

    fn elst(entries: &[(u32, i32, u32)]) -> Vec<u8> {
        let mut b = vec![0, 0, 0, 0];
        b.extend_from_slice(&(entries.len() as u32).to_be_bytes());
        for &(duration, media_time, rate) in entries {
            b.extend_from_slice(&duration.to_be_bytes());
            b.extend_from_slice(&media_time.to_be_bytes());
            b.extend_from_slice(&rate.to_be_bytes());
        }
        b
    }

    #[test]
    fn only_the_edit_lists_recorders_write_are_used() {
        let one = elst(&[(4634, 1024, 0x1_0000)]);
        assert_eq!(parse_elst(&one, 1000, 48_000), Some(edit(0, 1024, 4634)));
        let delayed = elst(&[(10, -1, 0x1_0000), (4634, 0, 0x1_0000)]);
        assert_eq!(parse_elst(&delayed, 1000, 48_000), Some(edit(10, 0, 4634)));
        // Two spans, half speed, nothing but an empty edit, a count past the data.
        for bad in [
            elst(&[(100, 0, 0x1_0000), (100, 500, 0x1_0000)]),
            elst(&[(100, 0, 0x8000)]),
            elst(&[(100, -1, 0x1_0000)]),
            elst(&[]),
        ] {
            assert_eq!(parse_elst(&bad, 1000, 48_000), None);
        }
        let mut cut = one.clone();
        cut[7] = 2;
        assert_eq!(parse_elst(&cut, 1000, 48_000), None);
    }

    #[test]
    fn files_that_are_not_mp4_have_no_edits_and_stay_at_their_start() {
        for bytes in [b"RIFF\x24\0\0\0WAVEfmt ".to_vec(), vec![0; 3], Vec::new()] {
            let mut source = std::io::Cursor::new(bytes);
            assert!(read(&mut source).is_empty());
            assert_eq!(source.position(), 0);
        }
    }
}
