//! `emoface`: the command-line shell over the emoface library.
//!
//! ```sh
//! emoface animate speech.wav --emotion happy:0.8 -o face.csv
//! emoface post face.csv --no-gaze -o calm.txt
//! emoface export face.csv -o face.anim
//! emoface preview face.csv --audio speech.wav -o face.html
//! ```
//!
//! (`tests/cli.rs` runs these lines on a committed clip.) This file parses the command line and
//! hands each subcommand to its file in `commands/`; the flags several share (the engine, the clip,
//! the post-processing, the output file) have a file each beside it.

mod clip;
mod commands;
mod engine;
mod output;
mod post_args;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use commands::{
    animate, batch, blink, controls, convert, dataset, eval, export, fit_acoustic, inspect, live,
    post, preview, serve, train,
};

/// Speech in, emotional MetaHuman face animation out.
///
/// emoface implements EmoFace (IEEE VR 2024): from a speech clip and an emotion it writes 60 frames a
/// second of the 174 MetaHuman face-board controller values. Without a model file it uses its built-in
/// weights-free engine, which reads the mouth from the audio itself and works for any language.
#[derive(Parser)]
#[command(
    name = "emoface",
    version,
    propagate_version = true,
    max_term_width = 100
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Animate a speech clip: `emoface animate speech.wav --emotion happy -o out.txt`.
    ///
    /// Reads WAV, AIFF, CAF, FLAC, MP1/MP2/MP3, Ogg Vorbis and Opus, M4A/MP4/MOV (AAC, ALAC) and
    /// MKV/WebM at any sample rate (a video's audio track; the video is ignored), mixes to mono and
    /// resamples to 16 kHz. Writes T = floor(seconds * 60) frames. The output format
    /// follows OUT's extension: .txt is the reference EmoFace text format (no header, 174 values a line),
    /// .csv has a header of control names and a time column, .json holds fps, control names and frames;
    /// `-o -` writes the reference format to standard output; the exports and previews of `emoface
    /// export` and `emoface preview` are written by their extensions too (previews with the speech).
    /// Then the post-processing of the paper runs:
    /// Savitzky-Golay smoothing, blinks and gaze (each can be turned off or tuned).
    Animate(animate::AnimateArgs),
    /// Apply the post-processing (smoothing, blinks, gaze) to an existing animation file.
    ///
    /// Reads and writes any of the formats (.txt, .csv, .json; `-o -` for the reference format on
    /// standard output), e.g. `emoface post raw.txt --no-gaze -o final.csv`.
    Post(post::PostCommandArgs),
    /// Measure blink behaviour from face landmarks and fit the blink controller's distribution.
    #[command(subcommand)]
    Blink(blink::BlinkCommand),
    /// Write an animation file for Maya, Unreal or ARKit: `emoface export anim.txt -o face.anim`.
    ///
    /// Formats (by OUT's extension, or --to): .anim is Maya's animImportExport ASCII format (one curve
    /// per face-board attribute, 60 fps, pasted onto the selection in the file's order), .atom the
    /// same curves for Maya's atomImportExport (matched to the scene's nodes by name), .py a Maya
    /// Python script that keys the face board, .ue.csv an Unreal CurveTable, .arkit.csv a Live Link
    /// Face take and .arkit.json the 52 ARKit blendshapes with head and eye rotations. `animate` and
    /// `post` write them too, by the same extensions.
    Export(export::ExportArgs),
    /// Draw an animation: `emoface preview anim.txt --audio speech.wav -o face.html`.
    ///
    /// .png plots the main control curves under the waveform, .gif and .mp4 show a drawn face moved by
    /// the controls (MP4 with the speech, through ffmpeg), .html is a self-contained player of the face
    /// and the curves in sync with the speech.
    Preview(preview::PreviewArgs),
    /// Animate many clips from a manifest, in parallel: `emoface batch clips.csv -o out/`.
    ///
    /// The manifest (CSV with a header, or JSON Lines) has a row per clip: audio (required), emotion or
    /// timeline, output name, model, formats (extensions such as txt;anim;html), seed. Items whose
    /// outputs all exist are skipped, so a run that was stopped goes on where it was; --shard I/N splits
    /// a manifest across machines. A summary (items, failures with reasons, hours of speech,
    /// throughput) is printed and written to DIR/batch-summary.json.
    Batch(batch::BatchArgs),
    /// Join the summaries of a sharded batch run: `emoface batch-summary out/`.
    ///
    /// Reads every shard's DIR/batch-summary-<i>-of-<n>.json, checks that all n are there, and
    /// writes their sum as DIR/batch-summary.json (items, failures in manifest order, hours of
    /// speech, the longest shard's wall time). Exits 1 when a shard is missing or an item failed.
    BatchSummary(batch::BatchSummaryArgs),
    /// List the 174 controls in column order with their region and range.
    Controls,
    /// Serve emoface over HTTP (POST /v1/animate) and WebSocket (/v1/stream); see docs/openapi.yaml.
    Serve(serve::ServeArgs),
    /// Stream a clip or live microphone audio through the streaming engine to Unreal over Live Link:
    /// `emoface live speech.wav --emotion happy --live-link 127.0.0.1:11111`.
    Live(live::LiveArgs),
    /// Check an EmoFace checkpoint and write it as safetensors with its form and sizes:
    /// `emoface convert emoface.pth emoface.safetensors`.
    Convert(convert::ConvertArgs),
    /// Show a checkpoint's format, form, sizes and parameter count.
    Inspect(inspect::InspectArgs),
    /// Check a dataset of speech clips with their controls: `emoface dataset check DATA`.
    #[command(subcommand)]
    Dataset(dataset::DatasetCommand),
    /// Measure models on data: `emoface eval --model emoface.pth --data DATA`.
    ///
    /// On a dataset of the 174 controls: the mean absolute error (full face, mouth, eye; per emotion).
    /// Each model runs on every clip's audio with the clip's emotion; its raw output (before
    /// smoothing, blinks and gaze) is compared with the clip's controls, the error of a region pooled
    /// over every labelled frame of every clip and every column of the region.
    ///
    /// On performance data (real curves of another rig: a performance manifest, or a Live Link Face
    /// take with its audio): lip sync, per clip and per set. Each model animates the audio as
    /// `animate --emotion neutral --no-blink --no-gaze` does; reported are jaw r, rounding r, the
    /// lag that maximises jaw r and the r there, next to the jaw r of the speech's loudness envelope.
    ///
    /// --model takes a checkpoint, a readout of the weights-free engine (.json, from `emoface
    /// fit-acoustic`) or `acoustic` for the weights-free engine as shipped (the default), and may be
    /// repeated to compare models side by side.
    Eval(eval::EvalArgs),
    /// Train the EmoFace network on a dataset: `emoface train --data DATA --out RUN/`.
    ///
    /// As the paper: Adam (lr 1e-5), StepLR (100 epochs, 0.995), MSE over the 174 values, batch 1
    /// (--accumulate N averages N clips' gradients per step), the conv feature extractor frozen,
    /// wav2vec 2.0 from a Hugging Face checkpoint (--wav2vec2) or random. Writes RUN/last.safetensors
    /// after every epoch and RUN/best.safetensors at the best validation MAE (both load with
    /// `animate --model`), RUN/metrics.jsonl, RUN/loss.png and the training state, from which
    /// `--resume RUN` continues exactly, after a kill too.
    Train(Box<train::TrainArgs>),
    /// Fit the weights-free engine's readout on performance data: `emoface fit-acoustic --data
    /// DATA -o actor.json`.
    ///
    /// DATA is a performance manifest (as `eval` takes). The readout (jaw opening and lip rounding
    /// from the engine's level, voicing and F1 cues) is fitted by ridge regression on every clip as
    /// recorded and in copies with noise and in rooms. `animate --model actor.json` (and every
    /// command that takes --model) animates with it. --held-out also fits without each set and
    /// each speaker and scores what was left out: the figures that say how a readout will do on
    /// voices it never heard.
    FitAcoustic(fit_acoustic::FitAcousticArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Animate(args) => animate::run(args),
        Command::Post(args) => post::run(args),
        Command::Blink(cmd) => blink::run(cmd),
        Command::Export(args) => export::export(args),
        Command::Preview(args) => preview::preview(args),
        Command::Batch(args) => args.device().and_then(|device| {
            batch::batch(args, &|model| batch::batch_engine(model, device.clone()))
        }),
        Command::BatchSummary(args) => batch::batch_summary(args),
        Command::Controls => controls::run(),
        Command::Serve(args) => serve::serve(args),
        Command::Live(args) => live::live(args),
        Command::Convert(args) => convert::convert(args),
        Command::Inspect(args) => inspect::inspect(args),
        Command::Dataset(cmd) => dataset::run(cmd),
        Command::Eval(args) => eval::eval(args),
        Command::Train(args) => train::run(*args),
        Command::FitAcoustic(args) => fit_acoustic::fit_acoustic(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes on one line, leaving out causes that a message already quotes.
pub(crate) fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !line.contains(&text) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(&text);
        }
    }
    line
}
