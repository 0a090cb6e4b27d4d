//! `emoface animate`: a clip through the pipeline to a file, Live Link, or both.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use emoface::engine::AcousticSettings;
use emoface::pipeline::{self, EmotionSpec};
use indicatif::{ProgressBar, ProgressStyle};

use crate::clip::ClipArgs;
use crate::engine::ModelArgs;
use crate::output::{output_kind, write_output};
use crate::post_args::PostArgs;

#[derive(Args)]
pub struct AnimateArgs {
    /// Speech clip or video (WAV, AIFF, CAF, FLAC, MP1/MP2/MP3, Ogg, Opus, M4A, MP4, MOV, MKV, WebM).
    audio: PathBuf,
    /// Emotion for the whole clip: angry, disgust, fear, happy, neutral, sad, surprise, or an id 0-6,
    /// optionally with an intensity from 0 to 1: `happy:0.6`.
    #[arg(
        short,
        long,
        default_value = "neutral",
        conflicts_with = "emotion_timeline"
    )]
    emotion: String,
    /// Emotion changes over time: `time:emotion[:intensity]` keys, e.g. `0:neutral,1.5:happy:0.8,4:sad`.
    /// Each change fades in over --transition seconds from its key's time.
    #[arg(long, value_name = "KEYS")]
    emotion_timeline: Option<String>,
    /// Length of the fade between timeline keys, in seconds.
    #[arg(long, default_value_t = emoface::emotion::DEFAULT_TRANSITION_S, value_name = "SECONDS")]
    transition: f64,
    /// Output file: .txt, .csv, .json (animation), .anim, .atom, .py, .ue.csv, .arkit.csv,
    /// .arkit.json (exports), .png, .gif, .mp4, .html (previews), or - for the reference format on
    /// standard output.
    #[arg(short, long, value_name = "OUT", required_unless_present = "live_link")]
    output: Option<PathBuf>,
    /// Frames the mouth moves earlier than the timing it learned from real performances
    /// (weights-free engine; each adds 17 ms of look-ahead).
    #[arg(long, default_value_t = AcousticSettings::default().lead_frames, value_name = "FRAMES")]
    lead_frames: usize,
    /// Scale of speech motion (weights-free engine); 1 is as designed.
    #[arg(long, default_value_t = AcousticSettings::default().mouth_gain, value_name = "GAIN")]
    mouth_gain: f32,
    /// Also play the animation in real time to a Live Link Face receiver (Unreal's Live Link source),
    /// e.g. 127.0.0.1:11111; -o may then be left out.
    #[arg(long, value_name = "ADDR")]
    live_link: Option<std::net::SocketAddr>,
    /// Subject name Unreal shows for the Live Link source.
    #[arg(long, default_value = "emoface", value_name = "NAME")]
    live_link_subject: String,
    #[command(flatten)]
    clip: ClipArgs,
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    post: PostArgs,
}

/// Clips at least this long get a progress bar.
const PROGRESS_MIN_S: f64 = 20.0;

pub fn run(args: AnimateArgs) -> Result<()> {
    let format = args.output.as_deref().map(output_kind).transpose()?;
    // --emotion has a default, so a timeline, when given, is what was asked for.
    let emotion = match &args.emotion_timeline {
        Some(keys) => EmotionSpec::Timeline(keys.clone()),
        None => EmotionSpec::Constant(args.emotion.clone()),
    }
    .track(args.transition)?;
    let post = args.post.settings()?;
    if args.live_link.is_some() {
        emoface::live::live_link::check_subject(&args.live_link_subject)?;
    }
    let engine = args.model.engine(AcousticSettings {
        lead_frames: args.lead_frames,
        mouth_gain: args.mouth_gain,
    })?;
    let speech = args.clip.load(&args.audio)?;

    let bar = (speech.duration_s() >= PROGRESS_MIN_S).then(|| {
        let bar = ProgressBar::new(speech.frame_count() as u64);
        bar.set_style(
            ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_message(format!("animating {:.0} s", speech.duration_s()));
        bar
    });
    let mut report = |done: usize, _total: usize| {
        if let Some(bar) = &bar {
            bar.set_position(done as u64);
        }
    };
    let anim =
        pipeline::animate_with_progress(engine.as_ref(), &speech, &emotion, &post, &mut report);
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let anim = anim?;
    if let (Some(path), Some(format)) = (&args.output, format) {
        write_output(&anim, Some(&speech), path, format)?;
    }
    if let Some(addr) = args.live_link {
        super::live::play(&anim, addr, &args.live_link_subject)?;
    }
    Ok(())
}
