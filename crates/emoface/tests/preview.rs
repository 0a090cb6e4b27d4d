//! The previews: the drawn face reacts to the controls, the files decode as what they claim to be, and
//! the HTML player plays in a real browser (headless Chromium, when installed).

#[path = "support/tools.rs"]
mod tools;

use std::io::{Read as _, Write as _};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use base64::Engine as _;
use emoface::audio::{self, Speech};
use emoface::engine::{AcousticEngine, AcousticSettings, Engine};
use emoface::preview::face::{self, BACKGROUND};
use emoface::preview::{self, Preview, PreviewError, PreviewOptions};
use emoface::{Animation, CONTROL_COUNT, EmotionLevel, EmotionTrack, Frame, Rig};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/speech")
        .join(name)
}

fn speech_and_animation() -> (Speech, Animation) {
    let speech = audio::load(&fixture("speech_16k.wav")).unwrap();
    let engine = AcousticEngine::new(AcousticSettings::default()).unwrap();
    let emotion = EmotionTrack::constant("happy".parse::<EmotionLevel>().unwrap());
    let mut anim = engine.animate(&speech, &emotion).unwrap();
    emoface::post::apply(&mut anim, &emoface::post::PostSettings::default()).unwrap();
    (speech, anim)
}

fn frame_with(values: &[(&str, f32)]) -> Frame {
    let rig = Rig::metahuman();
    let mut f = [0.0; CONTROL_COUNT];
    for &(name, v) in values {
        f[rig.column(name)] = v;
    }
    f
}

const W: u32 = 400;
const H: u32 = 480;

fn draw(frame: &Frame) -> Vec<u8> {
    face::render(&face::program(), &face::face_frame(frame), W, H).unwrap()
}

/// Pixels in a box (design units = pixels at 400 wide) whose colour is within `tol` of `rgb`.
fn count(img: &[u8], (x0, y0, x1, y1): (u32, u32, u32, u32), rgb: (u8, u8, u8), tol: i32) -> usize {
    let mut n = 0;
    for y in y0..y1 {
        for x in x0..x1 {
            let p = &img[((y * W + x) * 4) as usize..][..3];
            if (i32::from(p[0]) - i32::from(rgb.0)).abs() <= tol
                && (i32::from(p[1]) - i32::from(rgb.1)).abs() <= tol
                && (i32::from(p[2]) - i32::from(rgb.2)).abs() <= tol
            {
                n += 1;
            }
        }
    }
    n
}

/// Mean x of the pixels of a colour in a box.
fn centroid_x(img: &[u8], area: (u32, u32, u32, u32), rgb: (u8, u8, u8)) -> f64 {
    let (mut sum, mut n) = (0.0, 0.0);
    for y in area.1..area.3 {
        for x in area.0..area.2 {
            let p = &img[((y * W + x) * 4) as usize..][..3];
            if (p[0], p[1], p[2]) == rgb {
                sum += f64::from(x);
                n += 1.0;
            }
        }
    }
    sum / n
}

const MOUTH_AREA: (u32, u32, u32, u32) = (130, 320, 270, 420);
const MOUTH_INSIDE: (u8, u8, u8) = (74, 24, 30);
const RIGHT_EYE_AREA: (u32, u32, u32, u32) = (230, 205, 300, 255);
const IRIS: (u8, u8, u8) = (74, 120, 146);

#[test]
fn the_face_program_is_one_for_every_frame() {
    let program = face::program();
    assert!(program.shapes.len() > 30);
    let (_, anim) = speech_and_animation();
    for f in anim.frames().iter().step_by(17) {
        assert_eq!(face::face_frame(f).len(), program.vars);
    }
    for shape in &program.shapes {
        if let Some(c) = shape.clip {
            assert!(c < program.shapes.len());
        }
    }
}

#[test]
fn the_face_opens_its_mouth_blinks_and_looks_around() {
    let rest = draw(&[0.0; CONTROL_COUNT]);
    // Every pixel opaque, background in the corners.
    assert!(rest.chunks(4).all(|p| p[3] == 255));
    assert_eq!(&rest[..3], &[BACKGROUND.0, BACKGROUND.1, BACKGROUND.2]);

    let shut = count(&rest, MOUTH_AREA, MOUTH_INSIDE, 12);
    let open = count(
        &draw(&frame_with(&[("CTRL_C_jaw-translateY", 0.5)])),
        MOUTH_AREA,
        MOUTH_INSIDE,
        12,
    );
    assert!(
        shut < 300,
        "a closed mouth shows only the line between the lips: {shut}"
    );
    assert!(
        open > 600 && open > 4 * shut,
        "an open jaw shows the inside of the mouth: {open} pixels against {shut}"
    );

    let iris_open = count(&rest, RIGHT_EYE_AREA, IRIS, 6);
    let blink = draw(&frame_with(&[
        ("CTRL_L_eye_blink-translateY", 1.0),
        ("CTRL_R_eye_blink-translateY", 1.0),
    ]));
    assert!(iris_open > 200, "{iris_open}");
    assert_eq!(
        count(&blink, RIGHT_EYE_AREA, IRIS, 6),
        0,
        "shut lids hide the iris"
    );

    // The character's left is the picture's right: the iris moves right in the picture.
    let look = draw(&frame_with(&[("CTRL_C_eye-translateX", 0.8)]));
    let moved = centroid_x(&look, RIGHT_EYE_AREA, IRIS) - centroid_x(&rest, RIGHT_EYE_AREA, IRIS);
    assert!(moved > 8.0, "iris moved {moved} px");

    // A smile lifts the mouth corners: the lip line's ends rise.
    let smile = draw(&frame_with(&[
        ("CTRL_L_mouth_cornerPull-translateY", 1.0),
        ("CTRL_R_mouth_cornerPull-translateY", 1.0),
    ]));
    assert_ne!(smile, rest);
    let brows = draw(&frame_with(&[
        ("CTRL_L_brow_raiseIn-translateY", 1.0),
        ("CTRL_R_brow_raiseIn-translateY", 1.0),
    ]));
    assert_ne!(brows, rest);
}

#[test]
fn the_gif_runs_at_30_fps_and_loops() {
    let (_, anim) = speech_and_animation();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("face.gif");
    let options = PreviewOptions {
        face_width: Some(200),
    };
    preview::write_file(&anim, None, &path, Preview::FaceGif, &options).unwrap();
    let mut decoder = gif::DecodeOptions::new();
    decoder.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = decoder
        .read_info(std::fs::File::open(&path).unwrap())
        .unwrap();
    assert_eq!((decoder.width(), decoder.height()), (200, 240));
    let mut delays = Vec::new();
    let mut first: Option<Vec<u8>> = None;
    let mut differs = false;
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        delays.push(frame.delay);
        match &first {
            None => first = Some(frame.buffer.to_vec()),
            Some(f) => differs |= f.as_slice() != &*frame.buffer,
        }
    }
    let expected = (anim.duration_s() * 30.0).ceil() as usize;
    assert_eq!(delays.len(), expected);
    assert_eq!(&delays[..6], &[3, 3, 4, 3, 3, 4]);
    let total_cs: u32 = delays.iter().map(|&d| u32::from(d)).sum();
    assert!((f64::from(total_cs) / 100.0 - expected as f64 / 30.0).abs() < 0.05);
    assert!(differs, "the face moves");
    assert_eq!(decoder.repeat(), gif::Repeat::Infinite);
}

#[test]
fn the_curves_png_has_a_panel_per_group_and_one_for_the_speech() {
    let (speech, anim) = speech_and_animation();
    let dir = tempfile::tempdir().unwrap();
    for (with_speech, panels) in [(true, 6u32), (false, 5)] {
        let path = dir.path().join(format!("curves-{with_speech}.png"));
        let s = with_speech.then_some(&speech);
        preview::write_file(
            &anim,
            s,
            &path,
            Preview::CurvesPng,
            &PreviewOptions::default(),
        )
        .unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let info = decoder.read_info().unwrap().info().clone();
        assert_eq!((info.width, info.height), (1400, 150 * panels + 40));
    }
}

/// The JSON the player carries.
fn player_json(html: &str) -> serde_json::Value {
    let start = html
        .find("<script type=\"application/json\" id=\"emoface-data\">")
        .unwrap();
    let rest = &html[start..];
    let body = &rest[rest.find('>').unwrap() + 1..rest.find("</script>").unwrap()];
    serde_json::from_str(body).unwrap()
}

#[test]
fn the_player_is_one_file_with_the_speech_and_every_frame() {
    let (speech, anim) = speech_and_animation();
    let html = preview::html::html_string(&anim, Some(&speech));
    assert!(
        !html.contains("http://") && !html.contains("https://"),
        "nothing fetched"
    );
    let data = player_json(&html);
    assert_eq!(data["frames"], anim.len());
    assert_eq!(data["fps"], 60);
    let rows = data["rows"].as_array().unwrap();
    assert_eq!(rows.len(), anim.len());
    let moving = data["moving"].as_array().unwrap().len();
    assert!(moving > 20, "jaw, lips, lids and eyes move: {moving}");
    assert!(rows.iter().all(|r| r.as_array().unwrap().len() == moving));
    assert_eq!(data["base"].as_array().unwrap().len(), face::program().vars);
    assert_eq!(data["panels"].as_array().unwrap().len(), 5);
    let jaw = &data["panels"][0]["series"][0]["values"];
    assert_eq!(jaw.as_array().unwrap().len(), anim.len());

    let b64_start = html.find("data:audio/wav;base64,").unwrap() + 22;
    let b64_end = b64_start + html[b64_start..].find('"').unwrap();
    let wav = base64::engine::general_purpose::STANDARD
        .decode(&html[b64_start..b64_end])
        .unwrap();
    assert_eq!(&wav[..4], b"RIFF");
    assert_eq!(u32::from_le_bytes(wav[24..28].try_into().unwrap()), 16_000);
    assert_eq!(wav.len() - 44, speech.samples().len() * 2);

    let silent = preview::html::html_string(&anim, None);
    assert!(!silent.contains("<audio"));
}

fn chromium() -> Option<&'static str> {
    ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|c| {
            Command::new(c)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        })
}

/// The page's state as the player writes it on `<body>`, after Chromium ran it.
fn body_state(dom: &str) -> (String, usize, usize, String) {
    let body = &dom[dom.find("<body").unwrap()..];
    let body = &body[..body.find('>').unwrap()];
    let attr = |name: &str| {
        let at = body.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
        body[at..at + body[at..].find('"').unwrap()].to_string()
    };
    (
        attr("data-state"),
        attr("data-frame").parse().unwrap(),
        attr("data-frames-shown").parse().unwrap(),
        attr("data-clock"),
    )
}

fn run_chromium(browser: &str, profile: &Path, extra: &[&str], url: &str) -> String {
    let out = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--mute-audio",
            "--autoplay-policy=no-user-gesture-required",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(extra)
        .arg(url)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn the_player_plays_in_headless_chromium() {
    let Some(browser) = chromium() else {
        tools::missing("chromium is not installed (apt-get install -y chromium)");
        return;
    };
    let (speech, anim) = speech_and_animation();
    let dir = tempfile::tempdir().unwrap();
    let profile = dir.path().join("profile");

    // Without speech the wall clock runs; Chromium's virtual time plays the whole clip quickly.
    let silent = dir.path().join("silent.html");
    preview::write_file(
        &anim,
        None,
        &silent,
        Preview::Html,
        &PreviewOptions::default(),
    )
    .unwrap();
    let url = format!("file://{}#autoplay", silent.display());
    let dom = run_chromium(
        browser,
        &profile,
        &["--virtual-time-budget=8000", "--dump-dom"],
        &url,
    );
    let (state, frame, shown, clock) = body_state(&dom);
    assert_eq!((state.as_str(), clock.as_str()), ("ended", "wall"));
    assert_eq!(frame, anim.len() - 1);
    assert!(
        shown * 10 >= anim.len() * 9,
        "{shown} of {} frames drawn",
        anim.len()
    );

    let shot = dir.path().join("player.png");
    run_chromium(
        browser,
        &profile,
        &[
            "--virtual-time-budget=1500",
            "--window-size=1250,560",
            &format!("--screenshot={}", shot.display()),
        ],
        &url,
    );
    assert!(std::fs::metadata(&shot).unwrap().len() > 10_000);

    // With speech the audio's clock drives the frames, in real time. Chromium dumps the page at its
    // load event, so a picture served slowly from here keeps the page loading for about 2 s.
    let server = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = server.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for stream in server.incoming().flatten() {
            let mut stream = stream;
            let mut buf = [0u8; 1024];
            let _ = stream.read(&mut buf);
            std::thread::sleep(Duration::from_millis(2000));
            let _ = stream.write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n");
        }
    });
    let html = preview::html::html_string(&anim, Some(&speech)).replace(
        "</body>",
        &format!("<img src=\"http://127.0.0.1:{port}/slow\" alt=\"\"></body>"),
    );
    let page = dir.path().join("speech.html");
    std::fs::write(&page, html).unwrap();
    let dom = run_chromium(
        browser,
        &profile,
        &["--dump-dom"],
        &format!("file://{}#autoplay", page.display()),
    );
    let (state, frame, shown, clock) = body_state(&dom);
    assert_eq!(clock, "audio", "the speech plays and keeps the time");
    assert!(state == "playing" || state == "ended", "{state}");
    assert!(
        frame >= 30 && shown >= 30,
        "frame {frame}, {shown} drawn in about 2 s"
    );
}

#[test]
fn mp4_has_h264_video_and_the_speech_when_ffmpeg_is_installed() {
    let (speech, anim) = speech_and_animation();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("face.mp4");
    let options = PreviewOptions {
        face_width: Some(240),
    };
    match preview::write_file(&anim, Some(&speech), &path, Preview::FaceMp4, &options) {
        Err(PreviewError::NoFfmpeg) => {
            tools::missing("ffmpeg is not installed (apt-get install -y ffmpeg)");
            assert!(!path.exists());
            return;
        }
        other => other.unwrap(),
    }
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["face.mp4"], "no temporary files left");
    let Ok(probe) = Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-show_entries",
            "stream=codec_type,width,height,nb_frames",
        ])
        .args(["-of", "csv=p=0"])
        .arg(&path)
        .output()
    else {
        tools::missing("ffprobe is not installed (apt-get install -y ffmpeg)");
        return;
    };
    let text = String::from_utf8_lossy(&probe.stdout);
    let video = text.lines().find(|l| l.starts_with("video")).unwrap();
    let fields: Vec<&str> = video.split(',').collect();
    assert_eq!(&fields[1..3], &["240", "288"]);
    assert_eq!(fields[3].parse::<usize>().unwrap(), anim.len());
    assert!(text.lines().any(|l| l.starts_with("audio")), "{text}");
}

#[test]
fn previews_refuse_an_empty_animation_and_unknown_names() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.gif");
    let err = preview::write_file(
        &Animation::zeros(0),
        None,
        &path,
        Preview::FaceGif,
        &PreviewOptions::default(),
    )
    .unwrap_err();
    assert!(matches!(err, PreviewError::Empty));
    assert!(!path.exists());
    assert!(Preview::from_path(Path::new("x.webm")).is_err());
    assert_eq!(
        Preview::from_extension(Path::new("X.HTM")),
        Some(Preview::Html)
    );
}
