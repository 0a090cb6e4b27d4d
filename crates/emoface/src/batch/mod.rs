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
//! ([`crate::output::atomic::remove_stale_temp_files`]) from every folder of the manifest, so a killed run
//! leaves nothing behind once the next one starts, while runs of other shards writing to the same
//! folder at the same time keep theirs.
//!
//! # Sharding
//! `--shard i/n` (0-based: `0/4` .. `3/4`) takes the items whose 0-based manifest index `k` has
//! `k % n == i`. The `n` shards of a manifest cover every item exactly once.

mod error;
mod manifest;
mod plan;
mod pool;
mod summary;

pub use crate::pipeline::EmotionSpec;
pub use manifest::{Item, Manifest, parse_formats};
pub use plan::{JOB_COUNT_VAR, JOB_INDEX_VAR, Plan, PlannedItem, Shard, fnv1a64, item_seed, plan};
pub use pool::{EngineSource, Outcome, Progress, RunOptions, run};
pub use summary::{Failure, MergeError, Summary};

pub use error::BatchError;
