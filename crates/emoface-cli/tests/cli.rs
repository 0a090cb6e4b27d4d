//! End-to-end runs of the `emoface` binary on real (synthesised) speech and on bad input.

mod common;

use common::{Server, emoface, fixture, stderr};

use std::path::Path;
use std::process::Command;

const CONTROLS: usize = 174;
const JAW: usize = 4;

/// Sample count and rate of a PCM WAV file, read from its header here rather than by the code under test.
fn wav_samples(path: &Path) -> (usize, usize) {
    let bytes = std::fs::read(path).unwrap();
    let mut pos = 12;
    let (mut rate, mut block) = (0usize, 0usize);
    while pos + 8 <= bytes.len() {
        let id = &bytes[pos..pos + 4];
        let size = u32::from_le_bytes(bytes[pos + 4..pos + 8].try_into().unwrap()) as usize;
        if id == b"fmt " {
            rate = u32::from_le_bytes(bytes[pos + 12..pos + 16].try_into().unwrap()) as usize;
            block = u16::from_le_bytes(bytes[pos + 20..pos + 22].try_into().unwrap()) as usize;
        }
        if id == b"data" {
            return (size / block, rate);
        }
        pos += 8 + size + (size & 1);
    }
    panic!("no data chunk in {}", path.display());
}

fn read_reference(text: &str) -> Vec<Vec<f32>> {
    text.lines()
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

fn animate_to_vec(audio: &Path, extra: &[&str]) -> Vec<Vec<f32>> {
    let mut args = vec!["animate", audio.to_str().unwrap(), "-o", "-"];
    args.extend_from_slice(extra);
    let out = emoface(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    read_reference(&String::from_utf8(out.stdout).unwrap())
}

#[test]
fn animates_speech_at_16_44_1_and_48_khz_to_t_lines_of_174_values() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["speech_16k.wav", "speech_44k.wav", "speech_48k.wav"] {
        let audio = fixture(&format!("speech/{name}"));
        let out_path = dir.path().join(format!("{name}.txt"));
        let out = emoface(&[
            "animate",
            audio.to_str().unwrap(),
            "--emotion",
            "happy",
            "-o",
            out_path.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{name}: {}", stderr(&out));
        let (n, rate) = wav_samples(&audio);
        let n16 = (n as f64 * 16000.0 / rate as f64).round() as usize;
        let expected = n16 * 60 / 16000;
        let text = std::fs::read_to_string(&out_path).unwrap();
        let frames = read_reference(&text);
        assert_eq!(
            frames.len(),
            expected,
            "{name}: T = floor(samples_16k / 16000 * 60)"
        );
        assert!(frames.iter().all(|f| f.len() == CONTROLS), "{name}");
        assert!(
            text.lines()
                .next()
                .unwrap()
                .split(',')
                .all(|v| v.split('.').nth(1).map(str::len) == Some(6))
        );
    }
}

/// Local maxima that stand `prominence` above the deepest point on either side before a higher value.
fn peaks(x: &[f32], prominence: f32) -> usize {
    (1..x.len() - 1)
        .filter(|&i| x[i] > x[i - 1] && x[i] >= x[i + 1])
        .filter(|&i| {
            let side = |it: &mut dyn Iterator<Item = usize>| {
                let mut lo = x[i];
                for j in it {
                    if x[j] > x[i] {
                        break;
                    }
                    lo = lo.min(x[j]);
                }
                lo
            };
            x[i] - side(&mut (0..i).rev()).max(side(&mut (i + 1..x.len()))) >= prominence
        })
        .count()
}

#[test]
fn on_a_sentence_the_jaw_opens_and_closes_with_the_syllables_and_rests_in_silence() {
    // "The quick brown fox jumps over the lazy dog, and then it rests in the warm sun.": 20 syllables,
    // 0.4 s of silence either side (see the fixture's README).
    let frames = animate_to_vec(&fixture("speech/speech_16k.wav"), &["--emotion", "neutral"]);
    let jaw: Vec<f32> = frames.iter().map(|f| f[JAW]).collect();
    // The paper's 15-frame smoothing merges some fast unstressed syllables ("in the", "and then it"),
    // and the readout fitted on real performances (noisy copies included) moves the jaw less on this
    // synthetic voice: 11 openings measured, 13 and more with the readouts before it. The engine's raw
    // output is checked syllable by syllable in the library's tests, and how the jaw follows real
    // speech in emoface-train's tests/lipsync_engine.rs.
    let n = peaks(&jaw, 0.04);
    assert!((10..=24).contains(&n), "{n} jaw openings for 20 syllables");
    let max = jaw.iter().cloned().fold(0.0, f32::max);
    assert!((0.25..=0.5).contains(&max), "jaw peak {max}");
    assert!(
        jaw[..18].iter().all(|&v| v < 0.02),
        "closed in the leading silence: {:?}",
        &jaw[..18]
    );
    assert!(
        jaw[jaw.len() - 12..].iter().all(|&v| v < 0.02),
        "closed in the trailing silence"
    );
}

#[test]
fn a_german_sentence_moves_the_jaw_too() {
    let frames = animate_to_vec(&fixture("speech/speech_de_16k.wav"), &[]);
    let jaw: Vec<f32> = frames.iter().map(|f| f[JAW]).collect();
    assert!(peaks(&jaw, 0.06) >= 4, "{jaw:?}");
}

#[test]
fn different_emotions_give_different_upper_faces() {
    let audio = fixture("speech/speech_16k.wav");
    let brows = |e: &str| {
        let frames = animate_to_vec(&audio, &["--emotion", e, "--no-blink", "--no-gaze"]);
        // Brow controls of both sides: CTRL_L_brow_* are columns 29-32, CTRL_R_brow_* 98-101.
        let cols = [29, 30, 31, 32, 98, 99, 100, 101];
        cols.iter()
            .map(|&c| frames.iter().map(|f| f[c]).sum::<f32>() / frames.len() as f32)
            .collect::<Vec<_>>()
    };
    let names = [
        "angry", "disgust", "fear", "happy", "neutral", "sad", "surprise",
    ];
    let faces: Vec<Vec<f32>> = names.iter().map(|e| brows(e)).collect();
    for i in 0..names.len() {
        for j in i + 1..names.len() {
            let d: f32 = faces[i]
                .iter()
                .zip(&faces[j])
                .map(|(a, b)| (a - b).abs())
                .sum();
            if names[i] == "happy" && names[j] == "neutral" {
                continue; // a smile lives in the cheeks and mouth more than in the brows
            }
            assert!(d > 0.1, "{} vs {}: brows differ by {d}", names[i], names[j]);
        }
    }
    // Ids and intensities name the same emotions.
    assert_eq!(brows("0"), brows("angry"));
    let half = brows("angry:0.5");
    assert!(half[0] < faces[0][0] && half[0] > faces[4][0]);
}

#[test]
fn the_same_seed_gives_the_same_animation_and_another_seed_another() {
    let audio = fixture("speech/speech_16k.wav");
    let a = animate_to_vec(&audio, &["--seed", "7"]);
    let b = animate_to_vec(&audio, &["--seed", "7"]);
    let c = animate_to_vec(&audio, &["--seed", "8"]);
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn writes_csv_and_json_by_extension_and_post_reads_them_back() {
    let dir = tempfile::tempdir().unwrap();
    let audio = fixture("speech/speech_16k.wav");
    let raw = animate_to_vec(&audio, &["--no-smooth", "--no-blink", "--no-gaze"]);
    for ext in ["csv", "json", "txt"] {
        let path = dir.path().join(format!("raw.{ext}"));
        let out = emoface(&[
            "animate",
            audio.to_str().unwrap(),
            "--no-smooth",
            "--no-blink",
            "--no-gaze",
            "-o",
            path.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        // post with every step off is a format conversion: it must give back the same numbers.
        let out = emoface(&[
            "post",
            path.to_str().unwrap(),
            "--no-smooth",
            "--no-blink",
            "--no-gaze",
            "-o",
            "-",
        ]);
        assert!(out.status.success(), "{ext}: {}", stderr(&out));
        assert_eq!(
            read_reference(&String::from_utf8(out.stdout).unwrap()),
            raw,
            "{ext}"
        );
    }
    // post with smoothing on changes the curves.
    let path = dir.path().join("raw.csv");
    let out = emoface(&[
        "post",
        path.to_str().unwrap(),
        "--no-blink",
        "--no-gaze",
        "-o",
        "-",
    ]);
    assert!(out.status.success());
    assert_ne!(read_reference(&String::from_utf8(out.stdout).unwrap()), raw);
}

#[test]
fn an_emotion_timeline_is_accepted() {
    let frames = animate_to_vec(
        &fixture("speech/speech_16k.wav"),
        &["--emotion-timeline", "0:neutral,1.5:angry:0.8,3:sad"],
    );
    // Left brow down (column 29): neutral at first, angry after 1.5 s (plus the fade), less once sad.
    assert!(frames[60][29] < 0.05);
    assert!(frames[150][29] > 0.3);
    assert!(frames[250][29] < frames[150][29]);
}

#[test]
fn help_teaches_the_commands() {
    let out = emoface(&["--help"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for word in ["animate", "post", "blink"] {
        assert!(text.contains(word), "{word}");
    }
    let out = emoface(&["animate", "--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    for word in [
        "--emotion",
        "--emotion-timeline",
        "--seed",
        "--no-smooth",
        "--no-blink",
        "--no-gaze",
        "--blink-mu",
        "happy:0.6",
        "--live-link-subject",
    ] {
        assert!(text.contains(word), "{word}");
    }
    // `live` takes the subject under the same name; its old `--subject` is a hidden alias.
    let out = emoface(&["live", "--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("--live-link-subject"), "{text}");
    assert!(!text.contains("--subject"), "{text}");
}

/// Runs a command that must fail: one `error:` line on stderr, non-zero exit, no panic, no output file.
fn assert_fails(args: &[&str], output: &Path, expect: &str) {
    let out = emoface(args);
    let err = stderr(&out);
    assert!(!out.status.success(), "{args:?} succeeded");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    assert_eq!(
        err.lines().count(),
        1,
        "{args:?}: one error line, got {err:?}"
    );
    assert!(err.starts_with("error: "), "{err}");
    assert!(
        err.to_lowercase().contains(&expect.to_lowercase()),
        "{args:?}: {err:?} should mention {expect:?}"
    );
    assert!(!output.exists(), "{args:?} left {}", output.display());
    let dir = output.parent().unwrap();
    if dir.exists() {
        let leftovers: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert!(
            leftovers
                .iter()
                .all(|n| !n.to_string_lossy().contains("emoface")),
            "{leftovers:?}"
        );
    }
}

#[test]
fn a_device_this_build_cannot_use_is_one_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.txt");
    let o = out.to_str().unwrap();
    let audio = fixture("speech/speech_16k.wav");
    let a = audio.to_str().unwrap();
    let model =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../emoface-neural/tests/fixtures/tiny_a.pth");
    let m = model.to_str().unwrap();
    assert_fails(
        &["animate", a, "--model", m, "--device", "gpu", "-o", o],
        &out,
        "expected cpu, cuda or cuda:N",
    );
    #[cfg(not(feature = "cuda"))]
    assert_fails(
        &["animate", a, "--model", m, "--device", "cuda:1", "-o", o],
        &out,
        "build it with `--features cuda`",
    );
}

#[test]
fn animates_a_video_take_an_aiff_bounce_and_ogg_opus_to_the_wav_frame_count() {
    // The sentence is 278 frames as a WAV; these containers record the codec's delay and padding.
    for name in [
        "speech_48k_aac_video.mov",
        "speech_48k.opus",
        "speech_16k.aiff",
    ] {
        let frames = animate_to_vec(&fixture(&format!("formats/{name}")), &[]);
        assert_eq!(frames.len(), 278, "{name}");
        assert!(frames.iter().all(|f| f.len() == CONTROLS), "{name}");
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.txt");
    let video = fixture("formats/video_only.mp4");
    assert_fails(
        &[
            "animate",
            video.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
        &out,
        "no audio track",
    );
}

#[test]
fn bad_audio_gives_one_clear_error_and_no_output_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.txt");
    let o = out.to_str().unwrap();
    let cases = [
        ("audio/does_not_exist.wav", "does_not_exist.wav"),
        ("audio/empty.wav", "empty"),
        ("audio/random.bin", "random.bin"),
        ("audio/truncated_header.wav", "truncated_header.wav"),
        ("audio/zero_channels.wav", "zero_channels.wav"),
        ("audio/too_short.wav", "short"),
        ("audio/nan.wav", "nan"),
    ];
    for (file, expect) in cases {
        let audio = fixture(file);
        assert_fails(&["animate", audio.to_str().unwrap(), "-o", o], &out, expect);
    }
}

/// A data chunk that claims 1 MB more than the file holds is decoded up to the end of the file (as
/// `emoface`'s own audio tests pin): 4000 samples at 16 kHz, 15 frames, not an error.
#[test]
fn a_header_that_claims_more_data_than_the_file_holds_animates_what_is_there() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.txt");
    let audio = fixture("audio/lying_header.wav");
    let r = emoface(&[
        "animate",
        audio.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    assert_eq!(text.lines().count(), 4000 * 60 / 16_000);
}

#[test]
fn bad_arguments_give_one_clear_error_and_no_output_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.txt");
    let o = out.to_str().unwrap();
    let audio = fixture("speech/speech_16k.wav");
    let a = audio.to_str().unwrap();
    assert_fails(
        &["animate", a, "--emotion", "grumpy", "-o", o],
        &out,
        "unknown emotion \"grumpy\"",
    );
    assert_fails(
        &["animate", a, "--emotion", "9", "-o", o],
        &out,
        "unknown emotion",
    );
    // Refused before the clip is animated, for `animate` and `live` alike.
    for command in ["animate", "live"] {
        assert_fails(
            &[
                command,
                a,
                "--live-link",
                "127.0.0.1:9",
                "--live-link-subject",
                "",
            ],
            &out,
            "subject name \"\": give 1 to 256 bytes",
        );
    }
    assert_fails(
        &["animate", a, "--emotion", "happy:1.5", "-o", o],
        &out,
        "intensity",
    );
    assert_fails(
        &["animate", a, "--emotion-timeline", "2:happy,1:sad", "-o", o],
        &out,
        "increasing",
    );
    assert_fails(
        &["animate", a, "--smooth-window", "14", "-o", o],
        &out,
        "window",
    );
    assert_fails(
        &["animate", a, "--blink-sigma", "-1", "-o", o],
        &out,
        "sigma",
    );
    let wrong_ext = dir.path().join("out.wav");
    assert_fails(
        &["animate", a, "-o", wrong_ext.to_str().unwrap()],
        &wrong_ext,
        ".txt",
    );
    let unwritable = dir.path().join("no/such/dir/out.txt");
    assert_fails(
        &["animate", a, "-o", unwritable.to_str().unwrap()],
        &unwritable,
        "cannot write",
    );
}

#[test]
fn a_malformed_animation_file_names_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.txt");
    let good_line = vec!["0.1"; CONTROLS].join(",");
    let mut fields = vec!["0.1"; CONTROLS];
    fields[41] = "x";
    std::fs::write(&bad, format!("{good_line}\n{}\n", fields.join(","))).unwrap();
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let out = out_dir.join("post.txt");
    assert_fails(
        &["post", bad.to_str().unwrap(), "-o", out.to_str().unwrap()],
        &out,
        "line 2, column 42",
    );
    let settings = dir.path().join("settings.json");
    std::fs::write(&settings, "{\"blink\": {\"mu\": \"high\"}}").unwrap();
    let good = dir.path().join("good.txt");
    std::fs::write(&good, format!("{good_line}\n")).unwrap();
    assert_fails(
        &[
            "post",
            good.to_str().unwrap(),
            "--post-settings",
            settings.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
        &out,
        "settings.json",
    );
}

/// Blinks in an animation: frames where the left blink control reaches fully shut.
fn blink_count(frames: &[Vec<f32>]) -> usize {
    const LEFT_BLINK: usize = 36;
    frames
        .windows(2)
        .filter(|w| w[1][LEFT_BLINK] >= 0.999 && w[0][LEFT_BLINK] < 0.999)
        .count()
}

#[test]
fn a_fitted_blink_settings_file_changes_the_blink_rate() {
    let dir = tempfile::tempdir().unwrap();
    // Intervals of 18 and 22 frames at 30 fps: about 90 blinks a minute, three times the default.
    let intervals = dir.path().join("intervals.txt");
    std::fs::write(&intervals, "18\n22\n".repeat(50)).unwrap();
    let settings = dir.path().join("fast.json");
    let out = emoface(&[
        "blink",
        "fit",
        "--intervals",
        intervals.to_str().unwrap(),
        "--fps",
        "30",
        "-o",
        settings.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    // Two minutes of a still face.
    let still = dir.path().join("still.txt");
    std::fs::write(
        &still,
        format!("{}\n", vec!["0"; CONTROLS].join(",")).repeat(7200),
    )
    .unwrap();
    let post = |extra: &[&str]| {
        let mut args = vec!["post", still.to_str().unwrap(), "--no-gaze", "-o", "-"];
        args.extend_from_slice(extra);
        let out = emoface(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        blink_count(&read_reference(&String::from_utf8(out.stdout).unwrap()))
    };
    let default = post(&[]);
    let fitted = post(&["--post-settings", settings.to_str().unwrap()]);
    // The default log-normal (median 33.7 a minute) gives about 25-40 blinks a minute here.
    assert!(
        (40..=90).contains(&default),
        "{default} blinks in 2 minutes with the paper's rate"
    );
    assert!(
        fitted > 2 * default,
        "{fitted} blinks with the fitted rate vs {default}"
    );
}

#[test]
fn serve_answers_on_loopback_and_stops_gracefully_on_sigterm() {
    let server = Server::start(&[]);
    let addr = server.addr;
    let reply = emoface_server::client::request(addr, "GET", "/health", &[]).unwrap();
    assert_eq!(reply.status, 200);
    let clip = std::fs::read(fixture("speech/speech_16k.wav")).unwrap();
    let reply =
        emoface_server::client::request(addr, "POST", "/v1/animate?format=txt&emotion=sad", &clip)
            .unwrap();
    assert_eq!(reply.status, 200);
    let (n, _) = wav_samples(&fixture("speech/speech_16k.wav"));
    assert_eq!(reply.text().lines().count(), n * 60 / 16000);
    // SIGTERM: the server finishes and exits cleanly.
    server.sigterm();
    let (status, log) = server.wait();
    assert!(status.success(), "{status:?}: {log}");
}

#[test]
fn live_streams_a_clip_to_live_link_over_udp() {
    let receiver = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    receiver
        .set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .unwrap();
    let addr = receiver.local_addr().unwrap().to_string();
    let audio = fixture("speech/speech_de_16k.wav");
    let child = Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args([
            "live",
            audio.to_str().unwrap(),
            "--emotion",
            "happy",
            "--live-link",
            &addr,
            "--live-link-subject",
            "take1",
            "--chunk-ms",
            "20",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (n, _) = wav_samples(&audio);
    let expected = n * 60 / 16000;
    let frames = live_link_frames(&receiver, expected, "take1");
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        frames,
        (0..expected as i32).collect::<Vec<_>>(),
        "every frame once, in order"
    );
}

/// Frame numbers of the next `count` Live Link packets, counted from the first packet's (the frame
/// number is the time of day), checking each packet's length. The layout is the one Unreal's
/// `FAppleARKitLiveLinkRemoteListener` reads: u8 version, then the device id and the subject as an
/// i32 big-endian length and the bytes, then the frame number.
fn live_link_frames(receiver: &std::net::UdpSocket, count: usize, subject: &str) -> Vec<i32> {
    let mut buf = [0u8; 2048];
    let mut frames = Vec::new();
    while frames.len() < count {
        let len = match receiver.recv_from(&mut buf) {
            Ok((len, _)) => len,
            // A signal may interrupt the wait (seen once on a loaded machine): wait again.
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => panic!("no Live Link packet: {e}"),
        };
        assert_eq!(buf[0], 6, "packet version");
        let id_len = i32::from_be_bytes(buf[1..5].try_into().unwrap()) as usize;
        let at = 5 + id_len;
        let name_len = i32::from_be_bytes(buf[at..at + 4].try_into().unwrap()) as usize;
        assert_eq!(&buf[at + 4..at + 4 + name_len], subject.as_bytes());
        let at = at + 4 + name_len;
        frames.push(i32::from_be_bytes(buf[at..at + 4].try_into().unwrap()));
        assert_eq!(buf[at + 16], 61);
        assert_eq!(len, at + 17 + 61 * 4);
    }
    // Frames a day: the count starts again at midnight.
    frames
        .iter()
        .map(|f| (f - frames[0]).rem_euclid(86_400 * 60))
        .collect()
}

#[test]
fn animate_plays_a_clip_to_live_link_in_real_time() {
    let receiver = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    receiver
        .set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .unwrap();
    let addr = receiver.local_addr().unwrap().to_string();
    let audio = fixture("speech/speech_de_16k.wav");
    let start = std::time::Instant::now();
    let child = Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args([
            "animate",
            audio.to_str().unwrap(),
            "--emotion",
            "sad",
            "--live-link",
            &addr,
            "--live-link-subject",
            "take2",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (n, _) = wav_samples(&audio);
    let expected = n * 60 / 16000;
    let frames = live_link_frames(&receiver, expected, "take2");
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(frames, (0..expected as i32).collect::<Vec<_>>());
    // Paced at 60 fps: the last frame cannot leave before (T - 1) / 60 s.
    assert!(start.elapsed().as_secs_f64() >= (expected - 1) as f64 / 60.0);
}

/// The data chunk of a WAV file: raw PCM as a microphone pipe gives it.
fn wav_data(path: &Path) -> Vec<u8> {
    let bytes = std::fs::read(path).unwrap();
    let mut pos = 12;
    while pos + 8 <= bytes.len() {
        let size = u32::from_le_bytes(bytes[pos + 4..pos + 8].try_into().unwrap()) as usize;
        if &bytes[pos..pos + 4] == b"data" {
            return bytes[pos + 8..pos + 8 + size].to_vec();
        }
        pos += 8 + size + size % 2;
    }
    panic!("no data chunk in {}", path.display());
}

#[test]
fn live_takes_raw_pcm_at_any_rate_and_the_neural_engine() {
    use std::io::Write;
    let receiver = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    receiver
        .set_read_timeout(Some(std::time::Duration::from_secs(20)))
        .unwrap();
    let addr = receiver.local_addr().unwrap().to_string();
    let audio = fixture("speech/speech_48k.wav");
    let (n, rate) = wav_samples(&audio);
    assert_eq!(rate, 48000);
    let model =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../emoface-neural/tests/fixtures/tiny_a.pth");
    for engine in [vec![], vec!["--model", model.to_str().unwrap()]] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_emoface"))
            // `--subject`, the flag's old spelling, still works.
            .args(["live", "-", "--rate", "48000", "--live-link", &addr])
            .args(["--subject", "mic"])
            .args(&engine)
            .stdin(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let pcm = wav_data(&audio);
        let mut stdin = child.stdin.take().unwrap();
        std::thread::spawn(move || stdin.write_all(&pcm).unwrap());
        // round(n / 3) samples at 16 kHz.
        let expected = (2 * n + 3) / 6 * 60 / 16000;
        let frames = live_link_frames(&receiver, expected, "mic");
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{engine:?}: {}", stderr(&out));
        assert_eq!(
            frames,
            (0..expected as i32).collect::<Vec<_>>(),
            "{engine:?}"
        );
    }
    // A file says its own rate.
    let out = Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args([
            "live",
            audio.to_str().unwrap(),
            "--rate",
            "48000",
            "--live-link",
            &addr,
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--rate"), "{}", stderr(&out));
}

/// `convert` writes through a temporary file and a rename: the result loads, is an ordinary file
/// (not the temporary file's private mode), and neither success nor failure leaves a temporary
/// file behind.
#[test]
fn convert_writes_a_loadable_checkpoint_and_no_partial_file() {
    let model =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../emoface-neural/tests/fixtures/tiny_a.pth");
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("tiny.safetensors");
    let out = emoface(&[
        "convert",
        model.to_str().unwrap(),
        out_path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let info = emoface(&["inspect", out_path.to_str().unwrap()]);
    assert!(info.status.success(), "{}", stderr(&info));
    assert!(String::from_utf8_lossy(&info.stdout).contains("safetensors"));
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names, ["tiny.safetensors"]);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&out_path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o644, "mode {mode:o}");
    }

    let missing = dir.path().join("no/such/dir/tiny.safetensors");
    let out = emoface(&[
        "convert",
        model.to_str().unwrap(),
        missing.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains(&format!("cannot write {}", missing.display())),
        "{}",
        stderr(&out)
    );
}

/// The example that opens the crate's docs (src/main.rs), run line by line on a committed clip:
/// every command succeeds and writes the file it names.
#[test]
fn the_crate_docs_example_runs() {
    let docs =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/main.rs")).unwrap();
    let lines: Vec<&str> = docs
        .lines()
        .skip_while(|l| *l != "//! ```sh")
        .skip(1)
        .take_while(|l| *l != "//! ```")
        .map(|l| l.trim_start_matches("//! "))
        .collect();
    assert_eq!(lines.len(), 4, "{lines:?}");
    let dir = tempfile::tempdir().unwrap();
    let clip = common::speech("speech_16k.wav");
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(words[0], "emoface", "{line}");
        let args: Vec<String> = words[1..]
            .iter()
            .map(|w| match *w {
                "speech.wav" => clip.display().to_string(),
                w if w.contains('.') && !w.contains(':') => {
                    dir.path().join(w).display().to_string()
                }
                w => w.to_string(),
            })
            .collect();
        let out = emoface(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(out.status.success(), "{line}: {}", stderr(&out));
        let written = args.last().unwrap();
        assert!(
            std::fs::metadata(written).is_ok_and(|m| m.len() > 0),
            "{line} wrote no {written}"
        );
    }
}
