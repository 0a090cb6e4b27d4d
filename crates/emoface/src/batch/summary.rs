//! The report of a run.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::Shard;

/// A failed item, or one made with a warning, in the summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// Manifest line.
    pub line: usize,
    /// Output name.
    pub output: String,
    /// Why.
    pub reason: String,
}

/// The report of a run, also written as JSON into the output folder.
#[derive(Clone, Debug, Serialize, Deserialize)]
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

/// Why the shards' summaries cannot be joined.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("{dir}: no shard summaries (batch-summary-<i>-of-<n>.json) in this folder")]
    NoShards { dir: PathBuf },
    #[error("{path}: {problem}")]
    Unreadable { path: PathBuf, problem: String },
    #[error(
        "{dir}: the summaries are of runs split {counts} ways; join one run's shards at a time"
    )]
    MixedCounts { dir: PathBuf, counts: String },
    #[error(
        "{dir}: shard{plural} {missing} of {count} {verb} no summary yet (still running, or stopped before writing it)"
    )]
    Missing {
        dir: PathBuf,
        missing: String,
        count: usize,
        plural: &'static str,
        verb: &'static str,
    },
}

impl Summary {
    /// Read every shard's summary in `dir` (`batch-summary-<i>-of-<n>.json`) and join them into the
    /// summary of the whole run: counts and hours add up, failures and warnings are listed in
    /// manifest order, the wall time is the longest shard's (shards run side by side) and the
    /// throughput is the whole run's over it. Every shard of the run must be there.
    pub fn merge_shards(dir: &Path) -> Result<Summary, MergeError> {
        let entries = std::fs::read_dir(dir).map_err(|e| MergeError::Unreadable {
            path: dir.to_path_buf(),
            problem: e.to_string(),
        })?;
        let mut shards = Vec::new();
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if !Summary::is_file_name(&name) || name == Summary::file_name(Shard::ALL) {
                continue;
            }
            let path = entry.path();
            let unreadable = |problem: String| MergeError::Unreadable {
                path: path.clone(),
                problem,
            };
            let text = std::fs::read_to_string(&path).map_err(|e| unreadable(e.to_string()))?;
            let summary: Summary = serde_json::from_str(&text)
                .map_err(|e| unreadable(format!("not a summary: {e}")))?;
            if Summary::file_name(summary.shard) != name {
                return Err(unreadable(format!(
                    "holds the summary of shard {}/{}",
                    summary.shard.index, summary.shard.count
                )));
            }
            shards.push(summary);
        }
        Summary::join(dir, shards)
    }

    fn join(dir: &Path, mut shards: Vec<Summary>) -> Result<Summary, MergeError> {
        shards.sort_by_key(|s| s.shard.index);
        let first = shards.first().ok_or_else(|| MergeError::NoShards {
            dir: dir.to_path_buf(),
        })?;
        let count = first.shard.count;
        let counts: BTreeSet<usize> = shards.iter().map(|s| s.shard.count).collect();
        if counts.len() > 1 {
            let counts: Vec<String> = counts.iter().map(usize::to_string).collect();
            return Err(MergeError::MixedCounts {
                dir: dir.to_path_buf(),
                counts: counts.join(" and "),
            });
        }
        let present: BTreeSet<usize> = shards.iter().map(|s| s.shard.index).collect();
        let missing: Vec<String> = (0..count)
            .filter(|i| !present.contains(i))
            .map(|i| i.to_string())
            .collect();
        if !missing.is_empty() {
            let one = missing.len() == 1;
            return Err(MergeError::Missing {
                dir: dir.to_path_buf(),
                missing: missing.join(", "),
                count,
                plural: if one { "" } else { "s" },
                verb: if one { "has" } else { "have" },
            });
        }
        let sum = |f: fn(&Summary) -> usize| shards.iter().map(f).sum::<usize>();
        let listed = |f: fn(&Summary) -> &Vec<Failure>| {
            let mut all: Vec<Failure> = shards.iter().flat_map(|s| f(s).iter().cloned()).collect();
            all.sort_by_key(|f| f.line);
            all
        };
        let audio_hours: f64 = shards.iter().map(|s| s.audio_hours).sum();
        let wall_s = shards.iter().map(|s| s.wall_s).fold(0.0, f64::max);
        let failed = listed(|s| &s.failed);
        let done = sum(|s| s.done);
        let per_second = |x: f64| if wall_s > 0.0 { x / wall_s } else { 0.0 };
        Ok(Summary {
            manifest: first.manifest.clone(),
            out_dir: first.out_dir.clone(),
            shard: Shard::ALL,
            manifest_items: first.manifest_items,
            items: sum(|s| s.items),
            skipped: sum(|s| s.skipped),
            done,
            audio_hours_per_hour: per_second(audio_hours * 3600.0),
            items_per_s: per_second((done + failed.len()) as f64),
            failed,
            audio_hours,
            wall_s,
            jobs: sum(|s| s.jobs),
            stale_files_removed: sum(|s| s.stale_files_removed),
            warnings: listed(|s| &s.warnings),
        })
    }
}
