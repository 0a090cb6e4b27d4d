//! Batch runs: many clips from one manifest, in parallel, resumable, split across machines.
//!
//! # Manifest
//! CSV with a header row (`.csv`) or JSON Lines (`.jsonl`, `.ndjson`: one object a line; blank lines and
//! lines starting with `#` are skipped). Columns / keys:
//!
//! | column | | meaning |
//! |---|---|---|
//! | `audio` | required | speech clip; a relative path is relative to the manifest's folder |
//! | `emotion` | optional | `happy`, `sad:0.6`, an id 0-6...; `neutral` when empty |
//! | `timeline` | optional | `0:neutral,1.5:happy:0.8` (quote it in CSV); not together with `emotion` |
//! | `output` | optional | output name inside the output folder, without extension, may hold `/`; default: the audio's file stem |
//! | `model` | optional | checkpoint for the neural engine; empty for the weights-free engine |
//! | `formats` | optional | output extensions separated by `;`, `,`, `|` or spaces (`txt;anim;html`); default: the run's |
//! | `seed` | optional | seed of the item's blinks and gaze |
//!
//! Every item writes `<out>/<output>.<extension>` for each of its formats. Output names must be
//! unique across the whole manifest (so that shards never collide), must stay inside the folder (a
//! symbolic link inside it that leads out is refused when the item is made), and must not take the
//! summary's name (`batch-summary.json`, `batch-summary-<i>-of-<n>.json`).
//!
//! # Determinism
//! An item's blinks and gaze use its `seed`, or else `run seed XOR FNV-1a-64(output name)`: the same
//! item gives the same files whichever shard, job or resumed run makes it.
//!
//! # Resuming
//! An item is done when all its outputs exist as regular files (a symbolic link does not count):
//! every file is written to a temporary file and renamed, so a file that exists is complete. A run
//! skips done items; an item cut off half-way (some outputs written) is made again, whole. A writer
//! holds a lock on its temporary file while it writes; a run starts by deleting the unlocked ones
//! ([`crate::formats::remove_stale_temp_files`]) from every folder of the manifest, so a killed run
//! leaves nothing behind once the next one starts, while runs of other shards writing to the same
//! folder at the same time keep theirs.
//!
//! # Sharding
//! `--shard i/n` (0-based: `0/4` .. `3/4`) takes the items whose 0-based manifest index `k` has
//! `k % n == i`. The `n` shards of a manifest cover every item exactly once.

use std::collections::{BTreeSet, HashMap};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Component, Path, PathBuf};
use std::str::FromStr;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::emotion::DEFAULT_TRANSITION_S;
use crate::engine::Engine;
use crate::formats;
use crate::output::Output;
use crate::pipeline;
use crate::post::PostSettings;
use crate::preview::PreviewOptions;

/// A problem with a manifest, a shard or the output folder (problems of single items are reported
/// per item instead, and do not stop the run).
#[derive(Debug, Error)]
pub enum BatchError {
    #[error("cannot read manifest {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: line {line}: {problem}")]
    Manifest {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    #[error("{0}: manifests are .csv (with a header row) or .jsonl")]
    ManifestKind(PathBuf),
    #[error("{0}: the manifest has no items")]
    NoItems(PathBuf),
    #[error("invalid shard {0:?}: use i/n with 0 <= i < n, e.g. 0/4 (shards count from 0)")]
    Shard(String),
    #[error("output folder {path}: {source}")]
    OutDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

pub use crate::pipeline::EmotionSpec;

/// One manifest row.
#[derive(Clone, Debug, PartialEq)]
pub struct Item {
    /// 0-based index in the manifest.
    pub index: usize,
    /// Line in the manifest file, for messages.
    pub line: usize,
    /// The speech clip.
    pub audio: PathBuf,
    /// The emotion.
    pub emotion: EmotionSpec,
    /// Output name, relative, without extension.
    pub output: String,
    /// Neural checkpoint, if any.
    pub model: Option<PathBuf>,
    /// Formats of this item; empty means the run's default.
    pub formats: Vec<Output>,
    /// Explicit seed.
    pub seed: Option<u64>,
}

/// A parsed manifest.
#[derive(Clone, Debug)]
pub struct Manifest {
    /// The manifest file.
    pub path: PathBuf,
    /// Its items, in order.
    pub items: Vec<Item>,
}

/// The raw fields of one row, as both manifest kinds give them.
#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Row {
    audio: Option<String>,
    emotion: Option<String>,
    timeline: Option<String>,
    output: Option<String>,
    model: Option<String>,
    formats: Option<Formats>,
    // Whatever the row holds (CSV cells arrive as numbers or text): checked in `into_item`.
    seed: Option<serde_json::Value>,
}

/// `formats` as a string (`"txt;anim"`) or, in JSON, a list.
#[derive(Deserialize)]
#[serde(untagged)]
enum Formats {
    Text(String),
    List(Vec<String>),
}

fn non_empty(s: Option<String>) -> Option<String> {
    s.map(|s| s.trim().to_string()).filter(|s| !s.is_empty())
}

/// Check an output name: relative, no `..`, not empty.
fn check_output_name(name: &str) -> Result<(), String> {
    let path = Path::new(name);
    if name.is_empty() || name.ends_with('/') {
        return Err("the output name is empty".into());
    }
    if path
        .components()
        .any(|c| !matches!(c, Component::Normal(_)))
    {
        return Err(format!(
            "output {name:?} must be a relative name inside the output folder (no leading /, no ..)"
        ));
    }
    Ok(())
}

impl Row {
    fn into_item(
        self,
        index: usize,
        line: usize,
        base: &Path,
        default_formats: &[Output],
    ) -> Result<Item, String> {
        let audio = non_empty(self.audio).ok_or("no audio")?;
        let audio = base.join(audio);
        let emotion = EmotionSpec::from_fields(
            non_empty(self.emotion).as_deref(),
            non_empty(self.timeline).as_deref(),
        )
        .map_err(|e| e.to_string())?;
        let output = match non_empty(self.output) {
            Some(o) => o,
            None => audio
                .file_stem()
                .and_then(|s| s.to_str())
                .map(str::to_string)
                .ok_or("no output name, and the audio file name has none to lend")?,
        };
        check_output_name(&output)?;
        let formats = match self.formats {
            None => Vec::new(),
            Some(Formats::Text(t)) => parse_formats(&t)?,
            Some(Formats::List(l)) => parse_formats(&l.join(";"))?,
        };
        let formats = if formats.is_empty() {
            default_formats.to_vec()
        } else {
            formats
        };
        let seed = match self.seed {
            None | Some(serde_json::Value::Null) => None,
            Some(serde_json::Value::String(t)) if t.trim().is_empty() => None,
            Some(v) => {
                let text = match &v {
                    serde_json::Value::String(t) => t.trim().to_string(),
                    other => other.to_string(),
                };
                Some(
                    text.parse::<u64>()
                        .map_err(|_| format!("seed {text:?} is not a whole number >= 0"))?,
                )
            }
        };
        Ok(Item {
            index,
            line,
            audio,
            emotion,
            output,
            model: non_empty(self.model).map(|m| base.join(m)),
            formats,
            seed,
        })
    }
}

/// Output kinds from a list of extensions (`txt;anim ue.csv,html`); duplicates are dropped.
pub fn parse_formats(list: &str) -> Result<Vec<Output>, String> {
    let mut out = Vec::new();
    for ext in list
        .split([';', ',', '|', ' '])
        .map(str::trim)
        .filter(|s| !s.is_empty())
    {
        let ext = ext.trim_start_matches('.');
        let kind = Output::from_path(Path::new(&format!("x.{ext}"))).map_err(|_| {
            format!(
                "unknown format {ext:?}; use {}",
                Output::extensions().join(", ")
            )
        })?;
        if !out.contains(&kind) {
            out.push(kind);
        }
    }
    Ok(out)
}

impl Manifest {
    /// Read a CSV or JSON Lines manifest; items without formats get `default_formats`.
    pub fn read(path: &Path, default_formats: &[Output]) -> Result<Manifest, BatchError> {
        let text = std::fs::read_to_string(path).map_err(|source| BatchError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new(""));
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let bad = |line: usize, problem: String| BatchError::Manifest {
            path: path.to_path_buf(),
            line,
            problem,
        };
        let mut items = Vec::new();
        match ext.as_deref() {
            Some("csv") => {
                let mut reader = csv::ReaderBuilder::new()
                    .trim(csv::Trim::All)
                    .flexible(false)
                    .from_reader(text.as_bytes());
                let headers = reader
                    .headers()
                    .map_err(|e| bad(1, format!("not a CSV header: {e}")))?
                    .clone();
                for (i, record) in reader.records().enumerate() {
                    let line = record
                        .as_ref()
                        .ok()
                        .and_then(|r| r.position())
                        .map_or(i + 2, |p| p.line() as usize);
                    let record = record.map_err(|e| bad(line, e.to_string()))?;
                    let row: Row = record
                        .deserialize(Some(&headers))
                        .map_err(|e| bad(line, csv_problem(&e)))?;
                    items.push(
                        row.into_item(items.len(), line, base, default_formats)
                            .map_err(|p| bad(line, p))?,
                    );
                }
            }
            Some("jsonl" | "ndjson") => {
                for (i, l) in text.lines().enumerate() {
                    let l = l.trim();
                    if l.is_empty() || l.starts_with('#') {
                        continue;
                    }
                    let row: Row =
                        serde_json::from_str(l).map_err(|e| bad(i + 1, e.to_string()))?;
                    items.push(
                        row.into_item(items.len(), i + 1, base, default_formats)
                            .map_err(|p| bad(i + 1, p))?,
                    );
                }
            }
            _ => return Err(BatchError::ManifestKind(path.to_path_buf())),
        }
        if items.is_empty() {
            return Err(BatchError::NoItems(path.to_path_buf()));
        }
        Ok(Manifest {
            path: path.to_path_buf(),
            items,
        })
    }
}

/// csv's deserialisation errors name the field by position; say its name where it is an unknown one.
fn csv_problem(e: &csv::Error) -> String {
    let text = e.to_string();
    match text.split_once("unknown field") {
        Some((_, rest)) => format!(
            "unknown column{}; the columns are audio, emotion, timeline, output, model, formats, seed",
            rest.split(", expected").next().unwrap_or(rest)
        ),
        None => text,
    }
}

/// A shard: items whose 0-based index `k` has `k % count == index`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Shard {
    /// 0-based shard number.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// The whole manifest.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Whether manifest item `k` is in this shard.
    pub fn contains(self, k: usize) -> bool {
        k % self.count == self.index
    }
}

impl FromStr for Shard {
    type Err = BatchError;
    fn from_str(s: &str) -> Result<Shard, BatchError> {
        let bad = || BatchError::Shard(s.to_string());
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// An item of this run with its output files.
#[derive(Clone, Debug)]
pub struct PlannedItem {
    /// The manifest row.
    pub item: Item,
    /// Each output and its path.
    pub outputs: Vec<(Output, PathBuf)>,
}

impl PlannedItem {
    /// True when every output exists as a regular file (so the item is complete: outputs are
    /// written atomically). A symbolic link is not an output this run made, whatever it points to.
    pub fn is_done(&self) -> bool {
        self.outputs
            .iter()
            .all(|(_, p)| std::fs::symlink_metadata(p).is_ok_and(|m| m.is_file()))
    }
}

/// The items of one shard, and every output folder of the manifest.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The manifest file.
    pub manifest: PathBuf,
    /// The output folder.
    pub out_dir: PathBuf,
    /// The shard.
    pub shard: Shard,
    /// The shard's items, in manifest order.
    pub items: Vec<PlannedItem>,
    /// Items in the whole manifest.
    pub manifest_items: usize,
    /// Every folder the manifest's outputs go to (all shards), for cleaning up dead runs' files.
    pub dirs: BTreeSet<PathBuf>,
}

/// The output files of every item, checked for collisions over the whole manifest.
pub fn plan(manifest: &Manifest, out_dir: &Path, shard: Shard) -> Result<Plan, BatchError> {
    let mut seen: HashMap<PathBuf, usize> = HashMap::new();
    let mut items = Vec::new();
    let mut dirs = BTreeSet::new();
    dirs.insert(out_dir.to_path_buf());
    for item in &manifest.items {
        let mut outputs = Vec::new();
        for &kind in &item.formats {
            let name = format!("{}.{}", item.output, kind.extension());
            if Summary::is_file_name(&name) {
                return Err(BatchError::Manifest {
                    path: manifest.path.clone(),
                    line: item.line,
                    problem: format!(
                        "output {name} would take the batch summary's name; choose another output name"
                    ),
                });
            }
            let path = out_dir.join(name);
            if let Some(&other) = seen.get(&path) {
                return Err(BatchError::Manifest {
                    path: manifest.path.clone(),
                    line: item.line,
                    problem: format!(
                        "output {} is also written by line {other}; output names must be unique",
                        path.display()
                    ),
                });
            }
            seen.insert(path.clone(), item.line);
            if let Some(parent) = path.parent() {
                dirs.insert(parent.to_path_buf());
            }
            outputs.push((kind, path));
        }
        if shard.contains(item.index) {
            items.push(PlannedItem {
                item: item.clone(),
                outputs,
            });
        }
    }
    Ok(Plan {
        manifest: manifest.path.clone(),
        out_dir: out_dir.to_path_buf(),
        shard,
        items,
        manifest_items: manifest.items.len(),
        dirs,
    })
}

/// 64-bit FNV-1a of a string: a stable hash (std's hashers may change between Rust versions).
pub fn fnv1a64(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The seed of an item's blinks and gaze (see the module's "Determinism").
pub fn item_seed(item: &Item, run_seed: u64) -> u64 {
    item.seed
        .unwrap_or_else(|| run_seed ^ fnv1a64(&item.output))
}

/// Gives an engine for a checkpoint (`None`: the weights-free engine), or a reason it cannot.
pub type EngineSource<'a> = &'a (dyn Fn(Option<&Path>) -> Result<Box<dyn Engine>, String> + Sync);

/// Settings of a run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Worker threads.
    pub jobs: usize,
    /// Longest clip, seconds: an item whose audio is longer fails once that much is decoded.
    pub max_clip_s: f64,
    /// Post-processing; each item's seed replaces `post.seed` (see [`item_seed`]).
    pub post: PostSettings,
    /// Preview settings.
    pub preview: PreviewOptions,
}

/// What happened to an item.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "status", rename_all = "lowercase")]
pub enum Outcome {
    /// Its outputs already existed.
    Skipped,
    /// Made now.
    Done {
        /// Seconds of speech.
        audio_s: f64,
        /// Set when the item's audio held less than its header declared.
        #[serde(skip_serializing_if = "Option::is_none")]
        warning: Option<String>,
    },
    /// Failed. Outputs it had already written stay (they are complete files); the item counts as done
    /// only once all of them exist.
    Failed {
        /// One line saying why.
        reason: String,
    },
}

/// Progress, for a progress bar: called after each item a worker finishes.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// Items finished (done or failed) so far in this run.
    pub finished: usize,
    /// Items this run has to make.
    pub to_make: usize,
    /// Of the finished, how many failed.
    pub failed: usize,
    /// Seconds of speech made so far.
    pub audio_s: f64,
}

/// A failed item, or one made with a warning, in the summary.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Failure {
    /// Manifest line.
    pub line: usize,
    /// Output name.
    pub output: String,
    /// Why.
    pub reason: String,
}

/// The report of a run, also written as JSON into the output folder.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// The manifest.
    pub manifest: PathBuf,
    /// The output folder.
    pub out_dir: PathBuf,
    /// The shard.
    pub shard: Shard,
    /// Items in the whole manifest.
    pub manifest_items: usize,
    /// Items in this shard.
    pub items: usize,
    /// Already done before this run.
    pub skipped: usize,
    /// Made by this run.
    pub done: usize,
    /// Failed in this run, with reasons.
    pub failed: Vec<Failure>,
    /// Hours of speech this run made.
    pub audio_hours: f64,
    /// Wall-clock seconds of this run.
    pub wall_s: f64,
    /// Worker threads.
    pub jobs: usize,
    /// Speech hours made per wall-clock hour (the same number as "x real time").
    pub audio_hours_per_hour: f64,
    /// Items made or failed per second.
    pub items_per_s: f64,
    /// Temporary files of dead runs that this run deleted.
    pub stale_files_removed: usize,
    /// Items made with a warning (audio cut short); `reason` says what.
    pub warnings: Vec<Failure>,
}

impl Summary {
    /// File name of the summary in the output folder: `batch-summary.json`, or
    /// `batch-summary-<i>-of-<n>.json` for a shard (so that shards sharing a folder keep theirs).
    pub fn file_name(shard: Shard) -> String {
        if shard == Shard::ALL {
            "batch-summary.json".into()
        } else {
            format!("batch-summary-{}-of-{}.json", shard.index, shard.count)
        }
    }

    /// Whether `name`, relative to the output folder, is the summary of some shard.
    pub fn is_file_name(name: &str) -> bool {
        let Some(rest) = name.strip_prefix("batch-summary") else {
            return false;
        };
        let Some(rest) = rest.strip_suffix(".json") else {
            return false;
        };
        let Some(rest) = rest.strip_prefix('-') else {
            return rest.is_empty();
        };
        rest.split_once("-of-").is_some_and(|(i, n)| {
            [i, n]
                .iter()
                .all(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
        })
    }
}

/// Create the folder of an output inside `out_dir`, refusing one that a symbolic link leads out of
/// the output folder.
fn output_folder(out_dir: &Path, path: &Path) -> Result<(), String> {
    let Some(parent) = path.parent() else {
        return Ok(());
    };
    std::fs::create_dir_all(parent)
        .map_err(|e| format!("cannot create {}: {e}", parent.display()))?;
    let real = |p: &Path| {
        p.canonicalize()
            .map_err(|e| format!("cannot resolve {}: {e}", p.display()))
    };
    if !real(parent)?.starts_with(real(out_dir)?) {
        return Err(format!(
            "{} leads outside the output folder {} (through a symbolic link); refusing to write there",
            parent.display(),
            out_dir.display()
        ));
    }
    Ok(())
}

/// Make an item; its seconds of speech, and a warning when its audio was cut short.
fn make_item(
    planned: &PlannedItem,
    out_dir: &Path,
    options: &RunOptions,
    engine: &dyn Engine,
) -> Result<(f64, Option<String>), String> {
    let item = &planned.item;
    let one_line = |e: &dyn std::error::Error| e.to_string();
    let emotion = item
        .emotion
        .track(DEFAULT_TRANSITION_S)
        .map_err(|e| one_line(&e))?;
    let limits = crate::audio::DecodeLimits::max_s(options.max_clip_s);
    let speech = crate::audio::load_with(&item.audio, &limits).map_err(|e| one_line(&e))?;
    let mut settings = options.post.clone();
    settings.seed = item_seed(item, options.post.seed);
    let anim = pipeline::animate(engine, &speech, &emotion, &settings).map_err(|e| one_line(&e))?;
    for (kind, path) in &planned.outputs {
        output_folder(out_dir, path)?;
        kind.write(&anim, Some(&speech), path, &options.preview)
            .map_err(|e| one_line(&e))?;
    }
    let warning = speech
        .truncation()
        .map(|t| format!("{}: {t}", item.audio.display()));
    Ok((speech.duration_s(), warning))
}

/// The message of a caught panic.
fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

/// Run a plan: skip done items, make the others on `options.jobs` threads, report each finished item
/// to `progress`, and write the summary (atomically) into the output folder.
pub fn run(
    plan: &Plan,
    options: &RunOptions,
    engines: EngineSource<'_>,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<(Summary, Vec<Outcome>), BatchError> {
    let start = Instant::now();
    std::fs::create_dir_all(&plan.out_dir).map_err(|source| BatchError::OutDir {
        path: plan.out_dir.clone(),
        source,
    })?;
    let stale_files_removed = plan
        .dirs
        .iter()
        .map(|d| formats::remove_stale_temp_files(d))
        .sum();

    let mut outcomes: Vec<Option<Outcome>> = plan
        .items
        .iter()
        .map(|p| p.is_done().then_some(Outcome::Skipped))
        .collect();
    let todo: Vec<usize> = (0..plan.items.len())
        .filter(|&i| outcomes[i].is_none())
        .collect();
    let next = AtomicUsize::new(0);
    let results: Mutex<(Vec<(usize, Outcome)>, Progress)> = Mutex::new((
        Vec::new(),
        Progress {
            finished: 0,
            to_make: todo.len(),
            failed: 0,
            audio_s: 0.0,
        },
    ));
    let jobs = options.jobs.clamp(1, todo.len().max(1));
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                let mut cache: HashMap<Option<PathBuf>, Result<Box<dyn Engine>, String>> =
                    HashMap::new();
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = todo.get(k) else { break };
                    let planned = &plan.items[i];
                    let model = planned.item.model.clone();
                    let engine = cache
                        .entry(model.clone())
                        .or_insert_with(|| engines(model.as_deref()));
                    let made = match engine {
                        Ok(engine) => catch_unwind(AssertUnwindSafe(|| {
                            make_item(planned, &plan.out_dir, options, engine.as_ref())
                        }))
                        .unwrap_or_else(|p| Err(format!("internal error: {}", panic_message(&*p)))),
                        Err(reason) => Err(reason.clone()),
                    };
                    let outcome = match made {
                        Ok((audio_s, warning)) => Outcome::Done { audio_s, warning },
                        Err(reason) => Outcome::Failed { reason },
                    };
                    // A poisoned lock only means another worker panicked while holding it, which
                    // the code under it cannot do; the data is still whole.
                    let mut guard = results.lock().unwrap_or_else(|p| p.into_inner());
                    let (list, state) = &mut *guard;
                    state.finished += 1;
                    match &outcome {
                        Outcome::Done { audio_s, .. } => state.audio_s += audio_s,
                        Outcome::Failed { .. } => state.failed += 1,
                        Outcome::Skipped => {}
                    }
                    list.push((i, outcome));
                    progress(*state);
                }
            });
        }
    });
    let (list, _) = results.into_inner().unwrap_or_else(|p| p.into_inner());
    for (i, outcome) in list {
        outcomes[i] = Some(outcome);
    }
    let outcomes: Vec<Outcome> = outcomes
        .into_iter()
        .map(|o| o.unwrap_or(Outcome::Skipped))
        .collect();

    let wall_s = start.elapsed().as_secs_f64();
    let audio_s: f64 = outcomes
        .iter()
        .map(|o| match o {
            Outcome::Done { audio_s, .. } => *audio_s,
            _ => 0.0,
        })
        .sum();
    let listed = |pick: &dyn Fn(&Outcome) -> Option<String>| -> Vec<Failure> {
        plan.items
            .iter()
            .zip(&outcomes)
            .filter_map(|(p, o)| {
                pick(o).map(|reason| Failure {
                    line: p.item.line,
                    output: p.item.output.clone(),
                    reason,
                })
            })
            .collect()
    };
    let failed = listed(&|o| match o {
        Outcome::Failed { reason } => Some(reason.clone()),
        _ => None,
    });
    let warnings = listed(&|o| match o {
        Outcome::Done { warning, .. } => warning.clone(),
        _ => None,
    });
    let done = outcomes
        .iter()
        .filter(|o| matches!(o, Outcome::Done { .. }))
        .count();
    let skipped = outcomes.len() - done - failed.len();
    let summary = Summary {
        manifest: plan.manifest.clone(),
        out_dir: plan.out_dir.clone(),
        shard: plan.shard,
        manifest_items: plan.manifest_items,
        items: plan.items.len(),
        skipped,
        done,
        failed,
        audio_hours: audio_s / 3600.0,
        wall_s,
        jobs,
        audio_hours_per_hour: if wall_s > 0.0 { audio_s / wall_s } else { 0.0 },
        items_per_s: if wall_s > 0.0 {
            todo.len() as f64 / wall_s
        } else {
            0.0
        },
        stale_files_removed,
        warnings,
    };
    let json = serde_json::to_string_pretty(&summary).unwrap_or_default();
    let summary_path = plan.out_dir.join(Summary::file_name(plan.shard));
    formats::write_atomically(&summary_path, json.as_bytes()).map_err(|e| BatchError::OutDir {
        path: summary_path.clone(),
        source: std::io::Error::other(e.to_string()),
    })?;
    Ok((summary, outcomes))
}
