//! The report of a run.

use std::path::PathBuf;

use serde::Serialize;

use super::Shard;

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
