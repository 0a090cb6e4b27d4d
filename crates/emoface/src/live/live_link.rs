//! Live Link Face output: the UDP packets that Apple's Live Link Face app sends to Unreal Engine in
//! ARKit mode, so that a MetaHuman follows emoface with no plugin (Unreal's Live Link window, source
//! "Live Link Face", default port 11111).
//!
//! A packet, as Unreal's listener reads it (`FAppleARKitLiveLinkRemoteListener::Tick` in
//! `AppleARKitLiveLinkSource.cpp`, through `FNboSerializeFromBuffer`, network byte order):
//!
//! | field | encoding |
//! |---|---|
//! | version | u8, 6 (`BLEND_SHAPE_PACKET_VER`) |
//! | device id | an `FName`: i32 big-endian byte length, then the UTF-8 bytes (a 36-character UUID, as the app sends) |
//! | subject name | the same |
//! | frame time | an `FQualifiedFrameTime`: i32 frame number, f32 sub-frame (0 <= s < 1), i32 rate numerator, i32 denominator (big-endian) |
//! | values | u8 count (61), then 61 f32 big-endian: the 52 ARKit blendshapes in `EARFaceBlendShape` order, head yaw, pitch, roll, left eye yaw, pitch, roll, right eye yaw, pitch, roll |
//!
//! Unreal drops a packet whose version is not 6 or whose count is not 61. The 61 values come from
//! [`crate::exports::arkit::mapping::live_link_values`], the mapping of the ARKit exports, in the app's conventions.
//!
//! # Frame time
//! As the app does, a packet carries the time of day on the local clock, counted in frames of the
//! stream's rate (60/1) with the fraction of a frame in the sub-frame: a Live Link source in timecode
//! mode lines emoface's frames up with Unreal's own time-of-day timecode. Frame `n` of a stream is
//! `n / 60` s after the time of day at which the stream's first frame was sent, so the frame numbers
//! count up by one and the sub-frame stays the same from packet to packet.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use chrono::Timelike;
use thiserror::Error;

use crate::animation::{FPS, Frame};
use crate::exports::arkit::mapping as arkit;

/// Protocol version of the packets written here (`BLEND_SHAPE_PACKET_VER`).
pub const VERSION: u8 = 6;
/// Values in a packet: 52 blendshapes and 9 rotations.
pub const VALUE_COUNT: usize = arkit::BLENDSHAPE_COUNT + arkit::ROTATION_COUNT;
/// Live Link Face's default port.
pub const DEFAULT_PORT: u16 = 11111;

/// Seconds in a day: frame numbers start again at midnight, as a time-of-day timecode does.
const SECONDS_PER_DAY: f64 = 86_400.0;

/// Longest subject name, in bytes: Unreal's receive buffer (`MAX_BLEND_SHAPE_PACKET_SIZE`) holds
/// names of up to 256 characters, and drops the rest of a longer packet.
pub const MAX_SUBJECT_BYTES: usize = 256;

/// A problem sending Live Link packets.
#[derive(Debug, Error)]
pub enum LiveLinkError {
    #[error(
        "Live Link subject name {0:?}: give 1 to {MAX_SUBJECT_BYTES} bytes (Unreal lists the source under it)"
    )]
    Subject(String),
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

/// A packet's time: a whole frame number and the fraction of a frame, at 60 frames a second.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameTime {
    /// Whole frames since midnight.
    pub frame: i32,
    /// Fraction of the next frame, 0 <= sub-frame < 1.
    pub subframe: f32,
}

impl FrameTime {
    /// The time `seconds` after midnight (taken modulo a day).
    pub fn from_seconds_of_day(seconds: f64) -> FrameTime {
        let frames = seconds.rem_euclid(SECONDS_PER_DAY) * f64::from(FPS);
        let whole = frames.floor();
        FrameTime {
            frame: whole as i32,
            // An f32 just below 1 can round up to 1; keep the sub-frame inside its range.
            subframe: ((frames - whole) as f32).min(1.0 - f32::EPSILON),
        }
    }
}

/// Seconds since midnight on the local clock.
fn local_seconds_of_day() -> f64 {
    let now = chrono::Local::now();
    // A leap second shows as nanoseconds past 1e9; it stays inside this second.
    let nanos = now.nanosecond().min(999_999_999);
    f64::from(now.num_seconds_from_midnight()) + f64::from(nanos) * 1e-9
}

/// Encode one packet: `values` at time `time` of a 60 fps stream.
pub fn encode(
    device_id: &str,
    subject: &str,
    time: FrameTime,
    values: &[f32; VALUE_COUNT],
) -> Vec<u8> {
    let mut out = Vec::with_capacity(32 + device_id.len() + subject.len() + 4 * VALUE_COUNT);
    out.push(VERSION);
    for name in [device_id, subject] {
        out.extend_from_slice(&(name.len() as i32).to_be_bytes());
        out.extend_from_slice(name.as_bytes());
    }
    out.extend_from_slice(&time.frame.to_be_bytes());
    out.extend_from_slice(&time.subframe.to_be_bytes());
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
    sent: u64,
    /// Local time of day, in seconds, at which the first frame was sent.
    start_of_day_s: Option<f64>,
    /// When frame number `.1` is due: the pacing clock's anchor.
    clock: Option<(Instant, u64)>,
}

/// A frame that reaches [`LiveLinkSender::send_paced`] later than this after its deadline restarts
/// the clock at itself: half a frame, so that the sleeps' overshoot never moves the clock.
const LATE: Duration = Duration::from_micros(8_333);

impl LiveLinkSender {
    /// A sender to `addr` under a subject name (the name Unreal lists, e.g. "emoface"; 1 to
    /// [`MAX_SUBJECT_BYTES`] bytes).
    pub fn new(addr: SocketAddr, subject: &str) -> Result<Self, LiveLinkError> {
        check_subject(subject)?;
        let local: SocketAddr = if addr.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            ([0u16; 8], 0).into()
        };
        let socket =
            UdpSocket::bind(local).map_err(|source| LiveLinkError::Socket { addr, source })?;
        Ok(Self {
            socket,
            addr,
            // A stable id per subject, so Unreal keeps one source across runs.
            device_id: uuid_like(subject),
            subject: subject.to_string(),
            sent: 0,
            start_of_day_s: None,
            clock: None,
        })
    }

    /// Send one frame now; its frame time is `n / 60` s after the first frame's.
    pub fn send(&mut self, frame: &Frame) -> Result<(), LiveLinkError> {
        let start = *self.start_of_day_s.get_or_insert_with(local_seconds_of_day);
        let time = FrameTime::from_seconds_of_day(start + self.sent as f64 / f64::from(FPS));
        let packet = encode(
            &self.device_id,
            &self.subject,
            time,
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

    /// Send one frame at its time on a 60 fps clock that starts with the first frame, sleeping until
    /// then. The deadlines are absolute (frame `n` at `n / 60` s after the clock's start), so the
    /// spacing stays an even 16.7 ms whatever each sleep overshoots. A frame that comes more than half
    /// a frame after its deadline (a stream that stalled, or computes in bursts) leaves at once and
    /// restarts the clock, so that the frames after it keep the even spacing instead of catching up
    /// in a burst.
    pub fn send_paced(&mut self, frame: &Frame) -> Result<(), LiveLinkError> {
        let now = Instant::now();
        let (start, first) = *self.clock.get_or_insert((now, self.sent));
        let due = start + Duration::from_secs_f64((self.sent - first) as f64 / f64::from(FPS));
        if now > due + LATE {
            self.clock = Some((now, self.sent));
        } else if let Some(wait) = due.checked_duration_since(now) {
            std::thread::sleep(wait);
        }
        self.send(frame)
    }

    /// Frames sent so far.
    pub fn frames_sent(&self) -> u64 {
        self.sent
    }
}

/// Check a subject name before any work: 1 to [`MAX_SUBJECT_BYTES`] bytes.
pub fn check_subject(subject: &str) -> Result<(), LiveLinkError> {
    if subject.is_empty() || subject.len() > MAX_SUBJECT_BYTES {
        return Err(LiveLinkError::Subject(subject.to_string()));
    }
    Ok(())
}

/// A UUID-shaped id (36 characters) derived from a name (FNV-1a), stable across runs.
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
