//! Training learns and resumes exactly.
//!
//! A tiny network (`init::tiny_config`) on a synthetic dataset (`common::synthetic_dataset`: tones,
//! noise bursts and silences whose kind, with the clip's emotion, fixes every label) must bring the
//! training loss down by a clear factor and the validation MAE well below the trivial baseline (the
//! mean training frame), without regularisation and with the reference's (dropout, LayerDrop and
//! SpecAugment: the training loss is measured under them, so it falls less). A run stopped part-way
//! (mid-epoch, at an epoch's end, more than once) and resumed, with regularisation, must end with
//! exactly the bytes of a run that was never stopped.

mod common;

use std::path::Path;

use emoface_neural::{Decoder, EmoFace, EmoFaceConfig, Form, Regularisation};
use emoface_train::init::tiny_config;
use emoface_train::train::{self, BEST, LAST, METRICS, Outcome, Resume, STATE_FILE, TrainOptions};

fn options(data: &Path, form: Form, epochs: usize) -> TrainOptions {
    TrainOptions {
        val_fraction: 0.2,
        epochs,
        lr: 2e-3,
        step_size: 10,
        gamma: 0.7,
        accumulate: 2,
        seed: 3,
        val_every: 10,
        ..TrainOptions::paper(data.to_path_buf(), tiny_config(form))
    }
}

fn quiet(_: train::Event<'_>) {}

fn report(what: &str, o: &Outcome, secs: f64) {
    let first = o.history[0].train_loss;
    let last = o.history.last().unwrap();
    eprintln!(
        "{what}: {} epochs, {} steps in {secs:.1} s; loss {first:.5} -> {:.6} ({:.0}x); val MAE {:?}; \
         baseline {:?}",
        o.epochs_done,
        o.steps,
        last.train_loss,
        first / last.train_loss,
        last.val(),
        o.baseline
    );
}

fn learns(form: Form, regularisation: Regularisation, epochs: usize, loss: f64, share: f64) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    common::synthetic_dataset(&data, 30, 5, 1);
    let t0 = std::time::Instant::now();
    let regularised = regularisation != Regularisation::none();
    let o = TrainOptions {
        regularisation,
        ..options(&data, form, epochs)
    };
    let out = train::train(&dir.path().join("run"), o, None, &mut quiet).unwrap();
    let what = format!("{}, regularised {regularised}", form.name());
    report(&what, &out, t0.elapsed().as_secs_f64());
    assert_eq!(out.epochs_done, epochs);
    assert!(!out.stopped);
    let first = out.history[0].train_loss;
    let last = out.history.last().unwrap();
    assert!(
        last.train_loss < first / loss,
        "training loss {first} -> {}",
        last.train_loss
    );
    let val = last.val().expect("the last epoch is validated");
    let base = out.baseline.expect("a validation split");
    for (v, b, region) in [
        (val.full, base.full, "full"),
        (val.mouth, base.mouth, "mouth"),
        (val.eye, base.eye, "eye"),
    ] {
        assert!(
            v < b * share,
            "{region}: validation MAE {v} against baseline {b}"
        );
    }
    // Every epoch has its line, and the checkpoints exist.
    assert_eq!(out.history.len(), epochs);
    let lines = std::fs::read_to_string(out.dir.join(METRICS)).unwrap();
    assert_eq!(lines.lines().count(), epochs);
    assert!(out.dir.join(LAST).is_file() && out.dir.join(BEST).is_file());
}

#[test]
fn tiny_reference_network_learns_the_synthetic_task() {
    learns(Form::Reference, Regularisation::none(), 30, 50.0, 0.4);
}

#[test]
fn tiny_intended_network_learns_the_synthetic_task() {
    learns(Form::Intended, Regularisation::none(), 20, 20.0, 0.4);
}

#[test]
fn tiny_reference_network_learns_with_the_reference_regularisation() {
    learns(Form::Reference, Regularisation::reference(), 30, 2.0, 0.4);
}

#[test]
fn tiny_intended_network_learns_with_the_reference_regularisation() {
    learns(Form::Intended, Regularisation::reference(), 20, 2.0, 0.6);
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The records without their wall-clock times.
fn records(o: &Outcome) -> Vec<String> {
    o.history
        .iter()
        .map(|r| {
            let mut r = r.clone();
            r.elapsed_s = 0.0;
            serde_json::to_string(&r).unwrap()
        })
        .collect()
}

#[test]
fn resumed_runs_end_bit_identical_to_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    // 17 clips, 3 held out: 14 training clips, 5 steps of 3 clips per epoch (the last one of 2).
    common::synthetic_dataset(&data, 17, 4, 9);
    let o = TrainOptions {
        accumulate: 3,
        val_every: 2,
        ..options(&data, Form::Intended, 4)
    };
    let whole = dir.path().join("whole");
    let full = train::train(&whole, o.clone(), None, &mut quiet).unwrap();
    assert_eq!(full.steps, 20);

    // Stopped in the middle of epoch 1, at the end of epoch 2, in the middle of epoch 3.
    let parts = dir.path().join("parts");
    let first = train::train(&parts, o.clone(), Some(3), &mut quiet).unwrap();
    assert!(first.stopped && first.steps == 3 && first.epochs_done == 0);
    assert!(!parts.join(LAST).exists());
    let mut stops = vec![10, 13];
    let mut last = None;
    while last.is_none() {
        let stop = stops.first().copied();
        let r = train::resume(&parts, Resume::default(), stop, &mut quiet).unwrap();
        if let Some(s) = stop {
            assert!(r.stopped && r.steps == s, "{r:?}");
            stops.remove(0);
        } else {
            assert!(!r.stopped);
            last = Some(r);
        }
    }
    let last = last.unwrap();
    assert_eq!(last.steps, full.steps);
    for name in [LAST, BEST, STATE_FILE] {
        assert!(
            bytes(&whole.join(name)) == bytes(&parts.join(name)),
            "{name} differs after resuming"
        );
    }
    assert_eq!(records(&last), records(&full));
    assert_eq!(last.best, full.best);

    // More epochs on resume continue the schedule.
    let more = train::resume(
        &whole,
        Resume {
            epochs: Some(5),
            ..Resume::default()
        },
        None,
        &mut quiet,
    )
    .unwrap();
    assert_eq!((more.epochs_done, more.steps), (5, 25));
}

#[test]
fn a_run_folder_is_not_overwritten_and_resume_needs_a_state() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    common::synthetic_dataset(&data, 4, 3, 2);
    let run = dir.path().join("run");
    let o = options(&data, Form::Reference, 1);
    train::train(&run, o.clone(), None, &mut quiet).unwrap();
    let again = train::train(&run, o, None, &mut quiet)
        .unwrap_err()
        .to_string();
    assert!(again.contains("already holds a training run"), "{again}");
    let none = train::resume(
        &dir.path().join("nothing"),
        Resume::default(),
        None,
        &mut quiet,
    )
    .unwrap_err()
    .to_string();
    assert!(none.contains("no training state"), "{none}");
    let fewer = train::resume(
        &run,
        Resume {
            epochs: Some(0),
            ..Resume::default()
        },
        None,
        &mut quiet,
    )
    .unwrap_err()
    .to_string();
    assert!(fewer.contains("already done 1 epochs"), "{fewer}");
}

#[test]
fn bad_options_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    common::synthetic_dataset(&data, 3, 3, 2);
    for (o, want) in [
        (
            TrainOptions {
                lr: 0.0,
                ..options(&data, Form::Reference, 1)
            },
            "--lr",
        ),
        (
            TrainOptions {
                accumulate: 0,
                ..options(&data, Form::Reference, 1)
            },
            "--accumulate",
        ),
        (
            TrainOptions {
                val_fraction: 1.0,
                ..options(&data, Form::Reference, 1)
            },
            "--val-fraction",
        ),
    ] {
        let e = train::train(&dir.path().join("run"), o, None, &mut quiet)
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{e}");
    }
    assert!(!dir.path().join("run").exists());
}

/// The paper's ablations train (the loss falls) and their checkpoints load with their decoder.
#[test]
fn ablation_networks_train_and_load() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    common::synthetic_dataset(&data, 12, 4, 3);
    for (name, decoder, positional_encoding, form) in [
        ("lstm", Decoder::Lstm { layers: 2 }, true, Form::Intended),
        (
            "lstm-reference",
            Decoder::Lstm { layers: 2 },
            true,
            Form::Reference,
        ),
        ("fc", Decoder::Fc { layers: 2 }, true, Form::Reference),
        ("no-pe", Decoder::Transformer, false, Form::Intended),
    ] {
        let config = EmoFaceConfig {
            decoder,
            positional_encoding,
            ..tiny_config(form)
        };
        let o = TrainOptions {
            config: config.clone(),
            ..options(&data, form, 8)
        };
        let out = train::train(&dir.path().join(name), o, None, &mut quiet).unwrap();
        let (first, last) = (out.history[0].train_loss, out.history[7].train_loss);
        eprintln!("{name}: loss {first:.5} -> {last:.5}");
        assert!(last < first * 0.9, "{name}: loss {first} -> {last}");
        let model = EmoFace::load(&out.dir.join(LAST)).unwrap();
        assert_eq!(model.config(), &config, "{name}");
    }
}
