//! Every container and codec of the README's format table, decoded from the committed speech
//! sentence as ffmpeg wrote it (fixtures/formats, made by scripts/make_format_fixtures.sh), against
//! the WAV that fixture was made from.
//!
//! The references are independent of the code under test: lossless formats must give the WAV's
//! samples bit for bit; lossy ones are held to what ffmpeg's decoders (libopus for Opus) give on the
//! same file, measured by the script with the same alignment and SNR (fixtures/formats/
//! ffmpeg_reference.json).

use std::path::{Path, PathBuf};

use emoface::audio::{self, AudioError, SAMPLE_RATE, Speech};

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(rel)
}

fn load(rel: &str) -> Speech {
    audio::load(&fixture(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// What ffmpeg decoded from a fixture, from ffmpeg_reference.json.
struct Reference {
    source: String,
    rate: u32,
    samples: usize,
    lag: isize,
    snr_db: Option<f64>,
}

fn reference(name: &str) -> Reference {
    let text = std::fs::read_to_string(fixture("formats/ffmpeg_reference.json")).unwrap();
    let all: serde_json::Value = serde_json::from_str(&text).unwrap();
    let r = &all[name];
    Reference {
        source: r["source"].as_str().unwrap().to_string(),
        rate: r["rate"].as_u64().unwrap() as u32,
        samples: r["samples"].as_u64().unwrap() as usize,
        lag: r["lag_16k"].as_i64().unwrap() as isize,
        snr_db: r["snr_db"].as_f64(),
    }
}

/// SNR (dB) of `y[i + lag]` against `x[i]`, 200 + 2000 samples off the start as the script measures.
fn snr_at(x: &[f32], y: &[f32], lag: isize) -> f64 {
    let (edge, max_lag) = (200isize, 2000isize);
    let n = x.len() as isize - 2 * edge - 2 * max_lag;
    let start = edge + max_lag;
    let (mut signal, mut error) = (0.0f64, 0.0f64);
    for i in start..start + n {
        let a = f64::from(x[i as usize]);
        let b = y.get((i + lag) as usize).map_or(0.0, |&v| f64::from(v));
        signal += a * a;
        error += (a - b) * (a - b);
    }
    10.0 * (signal / error).log10()
}

/// The lag (within 50 samples of `around`) that maximises the SNR, and that SNR.
fn best_alignment(x: &[f32], y: &[f32], around: isize) -> (isize, f64) {
    (around - 50..=around + 50)
        .map(|lag| (lag, snr_at(x, y, lag)))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap()
}

/// How a fixture's decoded length relates to its source WAV's.
#[derive(Clone, Copy, Debug)]
enum Length {
    /// Exactly the WAV's: lossless, or a container that records the encoder's delay and padding to
    /// the sample (Ogg's pre-skip and granule positions).
    Same,
    /// An MP4 edit list: exact at the start; its duration is in the movie's time scale (1 ms from
    /// ffmpeg), so up to 1 ms (16 samples) short at the end.
    EditList,
    /// No record of the encoder's delay and padding (AAC in Matroska, MPEG layer I/II streams): all
    /// that was encoded, as ffmpeg decodes it too.
    AsFfmpeg,
    /// Matroska's DiscardPadding, which symphonia 0.6 does not read: the start is exact (the
    /// OpusHead's pre-skip), the end up to one 20 ms Opus packet (320 samples) long.
    UpToOnePacketLong,
}

const LOSSLESS: [&str; 4] = [
    "speech_16k.aiff",
    "speech_16k_sowt.aifc",
    "speech_16k_alac.m4a",
    "speech_16k_alac.caf",
];

const LOSSY: [(&str, Length); 8] = [
    ("speech_48k_aac.m4a", Length::EditList),
    ("speech_48k_aac_video.mov", Length::EditList),
    ("speech_48k_aac_video.mp4", Length::EditList),
    ("speech_48k_aac_video.mkv", Length::AsFfmpeg),
    ("speech_48k_opus_video.webm", Length::UpToOnePacketLong),
    ("speech_48k.opus", Length::Same),
    ("speech_48k.mp2", Length::AsFfmpeg),
    ("speech_48k.mp1", Length::AsFfmpeg),
];

#[test]
fn lossless_formats_decode_to_the_wav_bit_for_bit() {
    let wav = load("speech/speech_16k.wav");
    for name in LOSSLESS {
        assert_eq!(reference(name).source, "speech_16k.wav");
        let speech = load(&format!("formats/{name}"));
        assert!(speech.samples() == wav.samples(), "{name}");
        assert_eq!(speech.frame_count(), wav.frame_count(), "{name}");
    }
}

#[test]
fn lossy_formats_match_the_wav_as_closely_as_ffmpeg_decodes_them() {
    let wav = load("speech/speech_48k.wav");
    let n = wav.samples().len();
    for (name, length) in LOSSY {
        let r = reference(name);
        assert_eq!(r.source, "speech_48k.wav", "{name}");
        let speech = load(&format!("formats/{name}"));
        let got = speech.samples().len();
        match length {
            Length::Same => assert_eq!(got, n, "{name}"),
            Length::EditList => assert!((n - 16..=n).contains(&got), "{name}: {got} vs {n}"),
            Length::AsFfmpeg => {
                // ffmpeg's sample count at the stream's rate, through our resampler's length rule.
                let expected = (r.samples as f64 * f64::from(SAMPLE_RATE) / f64::from(r.rate))
                    .round() as usize;
                assert_eq!(got, expected, "{name}");
            }
            Length::UpToOnePacketLong => assert!((n..=n + 320).contains(&got), "{name}: {got}"),
        }
        if matches!(length, Length::Same | Length::EditList) {
            assert_eq!(speech.frame_count(), wav.frame_count(), "{name}");
        }
        // The codec's error is what ffmpeg's decoder leaves on the same file. Both lengths are
        // brought to 16 kHz by different resamplers (ffmpeg's there, ours here), whose filters
        // differ near 8 kHz: MP1 and MP2, where the two decoders agree to 82 dB, measure
        // 0.16-0.2 dB apart, hence 0.5 dB.
        let (lag, snr) = best_alignment(wav.samples(), speech.samples(), r.lag);
        let want = r.snr_db.unwrap();
        assert_eq!(
            lag, r.lag,
            "{name}: best alignment at lag {lag}, ffmpeg's at {}",
            r.lag
        );
        assert!(
            snr > want - 0.5,
            "{name}: SNR {snr:.2} dB, ffmpeg's decode {want:.2} dB"
        );
    }
}

#[test]
fn opus_is_in_time_and_at_its_level() {
    // ffmpeg's lavfi sine: 440 Hz at amplitude 1/8, phase 0 at t = 0, Ogg Opus at 24 kb/s. libopus
    // (ffmpeg -c:a libopus) decodes it with the tone at phase 0.127 rad: 2.2 samples at 48 kHz early
    // after the 312-sample pre-skip. One 16 kHz sample of shift turns the phase by 0.17 rad; the
    // pre-skip dropped twice, or not at all, by 0.88 rad.
    let speech = load("audio/tone_48k.opus");
    let x = speech.samples();
    assert_eq!(x.len(), 8000);
    let w = 2.0 * std::f64::consts::PI * 440.0 / 16000.0;
    let (mut s, mut c) = (0.0, 0.0);
    for (i, &v) in x.iter().enumerate().take(6400).skip(1600) {
        s += f64::from(v) * (w * i as f64).sin();
        c += f64::from(v) * (w * i as f64).cos();
    }
    let (a, b) = (2.0 * s / 4800.0, 2.0 * c / 4800.0);
    let (amplitude, phase) = (a.hypot(b), b.atan2(a));
    assert!((amplitude - 0.125).abs() < 0.005, "amplitude {amplitude}");
    assert!((phase - 0.127).abs() < 0.02, "phase {phase}");
}

/// One line, no trailing period, naming the file when there is one.
fn assert_clear(e: &AudioError, file: Option<&str>) {
    let msg = e.to_string();
    assert!(!msg.contains('\n') && !msg.ends_with('.'), "{msg:?}");
    if let Some(file) = file {
        assert!(msg.contains(file), "{msg:?} does not name {file}");
    }
}

#[test]
fn a_file_of_video_only_is_refused_as_having_no_audio() {
    for name in ["video_only.mp4", "video_only.webm"] {
        let e = audio::load(&fixture(&format!("formats/{name}"))).unwrap_err();
        assert!(
            matches!(e, AudioError::NoAudioTrack { .. }),
            "{name}: {e:?}"
        );
        assert_clear(&e, Some(name));
    }
}

#[test]
fn a_codec_without_a_decoder_is_named() {
    let e = audio::load(&fixture("formats/tone_ac3.mka")).unwrap_err();
    assert!(matches!(e, AudioError::UnsupportedFormat { .. }), "{e:?}");
    assert!(e.to_string().contains("AC-3"), "{e}");
    assert_clear(&e, Some("tone_ac3.mka"));
}

fn every_fixture() -> impl Iterator<Item = &'static str> {
    LOSSLESS
        .into_iter()
        .chain(LOSSY.iter().map(|(name, _)| *name))
}

#[test]
fn cut_short_every_format_gives_its_audio_so_far_or_a_clear_error() {
    for name in every_fixture() {
        let path = fixture(&format!("formats/{name}"));
        let bytes = std::fs::read(&path).unwrap();
        let full = load(&format!("formats/{name}")).samples().len();
        let cuts = [1, 8, 16, 64, 200, 1000]
            .into_iter()
            .chain((1..8).map(|k| bytes.len() * k / 8));
        for cut in cuts {
            let dir = tempfile::tempdir().unwrap();
            let cut_path = dir.path().join(name);
            std::fs::write(&cut_path, &bytes[..cut]).unwrap();
            match audio::load(&cut_path) {
                // No more than the whole file holds, and nothing from a headers-only stub.
                Ok(speech) => {
                    assert!(cut > 200, "{name} cut to {cut} bytes decodes");
                    assert!(speech.samples().len() <= full, "{name} cut to {cut} bytes");
                }
                Err(e) => {
                    assert!(
                        matches!(
                            e,
                            AudioError::CorruptHeader { .. }
                                | AudioError::UnsupportedFormat { .. }
                                | AudioError::Decode { .. }
                                | AudioError::TooShort { .. }
                        ),
                        "{name} cut to {cut} bytes: {e:?}"
                    );
                    assert_clear(&e, Some(name));
                }
            }
        }
    }
}

#[test]
fn a_cut_after_the_index_keeps_the_audio_that_is_there() {
    // Streams with no index to lose decode to the part that is in the file.
    for name in ["speech_48k.mp1", "speech_48k.mp2"] {
        let bytes = std::fs::read(fixture(&format!("formats/{name}"))).unwrap();
        let full = audio::decode(bytes.clone(), None).unwrap().samples().len();
        let half = audio::decode(bytes[..bytes.len() / 2].to_vec(), None).unwrap();
        let ratio = half.samples().len() as f64 / full as f64;
        assert!((0.49..=0.51).contains(&ratio), "{name}: {ratio}");
    }
    // An MP4 whose index (moov) comes after the audio, cut before it: said plainly.
    let bytes = std::fs::read(fixture("formats/speech_48k_aac.m4a")).unwrap();
    let e = audio::decode(bytes[..bytes.len() / 2].to_vec(), Some("m4a")).unwrap_err();
    assert!(matches!(e, AudioError::CorruptHeader { .. }), "{e:?}");
    assert!(e.to_string().contains("cut short"), "{e}");
}

#[test]
fn damaged_files_of_every_format_never_panic() {
    // Bytes overwritten at random (fixed seed), most near the start where the headers are. Each
    // must give Ok or a clear Err; a panic escaping the library fails the test.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for name in every_fixture() {
        let original = std::fs::read(fixture(&format!("formats/{name}"))).unwrap();
        for round in 0..24 {
            let mut bytes = original.clone();
            let span = if round % 2 == 0 { 512 } else { bytes.len() };
            for _ in 0..8 {
                let at = (next() as usize) % span.min(bytes.len());
                bytes[at] = next() as u8;
            }
            if let Err(e) = audio::decode(bytes, None) {
                assert_clear(&e, None);
            }
        }
    }
}
