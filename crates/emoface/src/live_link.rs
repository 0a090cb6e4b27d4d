//! Live Link Face output: the UDP packets that Apple's Live Link Face app sends to Unreal Engine in
//! ARKit mode, so that a MetaHuman follows emoface with no plugin (Unreal's Live Link window, source
//! "Live Link Face", default port 11111).
//!
//! A packet, as the public PyLiveLinkFace encoder writes it:
//!
//! | field | encoding |
//! |---|---|
//! | version | u32 little-endian, 6 |
//! | device id | UTF-8 `"$"` + a UUID, no length prefix |
//! | subject name | i32 big-endian length, then UTF-8 |
//! | frame time | i32 frame, f32 sub-frame, i32 fps numerator, i32 denominator (big-endian) |
//! | values | u8 count (61), then 61 f32 big-endian: the 52 ARKit blendshapes in Apple's order, head yaw, pitch, roll, left eye yaw, pitch, roll, right eye yaw, pitch, roll |
//!
//! The 61 values come from [`crate::arkit::live_link_values`], the same mapping as the ARKit exports.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::animation::{FPS, Frame};
use crate::arkit;

/// Protocol version of the packets written here.
pub const VERSION: u32 = 6;
/// Values in a packet: 52 blendshapes and 9 rotations.
pub const VALUE_COUNT: usize = arkit::BLENDSHAPE_COUNT + arkit::ROTATION_COUNT;
/// Live Link Face's default port.
pub const DEFAULT_PORT: u16 = 11111;

/// A problem sending Live Link packets.
#[derive(Debug, Error)]
pub enum LiveLinkError {
    #[error("cannot open a UDP socket to send Live Link packets to {addr}: {source}")]
    Socket {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot send a Live Link packet to {addr}: {source}")]
    Send {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
}

/// Encode one packet for animation frame `frame_number` at 60 fps.
pub fn encode(
    device_id: &str,
    subject: &str,
    frame_number: i32,
    values: &[f32; VALUE_COUNT],
) -> Vec<u8> {
    let mut out = Vec::with_capacity(64 + device_id.len() + subject.len() + 4 * VALUE_COUNT);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(device_id.as_bytes());
    out.extend_from_slice(&(subject.len() as i32).to_be_bytes());
    out.extend_from_slice(subject.as_bytes());
    out.extend_from_slice(&frame_number.to_be_bytes());
    out.extend_from_slice(&0f32.to_be_bytes());
    out.extend_from_slice(&(FPS as i32).to_be_bytes());
    out.extend_from_slice(&1i32.to_be_bytes());
    out.push(VALUE_COUNT as u8);
    for v in values {
        out.extend_from_slice(&v.to_be_bytes());
    }
    out
}

/// Sends frames to one Live Link receiver, paced at 60 fps when asked to.
pub struct LiveLinkSender {
    socket: UdpSocket,
    addr: SocketAddr,
    device_id: String,
    subject: String,
    sent: i32,
    clock: Option<Instant>,
}

impl LiveLinkSender {
    /// A sender to `addr` under a subject name (the name Unreal lists, e.g. "emoface").
    pub fn new(addr: SocketAddr, subject: &str) -> Result<Self, LiveLinkError> {
        let local: SocketAddr = if addr.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            ([0u16; 8], 0).into()
        };
        let socket =
            UdpSocket::bind(local).map_err(|source| LiveLinkError::Socket { addr, source })?;
        // A stable id per subject, so Unreal keeps one source across runs.
        let device_id = format!("${}", uuid_like(subject));
        Ok(Self {
            socket,
            addr,
            device_id,
            subject: subject.to_string(),
            sent: 0,
            clock: None,
        })
    }

    /// Send one frame now.
    pub fn send(&mut self, frame: &Frame) -> Result<(), LiveLinkError> {
        let packet = encode(
            &self.device_id,
            &self.subject,
            self.sent,
            &arkit::live_link_values(frame),
        );
        self.socket
            .send_to(&packet, self.addr)
            .map_err(|source| LiveLinkError::Send {
                addr: self.addr,
                source,
            })?;
        self.sent += 1;
        Ok(())
    }

    /// Send one frame at its time on a 60 fps clock that starts with the first frame (sleeping until
    /// then), so that a file plays back in real time.
    pub fn send_paced(&mut self, frame: &Frame) -> Result<(), LiveLinkError> {
        let start = *self.clock.get_or_insert_with(Instant::now);
        let due = start + Duration::from_secs_f64(f64::from(self.sent) / f64::from(FPS));
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        self.send(frame)
    }

    /// Frames sent so far.
    pub fn frames_sent(&self) -> i32 {
        self.sent
    }
}

/// A UUID-shaped id derived from a name (FNV-1a), stable across runs.
fn uuid_like(name: &str) -> String {
    let mut h: u128 = 0x6c62272e07bb014262b821756295c58d;
    for b in name.bytes().chain(*b"emoface") {
        h ^= u128::from(b);
        h = h.wrapping_mul(0x0000000001000000000000000000013B);
    }
    let hex = format!("{h:032X}");
    format!(
        "{}-{}-{}-{}-{}",
        &hex[..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..]
    )
}
