//! Live Link Face packets on loopback, read back by a decoder written from Unreal's listener, not from
//! the code under test, and checked against what real iPhone captures of the Live Link Face app show.
//!
//! Sources:
//! - Unreal Engine, `Engine/Plugins/Runtime/AR/AppleAR/AppleARKitFaceSupport/Source/
//!   AppleARKitFaceSupport/Private/AppleARKitLiveLinkSource.cpp` (as mirrored in
//!   chenyong2github/UnrealEngine), `FAppleARKitLiveLinkRemoteListener::Tick`: reads through
//!   `FNboSerializeFromBuffer` (network byte order) a `uint8 PacketVer` that must equal
//!   `BLEND_SHAPE_PACKET_VER = 6`, `FName DeviceId`, `FName SubjectName` (each an i32 length and the
//!   bytes), `FQualifiedFrameTime FrameTime` (i32 frame, f32 sub-frame, i32 numerator, i32
//!   denominator), `uint8 BlendShapeCount` that must equal `EARFaceBlendShape::MAX` (61), then one
//!   float per `EARFaceBlendShape`.
//! - The `EARFaceBlendShape` order (Unreal's `ARTrackable.h`, as listed in aelzeiny/Animoji
//!   `livelink.py`): `EyeLookInLeft` = 2, `EyeLookOutLeft` = 3, ..., `HeadYaw` = 52, `LeftEyeYaw` = 55.
//! - A real capture, aelzeiny/Animoji `experimentation/livelink.udp` (`nc -ul 11111` while the app
//!   streamed): 560 full packets of 319 bytes from a phone named `Ahmeds_iPhone` (13 bytes) with a
//!   36-character device id; the first at frame 1095835 of 60/1 (05:04:23.92, a time of day) with
//!   sub-frame 0.3453, the next at 1095836 / 0.3470. Fitting its values (and the 679 frames of the
//!   take dwskillman/BlendFiles `MySlate_1_iPhone.csv`): `LeftEyeYaw` = -0.58 to -0.59 x
//!   (`EyeLookOutLeft` - `EyeLookInLeft`), `RightEyeYaw` = +0.57 to +0.61 x (`EyeLookOutRight` -
//!   `EyeLookInRight`), each eye's pitch = +0.611 to +0.617 x (`EyeLookDown` - `EyeLookUp`), all with
//!   |r| > 0.99: yaw is positive toward the subject's right and pitch positive looking down.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use emoface::live::live_link::LiveLinkSender;
use emoface::{CONTROL_COUNT, Frame, Rig};

/// `EARFaceBlendShape` positions used here.
const EYE_LOOK_DOWN_LEFT: usize = 1;
const EYE_LOOK_IN_LEFT: usize = 2;
const EYE_LOOK_OUT_LEFT: usize = 3;
const EYE_LOOK_UP_LEFT: usize = 4;
const EYE_BLINK_LEFT: usize = 0;
const EYE_LOOK_DOWN_RIGHT: usize = 8;
const EYE_LOOK_IN_RIGHT: usize = 9;
const EYE_LOOK_OUT_RIGHT: usize = 10;
const EYE_LOOK_UP_RIGHT: usize = 11;
const JAW_OPEN: usize = 17;
const HEAD_YAW: usize = 52;
const LEFT_EYE_YAW: usize = 55;
const LEFT_EYE_PITCH: usize = 56;
const LEFT_EYE_ROLL: usize = 57;
const RIGHT_EYE_YAW: usize = 58;
const RIGHT_EYE_PITCH: usize = 59;

/// What `FAppleARKitLiveLinkRemoteListener::Tick` reads from one datagram.
struct Packet {
    version: u8,
    device_id: String,
    subject: String,
    frame: i32,
    subframe: f32,
    rate: (i32, i32),
    values: Vec<f32>,
}

/// `FNboSerializeFromBuffer`: big-endian reads that fail past the end (`HasOverflow`).
struct FromBuffer<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl FromBuffer<'_> {
    fn take(&mut self, n: usize) -> &[u8] {
        let out = self
            .bytes
            .get(self.at..self.at + n)
            .expect("packet overflow");
        self.at += n;
        out
    }
    fn u8(&mut self) -> u8 {
        self.take(1)[0]
    }
    fn i32(&mut self) -> i32 {
        i32::from_be_bytes(self.take(4).try_into().unwrap())
    }
    fn f32(&mut self) -> f32 {
        f32::from_be_bytes(self.take(4).try_into().unwrap())
    }
    /// An `FName`/`FString`: i32 length, then the UTF-8 bytes.
    fn name(&mut self) -> String {
        let len = self.i32();
        assert!(len >= 0, "negative string length {len}");
        String::from_utf8(self.take(len as usize).to_vec()).unwrap()
    }
}

fn decode(bytes: &[u8]) -> Packet {
    // `BytesRead > MIN_BLEND_SHAPE_PACKET_SIZE`: version, frame time, count, 61 floats and two
    // one-character names (TCHAR, 2 bytes).
    assert!(
        bytes.len() > 1 + 16 + 1 + 61 * 4 + 2 + 2,
        "Unreal ignores a short packet"
    );
    let mut b = FromBuffer { bytes, at: 0 };
    let version = b.u8();
    assert_eq!(
        version, 6,
        "PacketVer != BLEND_SHAPE_PACKET_VER: Unreal drops the packet"
    );
    let device_id = b.name();
    let subject = b.name();
    let frame = b.i32();
    let subframe = b.f32();
    let rate = (b.i32(), b.i32());
    let count = b.u8() as usize;
    assert_eq!(
        count, 61,
        "BlendShapeCount != EARFaceBlendShape::MAX: dropped"
    );
    let values = (0..count).map(|_| b.f32()).collect();
    assert_eq!(b.at, bytes.len(), "nothing after the values");
    Packet {
        version,
        device_id,
        subject,
        frame,
        subframe,
        rate,
        values,
    }
}

fn frame_with(values: &[(&str, f32)]) -> Frame {
    let rig = Rig::metahuman();
    let mut f = [0.0; CONTROL_COUNT];
    for &(name, v) in values {
        f[rig.column(name)] = v;
    }
    f
}

/// Send `frames` (paced) to a loopback receiver and decode what arrives.
fn round_trip(subject: &str, frames: &[Frame]) -> (Vec<Packet>, Vec<usize>, Duration) {
    let receiver = UdpSocket::bind("127.0.0.1:0").unwrap();
    receiver
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut sender = LiveLinkSender::new(receiver.local_addr().unwrap(), subject).unwrap();
    let start = Instant::now();
    for f in frames {
        sender.send_paced(f).unwrap();
    }
    let elapsed = start.elapsed();
    let mut buf = [0u8; 2048];
    let mut packets = Vec::new();
    let mut sizes = Vec::new();
    while packets.len() < frames.len() {
        let n = match receiver.recv_from(&mut buf) {
            Ok((n, _)) => n,
            // A signal may interrupt the wait on a loaded machine: wait again.
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => panic!("no Live Link packet: {e}"),
        };
        sizes.push(n);
        packets.push(decode(&buf[..n]));
    }
    (packets, sizes, elapsed)
}

/// Seconds since local midnight, from the system's clock and time zone (`date +%H:%M:%S`), or `None`
/// where `date` is missing.
fn local_seconds_of_day() -> Option<f64> {
    let out = std::process::Command::new("date")
        .arg("+%H %M %S")
        .output()
        .ok()?;
    let text = String::from_utf8(out.stdout).ok()?;
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|p| p.parse().ok())
        .collect::<Option<_>>()?;
    (v.len() == 3).then(|| v[0] * 3600.0 + v[1] * 60.0 + v[2])
}

#[test]
fn packets_are_what_unreals_listener_reads_and_what_the_app_sends() {
    let open = frame_with(&[
        ("CTRL_C_jaw-translateY", 0.5),
        ("CTRL_L_eye_blink-translateY", 1.0),
    ]);
    let frames = [[0.0; CONTROL_COUNT], open, open];
    let before = local_seconds_of_day();
    let (packets, sizes, elapsed) = round_trip("Ahmeds_iPhone", &frames);
    // Paced at 60 fps: the third frame leaves no earlier than 2/60 s after the first.
    assert!(elapsed >= Duration::from_millis(33));
    // The capture's packets are 319 bytes with a 36-character id and this 13-byte subject.
    assert_eq!(sizes, [319, 319, 319]);
    for (i, p) in packets.iter().enumerate() {
        assert_eq!(p.version, 6);
        assert_eq!(
            p.device_id.len(),
            36,
            "a UUID, as the app sends: {}",
            p.device_id
        );
        assert_eq!(p.device_id.matches('-').count(), 4);
        assert_eq!(
            p.device_id, packets[0].device_id,
            "one device across packets"
        );
        assert_eq!(p.subject, "Ahmeds_iPhone");
        assert_eq!(p.rate, (60, 1));
        // Consecutive frames at 60/1 with the same fractional sub-frame, as in the capture.
        assert_eq!(p.frame, packets[0].frame + i as i32);
        assert_eq!(p.subframe, packets[0].subframe);
        assert!((0.0..1.0).contains(&p.subframe));
        assert_eq!(p.values.len(), 61);
    }
    // The frame number is the time of day (the capture's 1095835 is 05:04:23.9), not 0, 1, 2.
    let of_day = (f64::from(packets[0].frame) + f64::from(packets[0].subframe)) / 60.0;
    assert!(of_day > 0.0 && of_day < 86_400.0);
    if let Some(before) = before {
        // Within a few seconds of the clock (allowing for midnight passing during the test).
        let gap = (of_day - before).rem_euclid(86_400.0);
        assert!(gap < 5.0, "frame time {of_day} s of day, clock {before} s");
    }
    assert_eq!(packets[0].values[JAW_OPEN], 0.0);
    assert!(
        packets[1].values[JAW_OPEN] > 0.2,
        "jaw open reaches JawOpen"
    );
    assert!(
        packets[1].values[EYE_BLINK_LEFT] > 0.9,
        "a shut left eye is EyeBlinkLeft"
    );
}

#[test]
fn eye_rotations_have_the_signs_and_scale_of_the_capture() {
    // The face board's +X is the character's own left, +Y up (emoface's rig conventions): gaze to
    // the subject's right and down, then to the left and up, then one eye on its own.
    let right_down = frame_with(&[
        ("CTRL_C_eye-translateX", -0.6),
        ("CTRL_C_eye-translateY", -0.4),
    ]);
    let left_up = frame_with(&[
        ("CTRL_C_eye-translateX", 0.3),
        ("CTRL_C_eye-translateY", 0.5),
    ]);
    let left_eye_only = frame_with(&[("CTRL_L_eye-translateX", 0.8)]);
    let (packets, _, _) = round_trip("emoface", &[right_down, left_up, left_eye_only]);

    // The capture's fits, with their spread: yaw 0.57-0.61 rad, pitch 0.611-0.617 rad per unit.
    let yaw_ok = |k: f32| (0.565..=0.615).contains(&k);
    let pitch_ok = |k: f32| (0.605..=0.62).contains(&k);
    for (i, p) in packets.iter().enumerate() {
        let v = &p.values;
        let left_h = v[EYE_LOOK_OUT_LEFT] - v[EYE_LOOK_IN_LEFT];
        let right_h = v[EYE_LOOK_OUT_RIGHT] - v[EYE_LOOK_IN_RIGHT];
        let left_v = v[EYE_LOOK_DOWN_LEFT] - v[EYE_LOOK_UP_LEFT];
        let right_v = v[EYE_LOOK_DOWN_RIGHT] - v[EYE_LOOK_UP_RIGHT];
        for (what, rotation, look, sign, ok) in [
            (
                "LeftEyeYaw",
                v[LEFT_EYE_YAW],
                left_h,
                -1.0,
                &yaw_ok as &dyn Fn(f32) -> bool,
            ),
            ("RightEyeYaw", v[RIGHT_EYE_YAW], right_h, 1.0, &yaw_ok),
            ("LeftEyePitch", v[LEFT_EYE_PITCH], left_v, 1.0, &pitch_ok),
            ("RightEyePitch", v[RIGHT_EYE_PITCH], right_v, 1.0, &pitch_ok),
        ] {
            if look == 0.0 {
                assert_eq!(rotation, 0.0, "packet {i} {what}");
                continue;
            }
            let slope = rotation / look * sign;
            assert!(ok(slope), "packet {i} {what}: {rotation} for look {look}");
        }
        assert_eq!(v[LEFT_EYE_ROLL], 0.0);
        assert_eq!(
            &v[HEAD_YAW..HEAD_YAW + 3],
            [0.0; 3],
            "the head does not move"
        );
    }
    // Toward the subject's right: both yaws positive (left eye in, right eye out); looking down:
    // positive pitch.
    let v = &packets[0].values;
    assert!(v[EYE_LOOK_IN_LEFT] > 0.5 && v[EYE_LOOK_OUT_RIGHT] > 0.5);
    assert!(v[LEFT_EYE_YAW] > 0.3 && v[RIGHT_EYE_YAW] > 0.3);
    assert!(v[LEFT_EYE_PITCH] > 0.2 && v[RIGHT_EYE_PITCH] > 0.2);
    let v = &packets[1].values;
    assert!(v[LEFT_EYE_YAW] < -0.15 && v[RIGHT_EYE_YAW] < -0.15);
    assert!(v[LEFT_EYE_PITCH] < -0.25 && v[RIGHT_EYE_PITCH] < -0.25);
    let v = &packets[2].values;
    assert!(v[LEFT_EYE_YAW] < -0.4, "the left eye alone looks out");
    assert_eq!(v[RIGHT_EYE_YAW], 0.0);
}

#[test]
fn subject_names_fit_unreals_receive_buffer() {
    // MAX_BLEND_SHAPE_PACKET_SIZE leaves room for names of up to 256 characters.
    let addr = "127.0.0.1:9".parse().unwrap();
    assert!(LiveLinkSender::new(addr, &"s".repeat(256)).is_ok());
    for bad in [String::new(), "s".repeat(257)] {
        let err = LiveLinkSender::new(addr, &bad).err().expect("refused");
        assert!(err.to_string().contains("subject name"), "{err}");
    }
}
