//! `emoface live`: live streaming to Unreal over Live Link; and the playing of a finished
//! animation there, for `animate --live-link`.

use std::io::Read;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use emoface::audio::pcm::{PcmDecoder, PcmEncoding};
use emoface::live::live_link::LiveLinkSender;
use emoface::live::stream::LiveStream;
use emoface::{EmotionLevel, EmotionTrack};

use crate::engine::StreamModelArgs;
use crate::post_args::PostArgs;

/// Play a finished animation to a Live Link receiver at 60 fps.
pub fn play(anim: &emoface::Animation, addr: SocketAddr, subject: &str) -> Result<()> {
    anim.check_finite()?;
    let mut sender = LiveLinkSender::new(addr, subject)?;
    eprintln!(
        "playing {:.1} s to Live Link at {addr} as \"{subject}\"",
        anim.duration_s()
    );
    for frame in anim.frames() {
        sender.send_paced(frame)?;
    }
    Ok(())
}

#[derive(Args)]
pub struct LiveArgs {
    /// Speech clip to play live (any format emoface reads), or - for raw mono s16le PCM on
    /// standard input (e.g. `arecord -f S16_LE -r 48000 -c 1 -t raw | emoface live - --rate 48000 ...`).
    audio: PathBuf,
    /// Sample rate of the raw PCM on standard input (with -), resampled to 16 kHz as it arrives
    /// [default: 16000].
    #[arg(long, value_name = "HZ")]
    rate: Option<u32>,
    /// Emotion, e.g. happy or happy:0.6.
    #[arg(short, long, default_value = "neutral")]
    emotion: String,
    /// Live Link Face receiver (Unreal's Live Link source), e.g. 127.0.0.1:11111.
    #[arg(long, value_name = "ADDR")]
    live_link: SocketAddr,
    /// Subject name Unreal shows for the Live Link source.
    #[arg(
        long = "live-link-subject",
        alias = "subject",
        default_value = "emoface",
        value_name = "NAME"
    )]
    subject: String,
    /// Audio chunk size in milliseconds (a file is fed at real-time pace, chunk by chunk).
    #[arg(long, default_value_t = 10)]
    chunk_ms: u64,
    #[command(flatten)]
    clip: crate::clip::ClipArgs,
    #[command(flatten)]
    engine: StreamModelArgs,
    #[command(flatten)]
    post: PostArgs,
}

pub fn live(args: LiveArgs) -> Result<()> {
    let emotion = EmotionTrack::constant(args.emotion.parse::<EmotionLevel>()?);
    let post = args.post.settings()?;
    if !(1..=1000).contains(&args.chunk_ms) {
        bail!(
            "--chunk-ms must be from 1 to 1000 milliseconds, got {}",
            args.chunk_ms
        );
    }
    let sender = LiveLinkSender::new(args.live_link, &args.subject)?;
    let engine = args.engine.engine()?;
    let stdin = args.audio.as_os_str() == "-";
    let rate = match (stdin, args.rate) {
        (false, Some(_)) => {
            bail!("--rate is the rate of raw PCM on standard input (-); a file says its own")
        }
        (_, rate) => rate.unwrap_or(emoface::audio::SAMPLE_RATE),
    };
    let mut live = LiveStream::new(engine.as_ref(), emotion, &post)?.with_input_rate(rate)?;
    eprintln!(
        "streaming to Live Link at {} as \"{}\" (algorithmic latency {:.0} ms)",
        args.live_link,
        args.subject,
        live.latency_s() * 1e3
    );
    // Frames come out of the stream when a chunk of audio arrives, so up to a chunk apart from
    // their place on the 60 fps grid: holding the first frame back by a chunk lets every frame
    // after it leave on its own deadline.
    let hold = Duration::from_millis(args.chunk_ms);
    let (frames, paced) = mpsc::channel::<emoface::Frame>();
    std::thread::scope(|scope| {
        let link = scope.spawn(move || pace(sender, paced, hold));
        // A send fails only once the link thread has stopped; its error is the one to report.
        let fed = feed(&args, rate, &mut live, &mut |f| frames.send(f).is_ok());
        drop(frames);
        let sent = link
            .join()
            .map_err(|_| anyhow::anyhow!("the Live Link sender stopped unexpectedly"))??;
        fed?;
        eprintln!("sent {sent} frames");
        Ok(())
    })
}

/// Send the frames that arrive on `frames` at an even 60 fps, the first `hold` after it arrives
/// (`LiveLinkSender::send_paced`: absolute deadlines, restarted by a late frame). Returns the number
/// of frames sent.
fn pace(
    mut sender: LiveLinkSender,
    frames: mpsc::Receiver<emoface::Frame>,
    hold: Duration,
) -> Result<u64> {
    for (i, frame) in frames.into_iter().enumerate() {
        if i == 0 {
            std::thread::sleep(hold);
        }
        sender.send_paced(&frame)?;
    }
    Ok(sender.frames_sent())
}

/// Push the audio (a file at real-time pace, or raw PCM from standard input) through the stream,
/// handing each frame to `emit`; stops early when `emit` returns false.
fn feed(
    args: &LiveArgs,
    rate: u32,
    live: &mut LiveStream<'_>,
    emit: &mut dyn FnMut(emoface::Frame) -> bool,
) -> Result<()> {
    let chunk = (u64::from(rate) * args.chunk_ms / 1000).max(1) as usize;
    let mut emitted = 0;
    // A non-finite frame is refused before it reaches the link, naming its index.
    let mut emit_all = |frames: Vec<emoface::Frame>| -> Result<bool> {
        emoface::animation::check_finite(&frames, emitted)?;
        emitted += frames.len();
        Ok(frames.into_iter().all(&mut *emit))
    };
    if args.audio.as_os_str() == "-" {
        let mut stdin = std::io::stdin().lock();
        let mut bytes = vec![0u8; chunk * 2];
        let mut pcm = PcmDecoder::new(PcmEncoding::S16);
        loop {
            let n = stdin
                .read(&mut bytes)
                .context("cannot read audio from standard input")?;
            if n == 0 {
                break;
            }
            let samples = pcm.push(&bytes[..n]);
            if !emit_all(live.push(&samples)?)? {
                return Ok(());
            }
        }
    } else {
        let speech = args.clip.load(&args.audio)?;
        let start = Instant::now();
        for (i, c) in speech.samples().chunks(chunk).enumerate() {
            // Feed the file as a microphone would: each chunk once its audio has "happened".
            let due = start + Duration::from_millis(args.chunk_ms * i as u64);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            if !emit_all(live.push(c)?)? {
                return Ok(());
            }
        }
    }
    emit_all(live.finish()?)?;
    Ok(())
}
