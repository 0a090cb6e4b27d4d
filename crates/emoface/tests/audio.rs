//! The audio input stage against committed fixtures (made by scripts/make_audio_fixtures.sh).
//!
//! References are computed independently of the code under test: PCM is read here with a minimal
//! RIFF walk, tones are compared with analytic sines, normalisation with numpy's values.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use emoface::audio::{
    self, AudioError, LIVE_BLOCK_OUT, MIN_SAMPLES, SAMPLE_RATE, Speech, StreamResampler,
    frame_count, normalise, resample_to_16k,
};

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(rel)
}

fn load(rel: &str) -> Speech {
    audio::load(&fixture(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

fn load_err(rel: &str) -> AudioError {
    match audio::load(&fixture(rel)) {
        Ok(s) => panic!(
            "{rel}: decoded {} samples, expected an error",
            s.samples().len()
        ),
        Err(e) => e,
    }
}

/// What the tests need from a WAV file, read without the library.
struct Wav {
    format_tag: u16,
    channels: usize,
    rate: u32,
    bits: u16,
    /// The data chunk, cut to what the file really holds.
    data: Vec<u8>,
    fact_frames: Option<u32>,
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn read_wav(rel: &str) -> Wav {
    let bytes = std::fs::read(fixture(rel)).unwrap();
    assert_eq!(&bytes[0..4], b"RIFF");
    assert_eq!(&bytes[8..12], b"WAVE");
    let mut at = 12;
    let (mut fmt, mut data, mut fact_frames) = (None, None, None);
    while at + 8 <= bytes.len() {
        let id = &bytes[at..at + 4];
        let size = u32_at(&bytes, at + 4) as usize;
        let body = &bytes[at + 8..(at + 8 + size).min(bytes.len())];
        match id {
            b"fmt " => {
                let mut tag = u16_at(body, 0);
                if tag == 0xFFFE {
                    // WAVE_FORMAT_EXTENSIBLE: the real tag opens the sub-format GUID.
                    tag = u16_at(body, 24);
                }
                fmt = Some((
                    tag,
                    usize::from(u16_at(body, 2)),
                    u32_at(body, 4),
                    u16_at(body, 14),
                ));
            }
            b"fact" => fact_frames = Some(u32_at(body, 0)),
            b"data" => data = Some(body.to_vec()),
            _ => {}
        }
        at += 8 + size + size % 2;
    }
    let (format_tag, channels, rate, bits) = fmt.expect("fmt chunk");
    Wav {
        format_tag,
        channels,
        rate,
        bits,
        data: data.expect("data chunk"),
        fact_frames,
    }
}

/// Interleaved s16 PCM as f32 the usual way, x / 32768 (whole samples only).
fn s16_samples(wav: &Wav) -> Vec<f32> {
    assert_eq!((wav.format_tag, wav.bits), (1, 16));
    wav.data
        .chunks_exact(2)
        .map(|b| f32::from(i16::from_le_bytes([b[0], b[1]])) / 32768.0)
        .collect()
}

fn sine(freq: f64, amp: f64, rate: u32, n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| (amp * (2.0 * PI * freq * i as f64 / f64::from(rate)).sin()) as f32)
        .collect()
}

/// Least-squares fit of `a sin + b cos` at `freq` over `range`: (amplitude, phase, residual RMS).
fn fit_sine(x: &[f32], freq: f64, rate: u32, range: std::ops::Range<usize>) -> (f64, f64, f64) {
    let w = 2.0 * PI * freq / f64::from(rate);
    let (mut ss, mut sc, mut cc, mut xs, mut xc) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in range.clone() {
        let (s, c) = (w * i as f64).sin_cos();
        let v = f64::from(x[i]);
        ss += s * s;
        sc += s * c;
        cc += c * c;
        xs += v * s;
        xc += v * c;
    }
    let det = ss * cc - sc * sc;
    let a = (xs * cc - xc * sc) / det;
    let b = (xc * ss - xs * sc) / det;
    let residual = range
        .clone()
        .map(|i| {
            let (s, c) = (w * i as f64).sin_cos();
            (f64::from(x[i]) - a * s - b * c).powi(2)
        })
        .sum::<f64>()
        / range.len() as f64;
    (a.hypot(b), b.atan2(a), residual.sqrt())
}

fn rms(x: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = x.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    (sum / n as f64).sqrt()
}

// ---- formats ----------------------------------------------------------------------------------------

#[test]
fn every_format_decodes_to_the_440_hz_tone() {
    // (file, amplitude error allowed, relative residual allowed): lossless formats are limited by
    // their quantisation, lossy ones by the codec (LAME itself scales this tone to 0.475; ffmpeg
    // decodes the same). A wrong frequency, rate or sample conversion gives residuals near 1.
    let cases = [
        ("audio/tone_u8_44k.wav", 0.005, 0.02),
        ("audio/tone_s16_44k.wav", 0.001, 1e-3),
        ("audio/tone_s24_44k.wav", 0.001, 1e-3),
        ("audio/tone_s32_44k.wav", 0.001, 1e-3),
        ("audio/tone_f32_44k.wav", 0.001, 1e-3),
        ("audio/tone_s16_16k.wav", 0.001, 1e-3),
        ("audio/tone_44k.flac", 0.001, 1e-3),
        ("audio/tone_44k.mp3", 0.03, 0.03),
        ("audio/tone_44k.ogg", 0.03, 0.03),
        ("audio/tone_with_video_44k.ogg", 0.03, 0.03),
        ("audio/tone_adpcm_ms_44k.wav", 0.01, 0.05),
    ];
    let mut phases = Vec::new();
    for (file, max_amp_error, max_residual) in cases {
        let speech = load(file);
        let x = speech.samples();
        let expected_len = if file.contains("adpcm") {
            // ADPCM comes in whole blocks; the fact chunk counts the padded length.
            let frames = read_wav(file).fact_frames.expect("fact chunk");
            (f64::from(frames) * 16000.0 / 44100.0).round() as usize
        } else {
            8000
        };
        assert_eq!(x.len(), expected_len, "{file}: length");
        // Away from the edges, where the filters ring and the codecs fade in.
        let (amp, phase, residual) = fit_sine(x, 440.0, SAMPLE_RATE, 1600..6400);
        assert!((amp - 0.5).abs() < max_amp_error, "{file}: amplitude {amp}");
        assert!(residual / amp < max_residual, "{file}: residual {residual}");
        phases.push((file, phase));
    }
    // Every file starts the same sox tone at t = 0: equal phases mean nobody shifted it in time
    // (0.01 rad at 440 Hz is 3.6 us, a twentieth of a sample at 16 kHz).
    let reference = phases[0].1;
    for (file, phase) in phases {
        assert!(
            (phase - reference).abs() < 0.01,
            "{file}: phase {phase} vs {reference}"
        );
    }
}

#[test]
fn stereo_is_mixed_down_to_the_average_of_the_channels() {
    let wav = read_wav("audio/tone_stereo_s16_16k.wav");
    assert_eq!((wav.channels, wav.rate), (2, 16000));
    let pcm = s16_samples(&wav);
    let average: Vec<f32> = pcm.chunks_exact(2).map(|f| (f[0] + f[1]) / 2.0).collect();
    let speech = load("audio/tone_stereo_s16_16k.wav");
    assert_eq!(speech.samples(), &average[..]);
    // The channels differ (440 Hz at 0.5, 660 Hz at 0.3): both must be in the mix, at half.
    let (a440, _, _) = fit_sine(speech.samples(), 440.0, SAMPLE_RATE, 0..8000);
    let (a660, _, _) = fit_sine(speech.samples(), 660.0, SAMPLE_RATE, 0..8000);
    assert!((a440 - 0.25).abs() < 1e-3, "440 Hz at {a440}");
    assert!((a660 - 0.15).abs() < 1e-3, "660 Hz at {a660}");
}

#[test]
fn load_mono_gives_the_mono_mix_at_the_file_rate_before_resampling() {
    let wav = read_wav("audio/tone_s16_44k.wav");
    let (mono, rate) = audio::load_mono(&fixture("audio/tone_s16_44k.wav")).unwrap();
    assert_eq!(rate, 44_100);
    assert!(mono == s16_samples(&wav), "44.1 kHz samples as in the file");
    let pcm = s16_samples(&read_wav("audio/tone_stereo_s16_16k.wav"));
    let average: Vec<f32> = pcm.chunks_exact(2).map(|f| (f[0] + f[1]) / 2.0).collect();
    let (mono, rate) = audio::load_mono(&fixture("audio/tone_stereo_s16_16k.wav")).unwrap();
    assert_eq!((rate, mono), (16_000, average));
    let err = audio::load_mono(&fixture("audio/nan.wav")).unwrap_err();
    assert!(matches!(err, AudioError::NonFinite { .. }), "{err}");
    assert!(err.to_string().contains("nan.wav"), "{err}");
}

#[test]
fn sixteen_khz_input_passes_through_bit_exact() {
    for file in ["audio/tone_s16_16k.wav", "speech/speech_16k.wav"] {
        let expected = s16_samples(&read_wav(file));
        let speech = load(file);
        assert!(speech.samples() == &expected[..], "{file}");
    }
    let x = sine(440.0, 0.5, 16000, 1000);
    assert!(resample_to_16k(&x, 16000).unwrap() == x);
}

#[test]
fn the_same_speech_at_44k_and_48k_matches_the_16k_file() {
    let reference = load("speech/speech_16k.wav");
    let r = reference.samples();
    let level = rms(r.iter().map(|&v| f64::from(v)));
    for file in ["speech/speech_44k.wav", "speech/speech_48k.wav"] {
        let x = load(file);
        assert_eq!(x.samples().len(), r.len(), "{file}");
        // sox made the 16 kHz file, we resample the others: the best alignment must be lag 0.
        let diff_at = |lag: isize| {
            let diffs = (100..r.len() - 100)
                .map(|i| f64::from(x.samples()[(i as isize + lag) as usize]) - f64::from(r[i]));
            rms(diffs) / level
        };
        // What is left at lag 0 is the difference between sox's and rubato's low-pass filters.
        let at_zero = diff_at(0);
        assert!(at_zero < 0.05, "{file}: relative difference {at_zero}");
        let (before, after) = (diff_at(-1), diff_at(1));
        assert!(
            before > 5.0 * at_zero && after > 5.0 * at_zero,
            "{file}: {before} {after}"
        );
        // Equal misfit one sample either way: the two agree to about a hundredth of a sample.
        assert!((before - after).abs() < 0.01, "{file}: {before} vs {after}");
    }
}

// ---- resampling -------------------------------------------------------------------------------------

#[test]
fn resampled_sines_match_the_analytic_sine_with_no_delay() {
    for rate in [48000, 44100, 22050, 32000, 8000, 96000] {
        let n = rate as usize; // one second
        let x = sine(440.0, 0.5, rate, n);
        let y = resample_to_16k(&x, rate).unwrap();
        assert_eq!(y.len(), 16000, "{rate} Hz");
        let expected = sine(440.0, 0.5, 16000, 16000);
        // 0.1 s from each edge, where the abrupt start and end ring through the filter.
        let err = rms((1600..14400).map(|i| f64::from(y[i]) - f64::from(expected[i])));
        let relative = err / (0.5 / 2f64.sqrt());
        assert!(relative < 1e-3, "{rate} Hz: relative RMS error {relative}");
    }
}

#[test]
fn an_impulse_stays_where_it_was() {
    // 48 kHz sample 4800 is 16 kHz sample 1600; a symmetric peak there means no shift at all.
    let mut x = vec![0.0f32; 9600];
    x[4800] = 1.0;
    let y = resample_to_16k(&x, 48000).unwrap();
    let peak = (0..y.len()).max_by(|&a, &b| y[a].total_cmp(&y[b])).unwrap();
    assert_eq!(peak, 1600);
    assert!(
        (y[1599] - y[1601]).abs() < 1e-6,
        "{} vs {}",
        y[1599],
        y[1601]
    );
    // 44.1 kHz sample 4410 is 16 kHz sample 1600 too.
    let mut x = vec![0.0f32; 8820];
    x[4410] = 1.0;
    let y = resample_to_16k(&x, 44100).unwrap();
    assert!(
        (y[1599] - y[1601]).abs() < 1e-6,
        "{} vs {}",
        y[1599],
        y[1601]
    );
    assert!(y[1600] > y[1599] && y[1600] > y[1601]);
}

#[test]
fn resampled_length_is_n_times_16000_over_rate_rounded() {
    for rate in [8000u32, 11025, 22050, 32000, 44100, 44099, 48000, 96000] {
        for n in [1usize, 2, 3, 7, 100, 441, 1000, 44100, 44101, 48001] {
            let x = vec![0.1f32; n];
            let expected = (n as f64 * 16000.0 / f64::from(rate)).round() as usize;
            let got = resample_to_16k(&x, rate).unwrap().len();
            assert_eq!(got, expected, "{n} samples at {rate} Hz");
        }
    }
    assert!(resample_to_16k(&[], 44100).unwrap().is_empty());
    for rate in [0, 999, 768_001, 3_204_492_356] {
        assert!(
            matches!(
                resample_to_16k(&[0.0; 100], rate),
                Err(AudioError::Resample { rate: r, .. }) if r == rate
            ),
            "{rate} Hz"
        );
    }
}

#[test]
fn sixty_seconds_at_48k_decode_to_3600_frames() {
    // An in-memory 48 kHz s16 WAV of 60 s.
    let n = 48000 * 60;
    let mut bytes = Vec::with_capacity(44 + 2 * n);
    bytes.extend_from_slice(b"RIFF");
    bytes.extend_from_slice(&(36 + 2 * n as u32).to_le_bytes());
    bytes.extend_from_slice(b"WAVEfmt ");
    for field in [16u32, 0x0001_0001, 48000, 96000, 0x0010_0002] {
        bytes.extend_from_slice(&field.to_le_bytes());
    }
    bytes.extend_from_slice(b"data");
    bytes.extend_from_slice(&(2 * n as u32).to_le_bytes());
    for s in sine(220.0, 0.3, 48000, n) {
        bytes.extend_from_slice(&((s * 32767.0) as i16).to_le_bytes());
    }
    let speech = audio::decode(bytes, Some("wav")).unwrap();
    assert_eq!(speech.samples().len(), 16000 * 60);
    assert_eq!(speech.frame_count(), 3600);
}

/// Push `x` through a stream resampler in chunks of `chunk`, then finish.
fn stream_resample(x: &[f32], rate: u32, block: usize, chunk: usize) -> Vec<f32> {
    let mut r = StreamResampler::with_block(rate, block).unwrap();
    let mut y = Vec::new();
    for c in x.chunks(chunk) {
        y.extend(r.push(c).unwrap());
    }
    y.extend(r.finish().unwrap());
    assert!(r.finish().unwrap().is_empty());
    y
}

#[test]
fn a_stream_resamples_as_the_whole_clip_however_it_is_chunked() {
    for rate in [48000u32, 44100, 8000, 22050, 16000] {
        let x = sine(440.0, 0.5, rate, rate as usize * 3 / 2 + 17);
        let whole = resample_to_16k(&x, rate).unwrap();
        let bits = |v: &[f32]| v.iter().map(|s| s.to_bits()).collect::<Vec<_>>();
        for chunk in [1, 7, 480, 4410, x.len()] {
            let y = stream_resample(&x, rate, 1024, chunk);
            assert_eq!(bits(&y), bits(&whole), "{rate} Hz in chunks of {chunk}");
            let live = stream_resample(&x, rate, LIVE_BLOCK_OUT, chunk);
            assert_eq!(live.len(), whole.len(), "{rate} Hz live, chunks of {chunk}");
            if chunk == 7 {
                assert_eq!(
                    bits(&live),
                    bits(&stream_resample(&x, rate, LIVE_BLOCK_OUT, x.len())),
                    "{rate} Hz live"
                );
            }
        }
    }
}

#[test]
fn the_live_block_keeps_speech_band_tones_and_rejects_aliases() {
    for rate in [48000u32, 44100, 96000] {
        assert_eq!(StreamResampler::new(rate).unwrap().rate(), rate);
        for (freq, least, most) in [
            (440.0, 0.999, 1.001),
            (3000.0, 0.99, 1.01),
            (6500.0, 0.9, 1.05),
        ] {
            let x = sine(freq, 0.5, rate, rate as usize);
            let y = stream_resample(&x, rate, LIVE_BLOCK_OUT, 160);
            // No delay: the fitted phase is the input's (0), the amplitude kept.
            let (amp, phase, _) = fit_sine(&y, freq, 16000, 1600..14400);
            let gain = amp / 0.5;
            assert!(
                (least..=most).contains(&gain),
                "{rate} Hz, {freq} Hz tone: gain {gain}"
            );
            assert!(
                phase.abs() < 1e-2,
                "{rate} Hz, {freq} Hz tone: phase {phase}"
            );
        }
        // A tone above 8 kHz would fold back into the band: it must be gone.
        let x = sine(10_000.0, 0.5, rate, rate as usize);
        let y = stream_resample(&x, rate, LIVE_BLOCK_OUT, 160);
        let left = rms(y[1600..14400].iter().map(|&v| f64::from(v))) / (0.5 / 2f64.sqrt());
        assert!(
            left < 1e-3,
            "{rate} Hz: a 10 kHz tone keeps {left} of its level"
        );
    }
}

#[test]
fn a_live_stream_reports_its_latency_and_refuses_bad_use() {
    // 256 samples at 16 kHz are 768 at 48 kHz (16 ms) to fill, and the filter delays by 128.
    let r = StreamResampler::new(48000).unwrap();
    assert!((r.latency_s() - 0.024).abs() < 1e-12, "{}", r.latency_s());
    // 44.1 kHz: blocks of 2 x 160 output samples (882 in, 20 ms), delay 160.
    let r = StreamResampler::new(44100).unwrap();
    assert!((r.latency_s() - 0.03).abs() < 1e-12, "{}", r.latency_s());
    let mut r = StreamResampler::new(16000).unwrap();
    assert_eq!(r.latency_s(), 0.0);
    assert_eq!(r.push(&[0.25, -0.5]).unwrap(), vec![0.25, -0.5]);
    assert!(r.finish().unwrap().is_empty());
    assert!(matches!(r.push(&[0.0]), Err(AudioError::Resample { .. })));
    for rate in [0, 999, 768_001] {
        assert!(
            matches!(StreamResampler::new(rate), Err(AudioError::Resample { rate: r, .. }) if r == rate)
        );
    }
}

// ---- frames and normalisation ---------------------------------------------------------------------

#[test]
fn frame_count_is_floor_of_samples_times_60_over_16000() {
    assert_eq!(frame_count(0), 0);
    assert_eq!(frame_count(266), 0);
    assert_eq!(frame_count(267), 1);
    assert_eq!(frame_count(533), 1);
    assert_eq!(frame_count(534), 2);
    assert_eq!(frame_count(16000), 60);
    assert_eq!(frame_count(15999), 59);
    assert_eq!(frame_count(960_000), 3600);
    assert_eq!(frame_count(960_001), 3600);
    assert_eq!(MIN_SAMPLES, 267);
    for n in 0..50_000 {
        assert_eq!(frame_count(n), n * 3 / 800, "{n}");
    }
    let speech = load("speech/speech_16k.wav");
    let n = speech.samples().len();
    assert_eq!(speech.frame_count(), n * 60 / 16000);
    assert_eq!(speech.duration_s(), n as f64 / 16000.0);
}

#[test]
fn normalise_matches_hand_computed_values() {
    // mean 2.5, population variance (2.25 + 0.25 + 0.25 + 2.25) / 4 = 1.25,
    // so the values are +-1.5 / sqrt(1.2500001) and +-0.5 / sqrt(1.2500001).
    let y = normalise(&[1.0, 2.0, 3.0, 4.0]);
    let expected = [
        -1.341_640_732_834_245_5,
        -0.447_213_577_611_415_2,
        0.447_213_577_611_415_2,
        1.341_640_732_834_245_5,
    ];
    for (got, want) in y.iter().zip(expected) {
        assert!((f64::from(*got) - want).abs() < 1e-7, "{got} vs {want}");
    }
    // A constant has zero variance: the epsilon keeps it finite and it normalises to zeros.
    assert!(normalise(&[0.3; 1000]).iter().all(|&v| v.abs() < 1e-3));
    assert!(normalise(&[]).is_empty());
    // A large DC offset must not cost precision (a one-pass variance would lose it).
    let offset: Vec<f32> = [1.0f32, 2.0, 3.0, 4.0].iter().map(|v| v + 1000.0).collect();
    for (got, want) in normalise(&offset).iter().zip(expected) {
        assert!((f64::from(*got) - want).abs() < 1e-4, "{got} vs {want}");
    }
}

#[test]
fn normalise_matches_numpy_on_real_speech() {
    let reference: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("speech/speech_16k.normalise.json")).unwrap(),
    )
    .unwrap();
    let speech = load("speech/speech_16k.wav");
    assert_eq!(
        speech.samples().len() as u64,
        reference["samples"].as_u64().unwrap()
    );
    let y = speech.normalised();
    let mean = y.iter().map(|&v| f64::from(v)).sum::<f64>() / y.len() as f64;
    let var = y
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / y.len() as f64;
    assert!(
        mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-4,
        "{mean} {var}"
    );
    let indices = reference["indices"].as_array().unwrap();
    let values = reference["values"].as_array().unwrap();
    for (i, want) in indices.iter().zip(values) {
        let (i, want) = (i.as_u64().unwrap() as usize, want.as_f64().unwrap());
        let got = f64::from(y[i]);
        assert!(
            (got - want).abs() < 1e-5 * want.abs().max(1.0),
            "[{i}] {got} vs {want}"
        );
    }
}

// ---- bad input --------------------------------------------------------------------------------------

/// One line, no trailing period, naming the file when there is one.
fn assert_message(e: &AudioError, file: Option<&str>) {
    let msg = e.to_string();
    assert!(!msg.contains('\n') && !msg.ends_with('.'), "{msg:?}");
    if let Some(file) = file {
        assert!(msg.contains(file), "{msg:?} does not name {file}");
    }
}

#[test]
fn bad_files_give_the_expected_errors() {
    let e = load_err("audio/empty.wav");
    assert!(matches!(e, AudioError::Empty { file: Some(_) }), "{e:?}");
    assert_message(&e, Some("empty.wav"));

    let e = load_err("audio/random.bin");
    assert!(matches!(e, AudioError::UnsupportedFormat { .. }), "{e:?}");
    assert_message(&e, Some("random.bin"));

    let e = load_err("audio/truncated_header.wav");
    assert!(matches!(e, AudioError::CorruptHeader { .. }), "{e:?}");
    assert_message(&e, Some("truncated_header.wav"));

    let e = load_err("audio/zero_channels.wav");
    assert!(matches!(e, AudioError::CorruptHeader { .. }), "{e:?}");
    assert_message(&e, Some("zero_channels.wav"));

    let e = load_err("audio/nan.wav");
    match &e {
        AudioError::NonFinite {
            index,
            seconds,
            value,
            ..
        } => {
            assert_eq!(*index, 4000);
            assert_eq!(*seconds, 0.25);
            assert!(value.is_nan());
        }
        other => panic!("{other:?}"),
    }
    assert_message(&e, Some("nan.wav"));
    assert!(e.to_string().contains("0.250 s"), "{e}");

    let e = load_err("audio/too_short.wav");
    assert!(
        matches!(e, AudioError::TooShort { samples: 100, .. }),
        "{e:?}"
    );
    assert_message(&e, Some("too_short.wav"));
    assert!(e.to_string().contains("267 samples"), "{e}");

    // symphonia's Ogg reader stops in its header scan when no stream is an audio codec it knows.
    let e = load_err("audio/video_only.ogg");
    assert!(matches!(e, AudioError::CorruptHeader { .. }), "{e:?}");
    assert_message(&e, Some("video_only.ogg"));

    // A sample rate no recording has (3.2 GHz), patched into a good header.
    let mut bytes = std::fs::read(fixture("audio/tone_s16_16k.wav")).unwrap();
    bytes[24..28].copy_from_slice(&3_204_492_356u32.to_le_bytes());
    let e = audio::decode(bytes, None).unwrap_err();
    assert!(matches!(e, AudioError::CorruptHeader { .. }), "{e:?}");
    assert!(e.to_string().contains("3204492356 Hz"), "{e}");

    let e = load_err("audio/no_such_file.wav");
    match &e {
        AudioError::Io { source, .. } => assert_eq!(source.kind(), std::io::ErrorKind::NotFound),
        other => panic!("{other:?}"),
    }
    assert_message(&e, Some("no_such_file.wav"));

    let e = load_err("audio");
    assert!(matches!(e, AudioError::Io { .. }), "{e:?}");
}

#[test]
fn audio_cut_short_decodes_as_far_as_it_goes() {
    // Header claims 8000 samples, the file holds 4000 and one byte.
    let speech = load("audio/truncated.wav");
    let expected: Vec<f32> = (0..4000)
        .map(|i| {
            (16384.0 * (2.0 * PI * 440.0 * f64::from(i) / 16000.0).sin()).round() as f32 / 32768.0
        })
        .collect();
    assert_eq!(speech.samples(), &expected[..]);

    // The data chunk size is 1 MB larger than the file.
    let wav = read_wav("audio/lying_header.wav");
    let speech = load("audio/lying_header.wav");
    assert_eq!(speech.samples(), &s16_samples(&wav)[..]);
    assert_eq!(speech.samples().len(), 4000);
}

#[test]
fn decode_works_on_bytes_and_the_content_beats_the_hint() {
    let bytes = std::fs::read(fixture("audio/tone_44k.flac")).unwrap();
    let by_path = load("audio/tone_44k.flac");
    for hint in [None, Some("flac"), Some(".flac"), Some("mp3"), Some("wav")] {
        let speech = audio::decode(bytes.clone(), hint).unwrap();
        assert_eq!(speech, by_path, "{hint:?}");
    }
    // No file name to give: the messages do without.
    let e = audio::decode(Vec::new(), Some("wav")).unwrap_err();
    assert!(matches!(e, AudioError::Empty { file: None }), "{e:?}");
    assert_message(&e, None);
    let random = std::fs::read(fixture("audio/random.bin")).unwrap();
    let e = audio::decode(random, Some("mp3")).unwrap_err();
    assert!(
        matches!(e, AudioError::UnsupportedFormat { file: None, .. }),
        "{e:?}"
    );
    assert!(e.to_string().starts_with("unrecognised"), "{e}");
}

#[test]
fn from_samples_16k_checks_finiteness_and_length() {
    let mut x = vec![0.0f32; 1000];
    x[10] = f32::NEG_INFINITY;
    match Speech::from_samples_16k(x) {
        Err(AudioError::NonFinite { index, seconds, .. }) => {
            assert_eq!(index, 10);
            assert_eq!(seconds, 10.0 / 16000.0);
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        Speech::from_samples_16k(vec![0.0; 266]),
        Err(AudioError::TooShort { samples: 266, .. })
    ));
    let speech = Speech::from_samples_16k(vec![0.5; 267]).unwrap();
    assert_eq!(speech.frame_count(), 1);
    // Not normalised on the way in.
    assert!(speech.samples().iter().all(|&v| v == 0.5));
}

#[test]
fn damaged_files_never_panic() {
    // Deterministic corruption of decodable fixtures: bytes overwritten, and cuts at many lengths.
    // Each must give Ok or Err; a panic escaping the library fails the test. (In test builds,
    // with overflow checks on, symphonia's RIFF and ADPCM code panics on a few of these; the
    // library turns that into AudioError::Decode.) A header with an absurd sample rate once made
    // this hang in a gigantic FFT plan.
    let files = [
        "audio/tone_u8_44k.wav",
        "audio/tone_s24_44k.wav",
        "audio/tone_f32_44k.wav",
        "audio/tone_44k.flac",
        "audio/tone_44k.mp3",
        "audio/tone_44k.ogg",
        "audio/tone_adpcm_ms_44k.wav",
        "audio/tone_stereo_s16_16k.wav",
    ];
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        // xorshift64: enough to scatter the damage, and the same every run.
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for file in files {
        let original = std::fs::read(fixture(file)).unwrap();
        for round in 0..60 {
            let mut bytes = original.clone();
            if round % 3 == 2 {
                bytes.truncate((next() as usize) % bytes.len());
            } else {
                // Most damage near the start, where the headers are.
                let span = if round % 3 == 0 { 256 } else { bytes.len() };
                for _ in 0..8 {
                    let at = (next() as usize) % span.min(bytes.len());
                    bytes[at] = next() as u8;
                }
            }
            let _ = audio::decode(bytes, None);
        }
    }
}
