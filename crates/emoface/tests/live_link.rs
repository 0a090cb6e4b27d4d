//! Live Link Face packets on loopback, read back by a decoder written from the format description
//! (PyLiveLinkFace's encoder), not from the code under test.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use emoface::arkit;
use emoface::live_link::LiveLinkSender;
use emoface::{CONTROL_COUNT, Rig};

struct Packet {
    version: u32,
    device_id: String,
    subject: String,
    frame: i32,
    subframe: f32,
    fps: (i32, i32),
    values: Vec<f32>,
}

fn be_i32(b: &[u8]) -> i32 {
    i32::from_be_bytes(b.try_into().unwrap())
}

/// The device id is `$` and a 36-character UUID, with no length prefix.
fn decode(b: &[u8]) -> Packet {
    let version = u32::from_le_bytes(b[0..4].try_into().unwrap());
    let device_id = String::from_utf8(b[4..41].to_vec()).unwrap();
    let name_len = be_i32(&b[41..45]) as usize;
    let subject = String::from_utf8(b[45..45 + name_len].to_vec()).unwrap();
    let mut p = 45 + name_len;
    let frame = be_i32(&b[p..p + 4]);
    let subframe = f32::from_be_bytes(b[p + 4..p + 8].try_into().unwrap());
    let fps = (be_i32(&b[p + 8..p + 12]), be_i32(&b[p + 12..p + 16]));
    p += 16;
    let count = b[p] as usize;
    p += 1;
    let values = (0..count)
        .map(|i| f32::from_be_bytes(b[p + 4 * i..p + 4 * i + 4].try_into().unwrap()))
        .collect();
    assert_eq!(b.len(), p + 4 * count, "nothing after the values");
    Packet {
        version,
        device_id,
        subject,
        frame,
        subframe,
        fps,
        values,
    }
}

#[test]
fn packets_follow_the_live_link_face_layout() {
    let receiver = UdpSocket::bind("127.0.0.1:0").unwrap();
    receiver
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut sender = LiveLinkSender::new(receiver.local_addr().unwrap(), "emoface").unwrap();
    let rig = Rig::metahuman();
    let mut open = [0.0f32; CONTROL_COUNT];
    open[rig.column("CTRL_C_jaw-translateY")] = 0.5;
    open[rig.column("CTRL_L_eye_blink-translateY")] = 1.0;
    let frames = [[0.0f32; CONTROL_COUNT], open, open];
    let start = Instant::now();
    for f in &frames {
        sender.send_paced(f).unwrap();
    }
    let mut buf = [0u8; 2048];
    let mut packets = Vec::new();
    for _ in 0..3 {
        let (n, _) = receiver.recv_from(&mut buf).unwrap();
        packets.push(decode(&buf[..n]));
    }
    // Paced at 60 fps: the third frame leaves no earlier than 2/60 s after the first.
    assert!(start.elapsed() >= Duration::from_millis(33));
    let jaw_open = arkit::NAMES.iter().position(|n| *n == "JawOpen").unwrap();
    let blink_left = arkit::NAMES
        .iter()
        .position(|n| *n == "EyeBlinkLeft")
        .unwrap();
    for (i, p) in packets.iter().enumerate() {
        assert_eq!(p.version, 6);
        assert!(
            p.device_id.starts_with('$') && p.device_id.len() == 37,
            "{}",
            p.device_id
        );
        assert_eq!(
            p.device_id, packets[0].device_id,
            "one device across packets"
        );
        assert_eq!(p.subject, "emoface");
        assert_eq!(p.frame, i as i32);
        assert_eq!(p.subframe, 0.0);
        assert_eq!(p.fps, (60, 1));
        assert_eq!(p.values.len(), 61);
        assert_eq!(p.values, arkit::live_link_values(&frames[i]).to_vec());
    }
    assert_eq!(packets[0].values[jaw_open], 0.0);
    assert!(
        packets[1].values[jaw_open] > 0.2,
        "jaw open reaches JawOpen"
    );
    assert!(
        packets[1].values[blink_left] > 0.9,
        "a shut left eye is EyeBlinkLeft"
    );
}
