//! The workers: items made in parallel, each through the pipeline, and the summary written.

use std::collections::HashMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::Serialize;

use super::{BatchError, Failure, Plan, PlannedItem, Summary, item_seed};
use crate::emotion::DEFAULT_TRANSITION_S;
use crate::engine::Engine;
use crate::error::panic_message;
use crate::output::PreviewOptions;
use crate::output::atomic;
use crate::pipeline;
use crate::post::PostSettings;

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
        .map(|d| atomic::remove_stale_temp_files(d))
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
    atomic::write(&summary_path, json.as_bytes()).map_err(|source| BatchError::OutDir {
        path: summary_path.clone(),
        source,
    })?;
    Ok((summary, outcomes))
}
