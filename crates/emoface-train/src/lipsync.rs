//! Lip sync on real speech: how well an animation follows a real performance of the same audio.
//!
//! A port of the dev set's `score.py`, figure for figure. The data are [`Performance`] clips: speech
//! with the curves of a real face, whose controls are not the rig's (an artist's rig, a video tracker,
//! an iPhone): of those curves only a jaw column and the lip-rounding columns are used, read from a
//! performance manifest ([`Performance::open_manifest`]) or a Live Link Face take
//! ([`Performance::open_take`]).
//!
//! Per clip, with the prediction (60 fps) interpolated linearly to the curves' frame times (held at
//! its first and last values beyond its ends, as `np.interp`):
//! - **jaw r**: Pearson r of `CTRL_C_jaw-translateY` with the clip's jaw column;
//! - **rounding r**: Pearson r of the mean of the rig's purse and funnel controls (the controls whose
//!   names contain `mouth_purse` or `mouth_funnel`) with the mean of the clip's rounding columns;
//! - **lag**: the shift of the prediction, -200 to 200 ms in 10 ms steps, that maximises jaw r (the
//!   first maximum); positive means that the prediction comes too early and must be delayed to
//!   match; **r at lag** is the jaw r at that shift;
//! - **envelope r**: a baseline that needs no engine: the jaw r of the speech's loudness, the
//!   300-4000 Hz band (4th-order Butterworth, zero-phase) of the mono mix at the file's own rate, as
//!   an RMS level in dB over +-1/30 s around each curve time.
//!
//! A Pearson r is 0 when either signal has a standard deviation of 1e-9 or less. Per set the figures
//! are means over its clips weighted by their curve frames ([`SetFigures`]).
//!
//! The prediction of an engine for a clip ([`PerformanceClip::predict`]) is what `emoface animate
//! AUDIO --emotion neutral --no-blink --no-gaze` writes: the engine's output for the neutral emotion,
//! then Savitzky-Golay smoothing with the default settings.

use std::collections::BTreeSet;
use std::io::Read as _;
use std::path::{Path, PathBuf};

use emoface::animation::Animation;
use emoface::audio::Speech;
use emoface::engine::Engine;
use emoface::exports::arkit::LiveLinkFaceTake;
use emoface::post::PostSettings;
use emoface::{Emotion, EmotionLevel, EmotionTrack, Rig};
use sci_rs::signal::filter::design::{
    DigitalFilter, FilterBandType, FilterOutputType, Sos, butter_dyn,
};
use sci_rs::signal::filter::sosfiltfilt_dyn;
use serde::{Deserialize, Serialize};

use emoface::manifest::{self, ManifestKind, csv_problem};

use crate::dataset::file_stem;
use crate::error::{Error, Result};

/// The jaw control the jaw r is measured on.
pub const JAW_CONTROL: &str = "CTRL_C_jaw-translateY";
/// Parts of the names of the rig's lip-rounding controls (purse and funnel, both sides, both lips).
pub const ROUNDING_PARTS: [&str; 2] = ["mouth_purse", "mouth_funnel"];
/// The shifts of the lag search, in ms: -200 to 200 in steps of 10.
pub const LAGS_MS: std::ops::RangeInclusive<i32> = -200..=200;
/// The step of the lag search, in ms.
pub const LAG_STEP_MS: usize = 10;
/// The band of the loudness envelope, in Hz.
pub const ENVELOPE_BAND_HZ: [f64; 2] = [300.0, 4000.0];
/// The order of the envelope's Butterworth band-pass.
pub const ENVELOPE_ORDER: usize = 4;
/// A standard deviation at or below this makes a Pearson r 0.
pub const MIN_STD: f64 = 1e-9;

/// The jaw column of a Live Link Face take (ARKit names).
pub const TAKE_JAW: &str = "JawOpen";
/// The rounding columns of a Live Link Face take.
pub const TAKE_ROUNDING: [&str; 2] = ["MouthPucker", "MouthFunnel"];
/// The set name of a take's clip.
pub const TAKE_SET: &str = "take";
/// Extensions of a take's audio beside its CSV, tried in this order (lower case, then upper case).
pub const TAKE_AUDIO_EXTENSIONS: [&str; 7] = ["wav", "mov", "m4a", "mp4", "flac", "mp3", "ogg"];

/// The optional column of a performance manifest that names the speaker.
const SPEAKER_COLUMN: &str = "speaker";
/// Columns a performance manifest must have.
const MANIFEST_COLUMNS: [&str; 5] = ["audio", "curves", "set", "jaw", "rounding"];
/// The time column of a curve file, in seconds.
const TIME_COLUMN: &str = "time";
/// The file a data folder's performance manifest has (as the dev set).
pub const MANIFEST_NAME: &str = "MANIFEST.csv";

/// What a `--data` path holds, told from its CSV header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DataKind {
    /// A dataset of speech with the 174 controls (reference layout, or a manifest with the columns
    /// audio, controls, emotion): [`crate::Dataset`].
    Dataset,
    /// A performance manifest (columns audio, curves, set, jaw, rounding), at this path: a CSV
    /// file, or the `MANIFEST.csv` of a folder.
    Performance(PathBuf),
    /// A Live Link Face take (a CSV that starts with `Timecode,`).
    Take,
}

/// Tell what `path` holds: a folder whose `MANIFEST.csv` has a `curves` column is a performance
/// manifest, any other folder a dataset; a file starting with `Timecode,` is a take, a CSV whose
/// header has a `curves` column a performance manifest, anything else a dataset (whose reader says
/// what is wrong with it).
pub fn detect(path: &Path) -> Result<DataKind> {
    let read_error = |source| Error::Read {
        path: path.to_path_buf(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(read_error)?;
    if meta.is_dir() {
        let manifest = path.join(MANIFEST_NAME);
        let performance = manifest.is_file() && is_performance(&first_line(&manifest)?);
        return Ok(if performance {
            DataKind::Performance(manifest)
        } else {
            DataKind::Dataset
        });
    }
    let line = first_line(path)?;
    let take = line
        .trim_start()
        .to_ascii_lowercase()
        .starts_with("timecode,");
    Ok(if take {
        DataKind::Take
    } else if is_performance(&line) {
        DataKind::Performance(path.to_path_buf())
    } else {
        DataKind::Dataset
    })
}

/// A header with a `curves` column.
fn is_performance(header: &str) -> bool {
    header
        .split(',')
        .any(|c| c.trim().trim_matches('"').eq_ignore_ascii_case("curves"))
}

/// The first line of a file (at most 64 KiB of it), without a byte-order mark; lossy for non-UTF-8.
fn first_line(path: &Path) -> Result<String> {
    let read_error = |source| Error::Read {
        path: path.to_path_buf(),
        source,
    };
    let mut head = Vec::new();
    std::fs::File::open(path)
        .map_err(read_error)?
        .take(64 * 1024)
        .read_to_end(&mut head)
        .map_err(read_error)?;
    let text = String::from_utf8_lossy(&head);
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    Ok(text.lines().next().unwrap_or("").to_string())
}

/// One clip of performance data: speech, and the jaw and lip rounding of the real face at the
/// curves' frame times.
#[derive(Clone, Debug, PartialEq)]
pub struct PerformanceClip {
    /// The audio file's name without extension.
    pub name: String,
    /// The set the clip belongs to (the manifest's `set`; [`TAKE_SET`] for a take).
    pub set: String,
    /// Who speaks (the manifest's optional `speaker` column), so that a validation can leave a
    /// whole speaker out; `None` where the manifest does not say.
    pub speaker: Option<String>,
    pub audio: PathBuf,
    /// The curve file (a manifest's curve CSV, or the take).
    pub curves: PathBuf,
    /// Each curve frame's time in seconds (finite, at least 0).
    pub times: Vec<f64>,
    /// The jaw column, one value per frame.
    pub jaw: Vec<f64>,
    /// The mean of the rounding columns, one value per frame.
    pub rounding: Vec<f64>,
}

/// Performance data: clips with real curves, from a manifest or a take.
#[derive(Clone, Debug, PartialEq)]
pub struct Performance {
    /// The manifest or take it was read from.
    pub path: PathBuf,
    pub clips: Vec<PerformanceClip>,
}

impl Performance {
    /// A performance manifest: a CSV with a header and at least the columns `audio`, `curves`
    /// (paths, relative ones from the manifest's folder), `set`, `jaw` (the jaw column's name in the
    /// curve file) and `rounding` (the rounding columns' names, `;`-separated), and optionally
    /// `speaker`; others (such as `fps`) are ignored. A curve file is a CSV with a header, a `time`
    /// column in seconds and the named columns.
    pub fn open_manifest(path: &Path) -> Result<Performance> {
        let table = manifest::read(path, ManifestKind::Csv)?;
        let bad = |line: usize, problem: String| Error::Manifest {
            path: path.to_path_buf(),
            line,
            problem,
        };
        let mut columns: [&str; MANIFEST_COLUMNS.len()] = [""; MANIFEST_COLUMNS.len()];
        for (slot, want) in columns.iter_mut().zip(MANIFEST_COLUMNS) {
            *slot = table
                .columns
                .iter()
                .find(|h| h.eq_ignore_ascii_case(want))
                .ok_or_else(|| {
                    bad(
                        1,
                        format!(
                            "no column {want:?}; a performance manifest has the columns {}",
                            MANIFEST_COLUMNS.join(", ")
                        ),
                    )
                })?;
        }
        let [audio, curves, set, jaw, rounding] = columns;
        let speaker = table
            .columns
            .iter()
            .find(|h| h.eq_ignore_ascii_case(SPEAKER_COLUMN));
        let base = path.parent().unwrap_or(Path::new(""));
        let mut clips = Vec::new();
        for row in &table.rows {
            let line = row.line;
            let fields = row.fields.as_ref().map_err(|p| bad(line, p.clone()))?;
            let field = |c: &str, name: &str| match fields.get(c).and_then(|v| v.as_str()) {
                None | Some("") => Err(bad(line, format!("no {name}"))),
                Some(value) => Ok(value),
            };
            let audio = base.join(field(audio, "audio file")?);
            let curves = base.join(field(curves, "curve file")?);
            for (what, file) in [("audio", &audio), ("curve", &curves)] {
                if !file.is_file() {
                    return Err(bad(
                        line,
                        format!("{what} file {} does not exist", file.display()),
                    ));
                }
            }
            let rounding_columns: Vec<&str> = field(rounding, "rounding columns")?
                .split(';')
                .map(str::trim)
                .collect();
            if rounding_columns.iter().any(|c| c.is_empty()) {
                return Err(bad(line, "an empty name among the rounding columns".into()));
            }
            let (times, jaw, rounding) =
                read_curves(&curves, field(jaw, "jaw column")?, &rounding_columns)?;
            let speaker = speaker
                .and_then(|c| fields.get(c.as_str()))
                .and_then(|v| v.as_str())
                .map(str::trim)
                .filter(|v| !v.is_empty())
                .map(str::to_string);
            clips.push(PerformanceClip {
                name: file_stem(&audio),
                set: field(set, "set")?.to_string(),
                speaker,
                audio,
                curves,
                times,
                jaw,
                rounding,
            });
        }
        if clips.is_empty() {
            return Err(Error::NoClips {
                path: path.to_path_buf(),
            });
        }
        Ok(Performance {
            path: path.to_path_buf(),
            clips,
        })
    }

    /// A Live Link Face take (the app's CSV, read by [`LiveLinkFaceTake`]) as one clip of the set
    /// [`TAKE_SET`]: jaw [`TAKE_JAW`], rounding the mean of [`TAKE_ROUNDING`]. The audio is `audio`,
    /// or else the file beside the take with its name and one of [`TAKE_AUDIO_EXTENSIONS`].
    pub fn open_take(take: &Path, audio: Option<&Path>) -> Result<Performance> {
        let read = LiveLinkFaceTake::read(take).map_err(Error::Take)?;
        let audio = match audio {
            Some(audio) => audio.to_path_buf(),
            None => take_audio(take)?,
        };
        let column = |name: &str| {
            read.column(name).ok_or_else(|| Error::Curves {
                path: take.to_path_buf(),
                line: 1,
                problem: format!("no column {name:?}"),
            })
        };
        let jaw = column(TAKE_JAW)?.iter().map(|&v| f64::from(v)).collect();
        let rounding_columns = TAKE_ROUNDING
            .iter()
            .map(|name| column(name))
            .collect::<Result<Vec<_>>>()?;
        let rounding = (0..read.len())
            .map(|i| {
                rounding_columns
                    .iter()
                    .map(|c| f64::from(c[i]))
                    .sum::<f64>()
                    / rounding_columns.len() as f64
            })
            .collect();
        Ok(Performance {
            path: take.to_path_buf(),
            clips: vec![PerformanceClip {
                name: file_stem(take),
                set: TAKE_SET.to_string(),
                speaker: None,
                audio,
                curves: take.to_path_buf(),
                times: read.times().to_vec(),
                jaw,
                rounding,
            }],
        })
    }

    /// The sets, in the order of their first clip.
    pub fn sets(&self) -> Vec<&str> {
        let mut seen = BTreeSet::new();
        self.clips
            .iter()
            .map(|c| c.set.as_str())
            .filter(|s| seen.insert(*s))
            .collect()
    }

    /// Curve frames in all.
    pub fn frames(&self) -> usize {
        self.clips.iter().map(|c| c.times.len()).sum()
    }
}

/// The audio beside a take: its name with the first of [`TAKE_AUDIO_EXTENSIONS`] that exists.
fn take_audio(take: &Path) -> Result<PathBuf> {
    let candidates: Vec<PathBuf> = TAKE_AUDIO_EXTENSIONS
        .iter()
        .flat_map(|ext| [ext.to_string(), ext.to_ascii_uppercase()])
        .map(|ext| take.with_extension(ext))
        .collect();
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| Error::TakeAudio {
            take: take.to_path_buf(),
            stem: file_stem(take),
        })
}

/// The times, the jaw column and the mean of the rounding columns of a curve CSV.
fn read_curves(
    path: &Path,
    jaw: &str,
    rounding: &[&str],
) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
    let text = std::fs::read(path).map_err(|source| Error::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |line: usize, problem: String| Error::Curves {
        path: path.to_path_buf(),
        line,
        problem,
    };
    let text = text.strip_prefix("\u{feff}".as_bytes()).unwrap_or(&text);
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text);
    let headers = reader
        .headers()
        .map_err(|e| bad(1, format!("not a CSV header: {}", csv_problem(&e))))?
        .clone();
    let find = |name: &str| {
        headers
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| bad(1, format!("no column {name:?}")))
    };
    let time_col = find(TIME_COLUMN)?;
    let jaw_col = find(jaw)?;
    let rounding_cols = rounding
        .iter()
        .map(|name| find(name))
        .collect::<Result<Vec<_>>>()?;
    let (mut times, mut jaws, mut roundings) = (Vec::new(), Vec::new(), Vec::new());
    for (i, record) in reader.records().enumerate() {
        let line = match &record {
            Ok(r) => r.position().map(|p| p.line() as usize),
            Err(e) => e.position().map(|p| p.line() as usize),
        }
        .unwrap_or(i + 2);
        let record = record.map_err(|e| bad(line, csv_problem(&e)))?;
        let value = |c: usize| {
            let field = record.get(c).unwrap_or("");
            match field.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(bad(
                    line,
                    format!(
                        "column {} ({}): {field:?} is not a finite number",
                        c + 1,
                        &headers[c]
                    ),
                )),
            }
        };
        let time = value(time_col)?;
        if time < 0.0 {
            return Err(bad(
                line,
                format!(
                    "column {} ({TIME_COLUMN}): {time} s is before the audio starts",
                    time_col + 1
                ),
            ));
        }
        times.push(time);
        jaws.push(value(jaw_col)?);
        let sum = rounding_cols
            .iter()
            .map(|&c| value(c))
            .sum::<Result<f64>>()?;
        roundings.push(sum / rounding_cols.len() as f64);
    }
    if times.is_empty() {
        return Err(bad(2, "no curve frames after the header".into()));
    }
    Ok((times, jaws, roundings))
}

impl PerformanceClip {
    /// Curve frames.
    pub fn frames(&self) -> usize {
        self.times.len()
    }

    /// The time of the last curve frame, in seconds.
    pub fn duration_s(&self) -> f64 {
        self.times.iter().copied().fold(0.0, f64::max)
    }

    /// The prediction of `engine` for this clip's `speech` (decoded from [`Self::audio`]): what
    /// `emoface animate AUDIO --emotion neutral --no-blink --no-gaze` writes.
    pub fn predict(&self, engine: &dyn Engine, speech: &Speech) -> Result<Animation> {
        let neutral = EmotionTrack::constant(EmotionLevel::full(Emotion::Neutral));
        let mut anim = engine
            .animate(speech, &neutral)
            .map_err(|source| Error::Engine {
                audio: self.audio.clone(),
                engine: engine.name().to_string(),
                source,
            })?;
        let post = PostSettings {
            blink: None,
            gaze: None,
            ..PostSettings::default()
        };
        emoface::post::apply(&mut anim, &post)?;
        Ok(anim)
    }

    /// Jaw r, rounding r, best lag and r at lag of a prediction (see the module documentation).
    pub fn score(&self, prediction: &Animation) -> LipSync {
        let rig = Rig::metahuman();
        let jaw = prediction.channel(rig.column(JAW_CONTROL));
        let jaw: Vec<f64> = jaw.iter().map(|&v| f64::from(v)).collect();
        let rounding_columns = rounding_controls();
        let rounding: Vec<f64> = prediction
            .frames()
            .iter()
            .map(|f| {
                rounding_columns
                    .iter()
                    .map(|&c| f64::from(f[c]))
                    .sum::<f64>()
                    / rounding_columns.len() as f64
            })
            .collect();
        let fps = f64::from(prediction.fps());
        let grid: Vec<f64> = (0..prediction.len()).map(|i| i as f64 / fps).collect();
        let at = |values: &[f64], shift_s: f64| -> Vec<f64> {
            let times: Vec<f64> = self.times.iter().map(|t| t - shift_s).collect();
            interp(&times, &grid, values)
        };
        let mut lag_ms = *LAGS_MS.start();
        let mut jaw_r_at_lag = f64::NEG_INFINITY;
        for lag in LAGS_MS.step_by(LAG_STEP_MS) {
            let r = pearson(&at(&jaw, f64::from(lag) / 1000.0), &self.jaw);
            // The first maximum, as np.argmax.
            if r > jaw_r_at_lag {
                (lag_ms, jaw_r_at_lag) = (lag, r);
            }
        }
        LipSync {
            jaw_r: pearson(&at(&jaw, 0.0), &self.jaw),
            rounding_r: pearson(&at(&rounding, 0.0), &self.rounding),
            lag_ms,
            jaw_r_at_lag,
        }
    }

    /// The envelope baseline: jaw r of the speech's 300-4000 Hz level in dB at the curve times,
    /// from the audio file decoded at its own rate; `None` where that rate is 8 kHz or less, which
    /// cannot hold the band (telephone audio still gets the engines' figures).
    pub fn envelope_r(&self) -> Result<Option<f64>> {
        let (samples, rate) = emoface::audio::load_mono(&self.audio)?;
        match envelope(&samples, rate, &self.times) {
            Ok(level) => Ok(Some(pearson(&level, &self.jaw))),
            Err(EnvelopeError::SampleRate { .. }) => Ok(None),
            Err(source) => Err(Error::Envelope {
                audio: self.audio.clone(),
                source,
            }),
        }
    }
}

/// The rig's lip-rounding controls: those whose names contain one of [`ROUNDING_PARTS`].
pub fn rounding_controls() -> Vec<usize> {
    Rig::metahuman()
        .controls()
        .iter()
        .filter(|c| ROUNDING_PARTS.iter().any(|part| c.name.contains(part)))
        .map(|c| c.index)
        .collect()
}

/// The figures of a prediction against one clip's curves.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LipSync {
    pub jaw_r: f64,
    pub rounding_r: f64,
    /// The shift that maximises jaw r, in ms; positive: the prediction comes too early.
    pub lag_ms: i32,
    pub jaw_r_at_lag: f64,
}

/// One clip's figures, as `score.py --json` writes them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClipFigures {
    pub clip: String,
    pub set: String,
    /// Curve frames: the clip's weight in its set.
    pub frames: usize,
    pub jaw_r: f64,
    pub rounding_r: f64,
    pub lag_ms: i32,
    pub jaw_r_at_lag: f64,
    /// `None` (null) where the audio's rate cannot hold the envelope's band.
    pub envelope_r: Option<f64>,
}

impl ClipFigures {
    /// A clip's figures from its prediction's and its envelope r.
    pub fn new(clip: &PerformanceClip, lip_sync: LipSync, envelope_r: Option<f64>) -> Self {
        Self {
            clip: clip.name.clone(),
            set: clip.set.clone(),
            frames: clip.frames(),
            jaw_r: lip_sync.jaw_r,
            rounding_r: lip_sync.rounding_r,
            lag_ms: lip_sync.lag_ms,
            jaw_r_at_lag: lip_sync.jaw_r_at_lag,
            envelope_r,
        }
    }
}

/// A set's figures: the means of its clips' weighted by their curve frames.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SetFigures {
    pub set: String,
    pub clips: usize,
    pub frames: usize,
    pub jaw_r: f64,
    pub rounding_r: f64,
    /// Frame-weighted mean of the clips' best lags, in ms.
    pub lag_ms: f64,
    pub jaw_r_at_lag: f64,
    /// `None` unless every clip of the set has one: a mean over some of them would not compare.
    pub envelope_r: Option<f64>,
}

/// Per-set figures of `clips`, the sets in the order of their first clip.
pub fn set_figures(clips: &[ClipFigures]) -> Vec<SetFigures> {
    let mut sets: Vec<&str> = Vec::new();
    for c in clips {
        if !sets.contains(&c.set.as_str()) {
            sets.push(&c.set);
        }
    }
    sets.into_iter()
        .map(|set| {
            let of_set: Vec<&ClipFigures> = clips.iter().filter(|c| c.set == set).collect();
            let frames: usize = of_set.iter().map(|c| c.frames).sum();
            let mean = |figure: fn(&ClipFigures) -> f64| {
                of_set
                    .iter()
                    .map(|c| figure(c) * c.frames as f64)
                    .sum::<f64>()
                    / frames as f64
            };
            SetFigures {
                set: set.to_string(),
                clips: of_set.len(),
                frames,
                jaw_r: mean(|c| c.jaw_r),
                rounding_r: mean(|c| c.rounding_r),
                lag_ms: mean(|c| f64::from(c.lag_ms)),
                jaw_r_at_lag: mean(|c| c.jaw_r_at_lag),
                // None as soon as one clip has none.
                envelope_r: of_set
                    .iter()
                    .map(|c| c.envelope_r.map(|r| r * c.frames as f64))
                    .sum::<Option<f64>>()
                    .map(|sum| sum / frames as f64),
            }
        })
        .collect()
}

/// One engine's lip sync on performance data.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LipSyncReport {
    /// The engine's name ([`Engine::name`]).
    pub engine: String,
    /// Every clip, in the data's order.
    pub clips: Vec<ClipFigures>,
    /// Every set, in the order of its first clip.
    pub sets: Vec<SetFigures>,
}

impl LipSyncReport {
    /// The report of clips' figures, with their sets' means.
    pub fn new(engine: &str, clips: Vec<ClipFigures>) -> Self {
        Self {
            engine: engine.to_string(),
            sets: set_figures(&clips),
            clips,
        }
    }

    /// The figures of one set.
    pub fn set(&self, set: &str) -> Option<&SetFigures> {
        self.sets.iter().find(|s| s.set == set)
    }
}

/// Measure engines on every clip of performance data: each clip's audio is decoded once (at 16 kHz
/// for the engines, at its own rate for the envelope) and run through every engine.
/// `progress(clips done, clips in all)` is called after each clip.
pub fn evaluate(
    data: &Performance,
    engines: &[&dyn Engine],
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<LipSyncReport>> {
    let mut clips: Vec<Vec<ClipFigures>> = engines.iter().map(|_| Vec::new()).collect();
    for (i, clip) in data.clips.iter().enumerate() {
        let speech = emoface::audio::load(&clip.audio)?;
        let envelope_r = clip.envelope_r()?;
        for (engine, figures) in engines.iter().zip(&mut clips) {
            let prediction = clip.predict(*engine, &speech)?;
            figures.push(ClipFigures::new(clip, clip.score(&prediction), envelope_r));
        }
        progress(i + 1, data.clips.len());
    }
    Ok(engines
        .iter()
        .zip(clips)
        .map(|(engine, clips)| LipSyncReport::new(engine.name(), clips))
        .collect())
}

/// score.py's `corr`: Pearson r as `np.corrcoef`, 0 when either standard deviation is at most
/// [`MIN_STD`] (or not a number).
pub fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mean = |x: &[f64]| x.iter().sum::<f64>() / n as f64;
    let (ma, mb) = (mean(a), mean(b));
    let sum_sq = |x: &[f64], m: f64| x.iter().map(|v| (v - m) * (v - m)).sum::<f64>();
    let (saa, sbb) = (sum_sq(a, ma), sum_sq(b, mb));
    let std = |s: f64| (s / n as f64).sqrt();
    if !(std(saa) > MIN_STD && std(sbb) > MIN_STD) {
        return 0.0;
    }
    let sab: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    (sab / saa.sqrt() / sbb.sqrt()).clamp(-1.0, 1.0)
}

/// `np.interp(x, xp, fp)`: linear interpolation of `fp` at `x` on the increasing grid `xp`, held at
/// `fp`'s first and last values beyond the ends.
pub fn interp(x: &[f64], xp: &[f64], fp: &[f64]) -> Vec<f64> {
    let n = xp.len().min(fp.len());
    if n == 0 {
        return vec![f64::NAN; x.len()];
    }
    let (xp, fp) = (&xp[..n], &fp[..n]);
    x.iter()
        .map(|&v| {
            if v.is_nan() {
                return v;
            }
            if v >= xp[n - 1] {
                return fp[n - 1];
            }
            if v < xp[0] {
                return fp[0];
            }
            // xp[j] <= v < xp[j + 1]
            let j = xp.partition_point(|&g| g <= v) - 1;
            if xp[j] == v {
                return fp[j];
            }
            let slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
            slope * (v - xp[j]) + fp[j]
        })
        .collect()
}

/// Why a recording has no envelope.
#[derive(Debug, thiserror::Error)]
pub enum EnvelopeError {
    /// The band's top edge must be below half the sample rate.
    #[error(
        "the envelope's {}-{} Hz band needs a sample rate above {} Hz; the audio is at {rate} Hz",
        ENVELOPE_BAND_HZ[0],
        ENVELOPE_BAND_HZ[1],
        2.0 * ENVELOPE_BAND_HZ[1]
    )]
    SampleRate { rate: u32 },
    /// The zero-phase filter pads each end by `needed` samples and needs more than that.
    #[error(
        "{samples} samples are too few for the envelope's zero-phase filter, which needs more than {needed}"
    )]
    TooShort { samples: usize, needed: usize },
}

/// scipy's `butter(4, [300, 4000], btype="band", fs=rate, output="sos")`.
pub fn envelope_filter(rate: u32) -> Result<Vec<Sos<f64>>, EnvelopeError> {
    if f64::from(rate) <= 2.0 * ENVELOPE_BAND_HZ[1] {
        return Err(EnvelopeError::SampleRate { rate });
    }
    match butter_dyn(
        ENVELOPE_ORDER,
        ENVELOPE_BAND_HZ.to_vec(),
        Some(FilterBandType::Bandpass),
        Some(false),
        Some(FilterOutputType::Sos),
        Some(f64::from(rate)),
    ) {
        DigitalFilter::Sos(filter) => Ok(filter.sos),
        _ => unreachable!("butter with output Sos gives second-order sections"),
    }
}

/// scipy's `sosfiltfilt(sos, x)` (odd padding of scipy's default length): the speech band of `x`
/// without phase shift.
pub fn band_pass(sos: &[Sos<f64>], x: &[f64]) -> Result<Vec<f64>, EnvelopeError> {
    // scipy's default pad length, 3 * ntaps with ntaps the taps of the cascade less trailing zeros;
    // the signal must be longer.
    let trailing_zeros = sos
        .iter()
        .filter(|s| s.b[2] == 0.0)
        .count()
        .min(sos.iter().filter(|s| s.a[2] == 0.0).count());
    let needed = 3 * (2 * sos.len() + 1 - trailing_zeros);
    if x.len() <= needed {
        return Err(EnvelopeError::TooShort {
            samples: x.len(),
            needed,
        });
    }
    Ok(sosfiltfilt_dyn(x.iter(), sos))
}

/// score.py's `envelope`: the 300-4000 Hz band of `samples` (at `rate`), as an RMS level in dB
/// over `[i - w, i + w)` samples around each time's sample `i = int(t * rate)`, `w = rate / 30`
/// (`10 log10(mean square + 1e-10)`; NaN where the window holds no sample, past the audio's end).
pub fn envelope(samples: &[f32], rate: u32, times: &[f64]) -> Result<Vec<f64>, EnvelopeError> {
    let sos = envelope_filter(rate)?;
    let x: Vec<f64> = samples.iter().map(|&v| f64::from(v)).collect();
    let band = band_pass(&sos, &x)?;
    let w = (rate / 30) as i64;
    let len = band.len() as i64;
    Ok(times
        .iter()
        .map(|&t| {
            // Python's int(): toward zero.
            let i = (t * f64::from(rate)) as i64;
            let (start, end) = ((i - w).max(0), (i + w).clamp(0, len));
            if start >= end {
                return f64::NAN;
            }
            let window = &band[start as usize..end as usize];
            let mean_square = window.iter().map(|v| v * v).sum::<f64>() / window.len() as f64;
            10.0 * (mean_square + 1e-10).log10()
        })
        .collect())
}
