//! The split of a run's data into training and validation clips, and how the state names them.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::TrainOptions;
use crate::dataset::Dataset;
use crate::error::{Error, Result};

/// Stream salt of the split (the epoch orders and the regularisation have their own).
const SPLIT_SALT: u64 = 0x5350_4c49_5421;

pub(super) fn refuse_problems(ds: &Dataset) -> Result<()> {
    match ds.problems.first() {
        Some(first) => Err(Error::Invalid {
            path: ds.path.clone(),
            count: ds.problems.len(),
            first: first.message.clone(),
        }),
        None => Ok(()),
    }
}

/// A clip of a dataset as the state records it: its index and name (checked on resume).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(super) struct ClipRef {
    pub(super) index: usize,
    pub(super) name: String,
}

pub(super) fn clip_refs(ds: &Dataset, idx: &[usize]) -> Vec<ClipRef> {
    idx.iter()
        .map(|&i| ClipRef {
            index: i,
            name: ds.clips[i].name.clone(),
        })
        .collect()
}

pub(super) fn resolve(ds: &Dataset, refs: &[ClipRef]) -> Result<Vec<usize>> {
    refs.iter()
        .map(|r| match ds.clips.get(r.index) {
            Some(c) if c.name == r.name => Ok(r.index),
            _ => Err(Error::Options(format!(
                "{}: the run used clip {} ({}), which the data no longer has at that place; \
                 resume with the data it was started with",
                ds.path.display(),
                r.index,
                r.name
            ))),
        })
        .collect()
}

/// The validation clips, as a dataset of their own for [`evaluate`].
pub(super) struct ValSet {
    pub(super) dataset: Dataset,
    pub(super) refs: Vec<ClipRef>,
}

impl ValSet {
    pub(super) fn new(ds: &Dataset, idx: Vec<usize>) -> Self {
        Self {
            refs: clip_refs(ds, &idx),
            dataset: Dataset {
                path: ds.path.clone(),
                kind: ds.kind,
                clips: idx.iter().map(|&i| ds.clips[i].clone()).collect(),
                problems: Vec::new(),
            },
        }
    }
}

/// Training clip indices and the validation set of a fresh run.
pub(super) fn split(data: &Dataset, o: &TrainOptions) -> Result<(Vec<usize>, Option<ValSet>)> {
    let all: Vec<usize> = (0..data.clips.len()).collect();
    if let Some(path) = &o.val_data {
        let ds = Dataset::open(path)?;
        refuse_problems(&ds)?;
        let idx = (0..ds.clips.len()).collect();
        return Ok((all, Some(ValSet::new(&ds, idx))));
    }
    let n = all.len();
    if o.val_fraction == 0.0 || n < 2 {
        return Ok((all, None));
    }
    let k = ((o.val_fraction * n as f64).round() as usize).clamp(1, n - 1);
    let mut order = all;
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(o.seed ^ SPLIT_SALT));
    let mut val: Vec<usize> = order[..k].to_vec();
    let mut train: Vec<usize> = order[k..].to_vec();
    val.sort_unstable();
    train.sort_unstable();
    Ok((train, Some(ValSet::new(data, val))))
}
