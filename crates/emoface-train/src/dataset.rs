//! Datasets of speech clips with ground-truth face-board controls.
//!
//! # Reference layout
//! `ROOT/WAV/<name>.wav` with `ROOT/VALID_CTR/<name>.txt` (the reference text format: one line per
//! 60 fps frame, 174 comma-separated values), the emotion from the first three letters of the name
//! (`ang`, `dis`, `fea`, `hap`, `neu`, `sad`, `sur`; any letter case). Clips pair up by name; a clip
//! with only one of its two files is a problem. Hidden files (names starting with `.`, such as the
//! `._name.wav` files macOS leaves on shared drives) are skipped; other extensions are ignored.
//!
//! # Manifest
//! For data that lives elsewhere: a CSV file with a header row and the columns `audio` and
//! `controls` (paths; relative ones are relative to the manifest's folder) and, optionally,
//! `emotion` (a name, a three-letter prefix or an id 0-6; when empty, the emotion comes from the
//! first three letters of the audio file's name, as in the reference layout). Control files are read
//! by their extension: `.txt` (reference format), `.csv` or `.json` (emoface's formats).
//!
//! # Labels and frames
//! A clip of `N` samples at 16 kHz gives `T = floor(N / 16000 * 60)` frames
//! ([`emoface::audio::frame_count`]). The labels are cut to `T` rows (the spec's
//! `floor(60 * duration)`). Recordings and exports round their lengths differently, so a control file
//! may have one row more or one row fewer than `T`; one fewer leaves `T - 1` labelled frames, which
//! are the ones compared. Any larger difference is an [`Error::FrameCount`]: the two files do not
//! belong together, or one of them is cut.
//!
//! [`Dataset::open`] reads the listing (and reports pairing, naming and manifest problems), and
//! [`Dataset::check`] loads every clip, so that all problems are known before a long run starts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use emoface::animation::{Animation, FPS};
use emoface::audio::Speech;
use emoface::formats;
use emoface::manifest::{self, ManifestKind};
use emoface::{Emotion, emotion::EMOTION_COUNT};
use serde::{Serialize, Serializer};

use crate::error::{Error, Result};

/// Folder of the speech clips in the reference layout.
pub const AUDIO_DIR: &str = "WAV";
/// Folder of the control files in the reference layout.
pub const CONTROLS_DIR: &str = "VALID_CTR";
/// Extension of the speech clips in the reference layout.
const AUDIO_EXT: &str = "wav";
/// Extension of the control files in the reference layout.
const CONTROLS_EXT: &str = "txt";
/// Columns a manifest may have.
const MANIFEST_COLUMNS: [&str; 3] = ["audio", "controls", "emotion"];

/// Where a dataset's listing came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// `ROOT/WAV` + `ROOT/VALID_CTR`.
    Layout,
    /// A CSV manifest.
    Manifest,
}

/// One clip: a speech file, its control file and its emotion.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Clip {
    /// The clip's name: the audio file's name without extension.
    pub name: String,
    pub audio: PathBuf,
    pub controls: PathBuf,
    #[serde(serialize_with = "emotion_name")]
    pub emotion: Emotion,
    /// The manifest line that lists the clip (`None` in the reference layout).
    pub line: Option<usize>,
}

/// A clip in memory: its speech (mono, 16 kHz, not normalised) and its labels.
#[derive(Clone, Debug)]
pub struct LoadedClip {
    pub speech: Speech,
    /// The labelled frames: the control file's rows cut to the clip's frame count.
    pub controls: Animation,
    /// Rows in the control file, before the cut.
    pub label_rows: usize,
}

impl LoadedClip {
    /// Frames the audio gives, `floor(samples / 16000 * 60)`.
    pub fn audio_frames(&self) -> usize {
        self.speech.frame_count()
    }
}

impl Clip {
    /// Decode the audio (mono, 16 kHz) and read the labels, checking the frame-count rule.
    pub fn load(&self) -> Result<LoadedClip> {
        let (speech, controls) = self.read();
        self.join(speech?, controls?)
    }

    /// Both files, each read whether or not the other one can be, so a check reports both.
    fn read(&self) -> (Result<Speech>, Result<Animation>) {
        let speech = emoface::audio::load(&self.audio).map_err(Error::from);
        let controls = formats::read_file(&self.controls)
            .map_err(Error::from)
            .and_then(|c| {
                if c.fps() == FPS {
                    Ok(c)
                } else {
                    Err(Error::FrameRate {
                        controls: self.controls.clone(),
                        fps: c.fps(),
                    })
                }
            });
        (speech, controls)
    }

    /// Audio and labels as one clip, the labels cut to the audio's frame count.
    fn join(&self, speech: Speech, controls: Animation) -> Result<LoadedClip> {
        let frames = speech.frame_count();
        let label_rows = controls.len();
        if label_rows.abs_diff(frames) > 1 {
            return Err(Error::FrameCount {
                controls: self.controls.clone(),
                rows: label_rows,
                audio: self.audio.clone(),
                frames,
                duration_s: speech.duration_s(),
            });
        }
        let mut rows = controls.into_frames();
        rows.truncate(frames);
        Ok(LoadedClip {
            speech,
            controls: Animation::new(FPS, rows),
            label_rows,
        })
    }

    /// Every problem of the clip: its audio's and its labels', or else the frame count's.
    fn check(&self) -> std::result::Result<LoadedClip, Vec<Problem>> {
        let problem = |file: &Path, e: &Error| Problem::new(Some(&self.name), file, e);
        match self.read() {
            (Ok(speech), Ok(controls)) => self
                .join(speech, controls)
                .map_err(|e| vec![problem(&self.controls, &e)]),
            (speech, controls) => Err([
                speech.err().map(|e| problem(&self.audio, &e)),
                controls.err().map(|e| problem(&self.controls, &e)),
            ]
            .into_iter()
            .flatten()
            .collect()),
        }
    }
}

/// A problem found while listing or checking a dataset, kept as the facts a report needs.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Problem {
    /// What kind of problem ([`Error::kind`]: `missing_controls`, `frame_count`, `controls`, ...).
    pub kind: &'static str,
    /// The clip it belongs to, when it belongs to one.
    pub clip: Option<String>,
    /// The file the problem is in.
    pub file: PathBuf,
    /// The line of that file, where it has lines (manifest rows, control files).
    pub line: Option<usize>,
    /// The whole message, naming the file (and line).
    pub message: String,
}

impl Problem {
    fn new(clip: Option<&str>, file: &Path, error: &Error) -> Self {
        Self {
            kind: error.kind(),
            clip: clip.map(str::to_string),
            file: file.to_path_buf(),
            line: error.line(),
            message: error.to_string(),
        }
    }
}

/// A dataset's listing: its clips, and the problems found while listing them.
#[derive(Debug)]
pub struct Dataset {
    /// The root folder or manifest file.
    pub path: PathBuf,
    pub kind: SourceKind,
    /// The clips whose files and emotion were found, in name (layout) or manifest order.
    pub clips: Vec<Clip>,
    /// Pairing, naming and manifest problems; clips with such a problem are not in `clips`.
    pub problems: Vec<Problem>,
}

impl Dataset {
    /// A folder in the reference layout, or a `.csv` manifest.
    pub fn open(path: &Path) -> Result<Dataset> {
        let meta = std::fs::metadata(path).map_err(|source| Error::Read {
            path: path.to_path_buf(),
            source,
        })?;
        if meta.is_dir() {
            Self::open_layout(path)
        } else {
            Self::open_manifest(path)
        }
    }

    /// `ROOT/WAV/<name>.wav` with `ROOT/VALID_CTR/<name>.txt`.
    pub fn open_layout(root: &Path) -> Result<Dataset> {
        let audio_dir = root.join(AUDIO_DIR);
        let controls_dir = root.join(CONTROLS_DIR);
        for dir in [&audio_dir, &controls_dir] {
            if !dir.is_dir() {
                return Err(Error::NotADataset {
                    path: root.to_path_buf(),
                    problem: format!("no folder {}", dir.display()),
                });
            }
        }
        let audio = list(&audio_dir, AUDIO_EXT)?;
        let controls = list(&controls_dir, CONTROLS_EXT)?;
        if audio.is_empty() && controls.is_empty() {
            return Err(Error::NoClips {
                path: root.to_path_buf(),
            });
        }
        let mut clips = Vec::new();
        let mut problems = Vec::new();
        for (name, audio_path) in &audio {
            let Some(controls_path) = controls.get(name) else {
                let expected = controls_dir.join(format!("{name}.{CONTROLS_EXT}"));
                let error = Error::MissingControls {
                    audio: audio_path.clone(),
                    expected,
                };
                problems.push(Problem::new(Some(name), audio_path, &error));
                continue;
            };
            match emotion_of_name(name) {
                Some(emotion) => clips.push(Clip {
                    name: name.clone(),
                    audio: audio_path.clone(),
                    controls: controls_path.clone(),
                    emotion,
                    line: None,
                }),
                None => {
                    let error = unknown_emotion(name, audio_path);
                    problems.push(Problem::new(Some(name), audio_path, &error));
                }
            }
        }
        for (name, controls_path) in &controls {
            if !audio.contains_key(name) {
                let expected = audio_dir.join(format!("{name}.{AUDIO_EXT}"));
                let error = Error::MissingAudio {
                    controls: controls_path.clone(),
                    expected,
                };
                problems.push(Problem::new(Some(name), controls_path, &error));
            }
        }
        Ok(Dataset {
            path: root.to_path_buf(),
            kind: SourceKind::Layout,
            clips,
            problems,
        })
    }

    /// A CSV manifest with a header row: `audio`, `controls` and optionally `emotion`.
    ///
    /// A header that cannot be used is an error; a row that cannot be used is a [`Problem`], so that
    /// every bad row is reported at once.
    pub fn open_manifest(path: &Path) -> Result<Dataset> {
        let is_csv = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
        if !is_csv {
            return Err(Error::NotADataset {
                path: path.to_path_buf(),
                problem: "a manifest must be a .csv file".into(),
            });
        }
        let table = manifest::read(path, ManifestKind::Csv)?;
        let bad = |line: usize, problem: String| Error::Manifest {
            path: path.to_path_buf(),
            line,
            problem,
        };
        let mut column = [None; MANIFEST_COLUMNS.len()];
        for name in &table.columns {
            let Some(k) = MANIFEST_COLUMNS
                .iter()
                .position(|c| c.eq_ignore_ascii_case(name))
            else {
                return Err(bad(
                    1,
                    format!(
                        "unknown column {name:?}; the columns are {}",
                        MANIFEST_COLUMNS.join(", ")
                    ),
                ));
            };
            if column[k].replace(name.as_str()).is_some() {
                return Err(bad(1, format!("column {name:?} appears twice")));
            }
        }
        let [Some(audio_col), Some(controls_col), emotion_col] = column else {
            return Err(bad(
                1,
                "the header needs the columns audio and controls (emotion is optional)".into(),
            ));
        };
        let base = path.parent().unwrap_or(Path::new(""));
        let mut clips = Vec::new();
        let mut problems = Vec::new();
        for row in &table.rows {
            let line = row.line;
            let clip = row
                .fields
                .as_ref()
                .map_err(|p| bad(line, p.clone()))
                .and_then(|fields| {
                    let field = |c: &str| fields.get(c).and_then(|v| v.as_str()).unwrap_or("");
                    manifest_clip(
                        base,
                        field(audio_col),
                        field(controls_col),
                        emotion_col.map(field).unwrap_or_default(),
                        line,
                    )
                    .map_err(|p| bad(line, p))
                });
            match clip {
                Ok(clip) => clips.push(clip),
                Err(error) => problems.push(Problem::new(None, path, &error)),
            }
        }
        if clips.is_empty() && problems.is_empty() {
            return Err(Error::NoClips {
                path: path.to_path_buf(),
            });
        }
        Ok(Dataset {
            path: path.to_path_buf(),
            kind: SourceKind::Manifest,
            clips,
            problems,
        })
    }

    /// Load every clip, collecting every problem (the listing's first), and summarise the clips that
    /// load per emotion.
    pub fn check(&self) -> CheckReport {
        self.check_with_progress(&mut |_, _| {})
    }

    /// [`Dataset::check`], calling `progress(clips done, clips in all)` after each clip.
    pub fn check_with_progress(&self, progress: &mut dyn FnMut(usize, usize)) -> CheckReport {
        let mut problems = Vec::new();
        let mut summary = Summary::default();
        for (i, clip) in self.clips.iter().enumerate() {
            match clip.check() {
                Ok(loaded) => summary.add(clip.emotion, &loaded),
                Err(found) => problems.extend(found),
            }
            progress(i + 1, self.clips.len());
        }
        let listed = self.clips.len() + self.problems.len();
        let mut all = self.problems.clone();
        all.extend(problems);
        CheckReport {
            path: self.path.clone(),
            kind: self.kind,
            clips_listed: listed,
            problems: all,
            per_emotion: summary.per_emotion(),
            total: summary.total(),
        }
    }
}

/// One manifest row as a clip, or why it cannot be one.
fn manifest_clip(
    base: &Path,
    audio: &str,
    controls: &str,
    emotion: &str,
    line: usize,
) -> std::result::Result<Clip, String> {
    if audio.is_empty() {
        return Err("no audio file".into());
    }
    if controls.is_empty() {
        return Err("no control file".into());
    }
    let audio = base.join(audio);
    let controls = base.join(controls);
    for (what, path) in [("audio", &audio), ("control", &controls)] {
        if !path.is_file() {
            return Err(format!("{what} file {} does not exist", path.display()));
        }
    }
    let name = file_stem(&audio);
    let emotion = if emotion.is_empty() {
        emotion_of_name(&name).ok_or_else(|| {
            format!(
                "no emotion, and the audio file's name {name:?} does not start with {}",
                prefix_list()
            )
        })?
    } else {
        emotion.parse::<Emotion>().map_err(|e| e.to_string())?
    };
    Ok(Clip {
        name,
        audio,
        controls,
        emotion,
        line: Some(line),
    })
}

pub(crate) fn file_stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Files in `dir` with extension `ext` (any case), by name without extension; hidden files skipped.
fn list(dir: &Path, ext: &str) -> Result<BTreeMap<String, PathBuf>> {
    let read_err = |source| Error::Read {
        path: dir.to_path_buf(),
        source,
    };
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(read_err)? {
        let path = entry.map_err(read_err)?.path();
        let hidden = path
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with('.'));
        let matches = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case(ext));
        if matches && !hidden && path.is_file() {
            out.insert(file_stem(&path), path);
        }
    }
    Ok(out)
}

/// The emotion a reference clip name starts with (`ang_001` is angry), in any letter case.
pub fn emotion_of_name(name: &str) -> Option<Emotion> {
    let prefix = name.get(..3)?.to_ascii_lowercase();
    Emotion::ALL.into_iter().find(|e| e.prefix() == prefix)
}

fn unknown_emotion(name: &str, file: &Path) -> Error {
    Error::UnknownEmotion {
        file: file.to_path_buf(),
        prefix: name.chars().take(3).collect(),
    }
}

/// `ang, dis, fea, hap, neu, sad or sur`, for messages.
pub(crate) fn prefix_list() -> String {
    let prefixes: Vec<&str> = Emotion::ALL.iter().map(|e| e.prefix()).collect();
    let (last, rest) = prefixes.split_last().unwrap_or((&"", &[]));
    format!("{} or {last}", rest.join(", "))
}

fn emotion_name<S: Serializer>(e: &Emotion, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.serialize_str(e.name())
}

/// Clips, speech and labelled frames of one emotion (or of all, for the total).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EmotionSummary {
    /// The emotion; `None` in the total.
    #[serde(serialize_with = "optional_emotion_name")]
    pub emotion: Option<Emotion>,
    pub clips: usize,
    /// Seconds of speech.
    pub duration_s: f64,
    /// Labelled frames (each clip's control rows, cut to its frame count).
    pub frames: usize,
}

fn optional_emotion_name<S: Serializer>(
    e: &Option<Emotion>,
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    match e {
        Some(e) => s.serialize_str(e.name()),
        None => s.serialize_str("total"),
    }
}

#[derive(Default)]
struct Summary {
    per_emotion: [EmotionSummary; EMOTION_COUNT],
}

impl Summary {
    fn add(&mut self, emotion: Emotion, clip: &LoadedClip) {
        let s = &mut self.per_emotion[emotion.id()];
        s.clips += 1;
        s.duration_s += clip.speech.duration_s();
        s.frames += clip.controls.len();
    }

    fn per_emotion(&self) -> Vec<EmotionSummary> {
        Emotion::ALL
            .iter()
            .map(|&e| EmotionSummary {
                emotion: Some(e),
                ..self.per_emotion[e.id()]
            })
            .collect()
    }

    fn total(&self) -> EmotionSummary {
        self.per_emotion
            .iter()
            .fold(EmotionSummary::default(), |t, s| EmotionSummary {
                emotion: None,
                clips: t.clips + s.clips,
                duration_s: t.duration_s + s.duration_s,
                frames: t.frames + s.frames,
            })
    }
}

/// What [`Dataset::check`] found: every problem, and the clips that load, per emotion.
#[derive(Debug, Serialize)]
pub struct CheckReport {
    pub path: PathBuf,
    pub kind: SourceKind,
    /// Clips listed: those found plus those with a listing problem.
    pub clips_listed: usize,
    pub problems: Vec<Problem>,
    /// All seven emotions in id order, with zeros for those without clips.
    pub per_emotion: Vec<EmotionSummary>,
    pub total: EmotionSummary,
}

impl CheckReport {
    /// True when no problem was found.
    pub fn is_ok(&self) -> bool {
        self.problems.is_empty()
    }
}
