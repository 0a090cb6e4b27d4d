//! The loop over epochs: steps, validation, checkpoints and the state saved as it goes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use emoface::animation::{Animation, FPS, Frame};
use emoface::audio::Speech;
use emoface::emotion::EmotionTrack;
use emoface::engine::{Engine, EngineError, Progress};
use emoface::output::atomic::RunLock;
use emoface_neural::{LongAudio, NeuralEngine};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::split::ValSet;
use super::state::{Best, State, StateMeta, write_checkpoint, write_state};
use super::step::{TrainClip, Trainer, load_clip};
use super::{
    BEST, Event, LAST, LOSS_PNG, METRICS, Outcome, RUN_JSON, STATE_FILE, Started, TrainOptions,
};
use crate::dataset::Dataset;
use crate::error::{Error, Result};
use crate::eval::{Mae, evaluate};
use crate::metrics::{self, EpochRecord};
use crate::optim::step_lr;

/// Stream salt of the epoch orders (the split and the regularisation have their own).
const ORDER_SALT: u64 = 0x4f52_4445_5221;

/// The trivial model: the mean training frame, for every frame.
struct MeanEngine {
    frame: Frame,
}

impl Engine for MeanEngine {
    fn name(&self) -> &str {
        "training-label mean"
    }

    fn animate_with_progress(
        &self,
        speech: &Speech,
        _emotion: &EmotionTrack,
        _progress: Progress<'_>,
    ) -> std::result::Result<Animation, EngineError> {
        Ok(Animation::new(FPS, vec![self.frame; speech.frame_count()]))
    }
}

pub(super) struct Run<'a> {
    dir: PathBuf,
    /// Held for the run's life.
    _lock: RunLock,
    meta: StateMeta,
    trainer: Trainer,
    clips: Vec<TrainClip>,
    val: Option<ValSet>,
    baseline: Option<Mae>,
    history: Vec<EpochRecord>,
    started: Instant,
    observer: &'a mut dyn FnMut(Event<'_>),
}

impl<'a> Run<'a> {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        out: &Path,
        lock: RunLock,
        state: State,
        data: Dataset,
        train_idx: Vec<usize>,
        val: Option<ValSet>,
        missing_wav2vec2: Vec<String>,
        resumed: Option<(usize, u64)>,
        observer: &'a mut dyn FnMut(Event<'_>),
    ) -> Result<Self> {
        let started = Instant::now();
        if train_idx.is_empty() {
            return Err(Error::Options(format!(
                "{}: no training clips",
                data.path.display()
            )));
        }
        let State { meta, params, adam } = state;
        let o = &meta.options;
        let trainer = Trainer::new(o.config.clone(), params, Some(adam))?
            .with_regularisation(o.regularisation.clone(), o.seed);
        let model = trainer.inference_model()?;
        let total = train_idx.len();
        let mut clips = Vec::with_capacity(total);
        let mut sum = vec![0f64; emoface::CONTROL_COUNT];
        let mut frames = 0usize;
        for (n, &i) in train_idx.iter().enumerate() {
            let clip = load_clip(&data.clips[i], &model)?;
            let labels = clip.labels.flatten_all()?.to_vec1::<f32>()?;
            for row in labels.chunks_exact(emoface::CONTROL_COUNT) {
                for (s, &v) in sum.iter_mut().zip(row) {
                    *s += f64::from(v);
                }
            }
            frames += clip.rows;
            clips.push(clip);
            observer(Event::Loading { done: n + 1, total });
        }
        drop(model);
        let mut mean = [0f32; emoface::CONTROL_COUNT];
        for (m, s) in mean.iter_mut().zip(&sum) {
            *m = (s / frames as f64) as f32;
        }
        let baseline = match &val {
            Some(v) => {
                let engine = MeanEngine { frame: mean };
                evaluate(&v.dataset, &[&engine], &mut |_, _| {})?
                    .remove(0)
                    .overall
                    .mae
            }
            None => None,
        };
        std::fs::create_dir_all(out).map_err(|source| Error::Write {
            path: out.to_path_buf(),
            source,
        })?;
        emoface::output::atomic::remove_stale_temp_files(out);
        // A new run saves its state before anything else, so that it can be resumed wherever it
        // is killed (a folder with metrics or checkpoints but no state could be neither resumed
        // nor restarted).
        if resumed.is_none() {
            write_state(&out.join(STATE_FILE), &meta, &trainer.params, &trainer.adam)?;
        }
        let history = metrics::keep_until(&out.join(METRICS), meta.epochs_done)?;
        let o = &meta.options;
        let info = Started {
            train_clips: clips.len(),
            val_clips: val.as_ref().map_or(0, |v| v.dataset.clips.len()),
            train_frames: frames,
            parameters: trainer.params.parameter_count(),
            trained: trainer.params.trained_count(),
            baseline,
            resumed,
            missing_wav2vec2,
            epochs: o.epochs,
            steps_per_epoch: clips.len().div_ceil(o.accumulate),
        };
        write_run_json(&out.join(RUN_JSON), &meta, &info)?;
        observer(Event::Started(&info));
        Ok(Self {
            dir: out.to_path_buf(),
            _lock: lock,
            meta,
            trainer,
            clips,
            val,
            baseline,
            history,
            started,
            observer,
        })
    }

    pub(super) fn go(&mut self, stop_after_steps: Option<u64>) -> Result<Outcome> {
        let o = self.meta.options.clone();
        let n = self.clips.len();
        while self.meta.epochs_done < o.epochs {
            let epoch = self.meta.epochs_done;
            let lr = step_lr(o.lr, o.step_size, o.gamma, epoch);
            let order = epoch_order(n, o.seed, epoch);
            let mut stopping = false;
            while self.meta.position < n {
                let at = self.meta.position;
                let group: Vec<&TrainClip> = order[at..(at + o.accumulate).min(n)]
                    .iter()
                    .map(|&c| &self.clips[c])
                    .collect();
                let (loss, _) = self.trainer.step(&group, lr)?;
                let meta = &mut self.meta;
                meta.position += group.len();
                meta.steps += 1;
                meta.epoch_loss_sum += loss * group.len() as f64;
                (self.observer)(Event::Step {
                    epoch,
                    position: meta.position,
                    clips: n,
                    steps: meta.steps,
                    loss,
                    epoch_loss: meta.epoch_loss_sum / meta.position as f64,
                    lr,
                });
                let stop = stop_after_steps.is_some_and(|s| meta.steps >= s);
                let save =
                    o.save_every_steps > 0 && meta.steps.is_multiple_of(o.save_every_steps as u64);
                if meta.position < n && (stop || save) {
                    self.save_state()?;
                }
                if stop {
                    if self.meta.position < n {
                        return Ok(self.outcome(true));
                    }
                    stopping = true;
                }
            }
            self.end_epoch(epoch, lr)?;
            if stopping && self.meta.epochs_done < o.epochs {
                return Ok(self.outcome(true));
            }
        }
        Ok(self.outcome(false))
    }

    fn save_state(&self) -> Result<()> {
        write_state(
            &self.dir.join(STATE_FILE),
            &self.meta,
            &self.trainer.params,
            &self.trainer.adam,
        )
    }

    fn end_epoch(&mut self, epoch: usize, lr: f64) -> Result<()> {
        let o = &self.meta.options;
        let config = o.config.clone();
        let n = self.clips.len();
        let done = epoch + 1;
        let due = done.is_multiple_of(o.val_every) || done == o.epochs;
        let val = match (&self.val, due) {
            (Some(v), true) => {
                (self.observer)(Event::Validating { epoch });
                let model = self.trainer.inference_model()?;
                let engine = NeuralEngine::new(model, LongAudio::Auto)?;
                evaluate(&v.dataset, &[&engine], &mut |_, _| {})?
                    .remove(0)
                    .overall
                    .mae
            }
            _ => None,
        };
        let best = match (val, self.meta.best) {
            (Some(m), Some(b)) => m.full < b.full,
            (Some(_), None) => true,
            _ => false,
        };
        let record = EpochRecord {
            epoch: done,
            steps: self.meta.steps,
            lr,
            train_loss: self.meta.epoch_loss_sum / n as f64,
            val_full: val.map(|m| m.full),
            val_mouth: val.map(|m| m.mouth),
            val_eye: val.map(|m| m.eye),
            best,
            elapsed_s: self.started.elapsed().as_secs_f64(),
        };
        metrics::append(&self.dir.join(METRICS), &record)?;
        write_checkpoint(&self.trainer.params, &config, &self.dir.join(LAST))?;
        if let (true, Some(m)) = (best, val) {
            write_checkpoint(&self.trainer.params, &config, &self.dir.join(BEST))?;
            self.meta.best = Some(Best {
                epoch: done,
                full: m.full,
            });
        }
        self.history.push(record);
        metrics::write_loss_curve(
            &self.dir.join(LOSS_PNG),
            &self.history,
            self.baseline.as_ref(),
        )?;
        let meta = &mut self.meta;
        meta.epochs_done = done;
        meta.position = 0;
        meta.epoch_loss_sum = 0.0;
        self.save_state()?;
        if let Some(r) = self.history.last() {
            (self.observer)(Event::Epoch(r));
        }
        Ok(())
    }

    fn outcome(&self, stopped: bool) -> Outcome {
        Outcome {
            epochs_done: self.meta.epochs_done,
            steps: self.meta.steps,
            stopped,
            history: self.history.clone(),
            baseline: self.baseline,
            best: self.meta.best.map(|b| (b.epoch, b.full)),
            dir: self.dir.clone(),
        }
    }
}

/// The clip order of epoch `epoch`: a permutation from a stream of its own.
fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    let stream = seed ^ ORDER_SALT ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(stream));
    order
}

/// `run.json`: the options, the split and the sizes, for people and scripts.
fn write_run_json(path: &Path, meta: &StateMeta, info: &Started) -> Result<()> {
    #[derive(Serialize)]
    struct RunJson<'a> {
        options: &'a TrainOptions,
        train_clips: Vec<&'a str>,
        val_clips: Vec<&'a str>,
        train_frames: usize,
        parameters: usize,
        trained: usize,
        baseline_val: Option<Mae>,
    }
    let doc = RunJson {
        options: &meta.options,
        train_clips: meta.train_clips.iter().map(|c| c.name.as_str()).collect(),
        val_clips: meta.val_clips.iter().map(|c| c.name.as_str()).collect(),
        train_frames: info.train_frames,
        parameters: info.parameters,
        trained: info.trained,
        baseline_val: info.baseline,
    };
    let mut text = serde_json::to_string_pretty(&doc).map_err(|e| Error::Options(e.to_string()))?;
    text.push('\n');
    emoface::formats::write_atomically(path, text.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epoch_orders_are_permutations_and_differ() {
        let a = epoch_order(20, 7, 0);
        let b = epoch_order(20, 7, 1);
        let mut s = a.clone();
        s.sort_unstable();
        assert_eq!(s, (0..20).collect::<Vec<_>>());
        assert_ne!(a, b);
        assert_eq!(a, epoch_order(20, 7, 0));
    }
}
