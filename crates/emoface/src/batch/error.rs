//! The batch run error, a leaf: the folder's modules import it, and it imports none of them.

use std::path::PathBuf;

use thiserror::Error;

/// A problem with a manifest, a shard or the output folder (problems of single items are reported
/// per item instead, and do not stop the run).
#[derive(Debug, Error)]
pub enum BatchError {
    /// The file cannot be read, or its header used.
    #[error(transparent)]
    Table(#[from] crate::manifest::ManifestError),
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
    #[error(
        "--shard auto: {var} {problem} (a Kubernetes Indexed Job sets JOB_COMPLETION_INDEX; its manifest sets JOB_COMPLETIONS to the Job's completions, as deploy/batch-job.yaml does)"
    )]
    JobShard { var: &'static str, problem: String },
    #[error("output folder {path}: {source}")]
    OutDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}
