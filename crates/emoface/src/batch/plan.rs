//! Shards, and the plan of a run: every item's output files, checked over the whole manifest.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::{BatchError, Item, Manifest, Summary};
use crate::output::Output;

/// What a Kubernetes Indexed Job sets in each pod: its 0-based completion index.
pub const JOB_INDEX_VAR: &str = "JOB_COMPLETION_INDEX";
/// The shard count beside it. Kubernetes sets no such variable, so the Job's manifest sets it to
/// the Job's `completions` (deploy/batch-job.yaml).
pub const JOB_COUNT_VAR: &str = "JOB_COMPLETIONS";

/// A shard: items whose 0-based index `k` has `k % count == index`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based shard number.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// The whole manifest.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// The shard of a pod of a Kubernetes Indexed Job: its index from [`JOB_INDEX_VAR`] (which
    /// Kubernetes sets) and the count from [`JOB_COUNT_VAR`] (which the Job's manifest sets to its
    /// `completions`), as `var` reads them (`std::env::var` in a real run).
    pub fn from_job(var: impl Fn(&str) -> Option<String>) -> Result<Shard, BatchError> {
        let read = |name: &'static str| {
            let value = var(name).ok_or_else(|| BatchError::JobShard {
                var: name,
                problem: "is not set".into(),
            })?;
            value
                .trim()
                .parse::<usize>()
                .map_err(|_| BatchError::JobShard {
                    var: name,
                    problem: format!("is {value:?}, not a whole number"),
                })
        };
        let (index, count) = (read(JOB_INDEX_VAR)?, read(JOB_COUNT_VAR)?);
        if count == 0 || index >= count {
            return Err(BatchError::JobShard {
                var: JOB_INDEX_VAR,
                problem: format!(
                    "is {index}, but {JOB_COUNT_VAR} is {count}: the index must be below the count"
                ),
            });
        }
        Ok(Shard { index, count })
    }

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
