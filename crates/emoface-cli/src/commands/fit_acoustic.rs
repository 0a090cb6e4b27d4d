//! `emoface fit-acoustic`: fit the weights-free engine's readout on performance data, and measure it
//! on what each fit leaves out.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use emoface_train::Performance;
use emoface_train::acoustic::{FitOptions, Fitter, HeldOut, Split};
use emoface_train::lipsync::{self, DataKind};

use super::dataset::clip_bar;

#[derive(Args)]
pub struct FitAcousticArgs {
    /// Performance data: a performance manifest (.csv with audio, curves, set, jaw, rounding, and
    /// optionally speaker), or a folder with such a MANIFEST.csv.
    #[arg(long, value_name = "DATA")]
    data: PathBuf,
    /// The readout file to write (.json); `emoface animate --model OUT.json` animates with it.
    #[arg(short, long, value_name = "OUT.json")]
    out: PathBuf,
    /// Also measure readouts fitted without each set (of data with several) and without each
    /// speaker (of a set with several), on the clean audio and in noise, a room and a telephone
    /// band; the figures are printed and written into the file.
    #[arg(long)]
    held_out: bool,
    /// Measure the held-out readouts on the clean audio only.
    #[arg(long, requires = "held_out")]
    clean_only: bool,
    /// Ridge penalty per unit of frame weight, on standardised inputs [default: 0.03].
    #[arg(long, value_name = "LAMBDA", allow_negative_numbers = true)]
    lambda: Option<f64>,
    /// Levels below the speech of the noisy copies each clip is also fitted on, in dB,
    /// comma-separated ('' for none) [default: 30,20].
    #[arg(long, value_name = "DB,..", value_delimiter = ',')]
    noise_db: Option<Vec<String>>,
    /// Reverberation times of the rooms each clip is also fitted in, in seconds, comma-separated
    /// ('' for none) [default: 0.3,0.7].
    #[arg(long, value_name = "S,..", value_delimiter = ',')]
    room_s: Option<Vec<String>>,
    /// Weight of each copy's frames against the clean recording's [default: 1].
    #[arg(long, value_name = "W", allow_negative_numbers = true)]
    copy_weight: Option<f64>,
    /// Seed of the copies' noise and rooms.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Numbers of a comma-separated list; an empty list (`''`) is none.
fn numbers(values: &[String], flag: &str) -> Result<Vec<f64>> {
    values
        .iter()
        .map(|v| v.trim())
        .filter(|v| !v.is_empty())
        .map(|v| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .with_context(|| format!("{flag}: {v:?} is not a number"))
        })
        .collect()
}

pub fn fit_acoustic(args: FitAcousticArgs) -> Result<()> {
    let DataKind::Performance(manifest) = lipsync::detect(&args.data)? else {
        bail!(
            "{}: not performance data; give a performance manifest (.csv with the columns audio, \
             curves, set, jaw, rounding) or a folder with one as MANIFEST.csv",
            args.data.display()
        );
    };
    if !args
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
    {
        bail!(
            "{}: a readout file is JSON; give a path ending in .json",
            args.out.display()
        );
    }
    let defaults = FitOptions::default();
    let options = FitOptions {
        lambda: args.lambda.unwrap_or(defaults.lambda),
        noise_db: match &args.noise_db {
            Some(v) => numbers(v, "--noise-db")?,
            None => defaults.noise_db.clone(),
        },
        room_s: match &args.room_s {
            Some(v) => numbers(v, "--room-s")?,
            None => defaults.room_s.clone(),
        },
        copy_weight: args.copy_weight.unwrap_or(defaults.copy_weight),
        seed: args.seed,
        ..defaults
    };
    let data = Performance::open_manifest(&manifest)?;
    let bar = clip_bar(data.clips.len(), "analysing".into());
    let fitter = Fitter::new(&data, options, &mut |done, _| bar.set_position(done as u64));
    bar.finish_and_clear();
    let fitter = fitter?;
    let held_out = if args.held_out {
        let bar = indicatif::ProgressBar::new(0);
        bar.set_message("fitting without each set and speaker");
        let held_out = fitter.held_out(!args.clean_only, &mut |done, all| {
            bar.set_length(all as u64);
            bar.set_position(done as u64);
        });
        bar.finish_and_clear();
        held_out?
    } else {
        Vec::new()
    };
    let file = fitter.readout_file(held_out)?;
    let mut text = serde_json::to_string_pretty(&file)?;
    text.push('\n');
    emoface::formats::write_atomically(&args.out, text.as_bytes())?;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "fitted on {} clip{} ({} frames at 60 fps, each also in {} degraded copies); wrote {}",
        data.clips.len(),
        if data.clips.len() == 1 { "" } else { "s" },
        file.frames,
        file.options.copies().len(),
        args.out.display()
    )?;
    if !file.held_out.is_empty() {
        write_held_out(&mut out, &file.held_out)?;
    } else if args.held_out {
        writeln!(
            out,
            "held out: nothing to leave out (the data has one set, and no set whose speaker column \
             names two speakers or more)"
        )?;
    }
    out.flush()?;
    Ok(())
}

fn split_name(split: Split) -> &'static str {
    match split {
        Split::WithoutSet => "without the set",
        Split::WithoutSpeaker => "without each speaker",
    }
}

/// The held-out figures: a line per split and audio, then the clean audio's clips.
fn write_held_out(out: &mut dyn std::io::Write, held_out: &[HeldOut]) -> Result<()> {
    writeln!(
        out,
        "\nheld out: each set and speaker scored by readouts fitted without it, through the whole \
         engine\n(vs env: jaw r minus the loudness envelope's; lag +: the mouth moves too early)\n"
    )?;
    let env = |r: Option<f64>| r.map_or("-".to_string(), |r| format!("{r:.3}"));
    let vs = |jaw: f64, r: Option<f64>| r.map_or("-".to_string(), |r| format!("{:+.3}", jaw - r));
    writeln!(
        out,
        "{:<21} {:<16} {:<10} {:>5}  {:>8}  {:>6}  {:>6}  {:>8}  {:>6}",
        "fitted", "audio", "set", "clips", "envelope", "jaw r", "vs env", "rounding", "lag ms"
    )?;
    for h in held_out {
        let f = &h.figures;
        writeln!(
            out,
            "{:<21} {:<16} {:<10} {:>5}  {:>8}  {:>6.3}  {:>6}  {:>8.3}  {:>+6.0}",
            split_name(h.split),
            h.audio,
            f.set,
            f.clips,
            env(f.envelope_r),
            f.jaw_r,
            vs(f.jaw_r, f.envelope_r),
            f.rounding_r,
            f.lag_ms
        )?;
    }
    writeln!(out, "\nclean audio, per clip:")?;
    for h in held_out.iter().filter(|h| h.audio == "clean") {
        for c in &h.clips {
            writeln!(
                out,
                "{:<21} {:<16} {:<10} {:>5}  {:>8}  {:>6.3}  {:>6}  {:>8.3}  {:>+6}",
                split_name(h.split),
                c.clip,
                c.set,
                "",
                env(c.envelope_r),
                c.jaw_r,
                vs(c.jaw_r, c.envelope_r),
                c.rounding_r,
                c.lag_ms
            )?;
        }
    }
    Ok(())
}
