//! `emoface train`: train the EmoFace network on a dataset, or resume a run.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use emoface_neural::{Decoder, EmoFaceConfig, Form, Regularisation};
use emoface_train::train::{self, BEST, Event, LAST, LOSS_PNG, METRICS, Resume, TrainOptions};
use indicatif::{ProgressBar, ProgressStyle};

use super::convert::FormArg;

/// Flags that fix a run; `--resume` takes them from the run's state instead.
const RUN_FLAGS: [&str; 27] = [
    "out",
    "config",
    "tiny",
    "form",
    "wav2vec2",
    "decoder",
    "decoder_layers",
    "no_positional_encoding",
    "lr",
    "step_size",
    "gamma",
    "accumulate",
    "seed",
    "val_every",
    "val_fraction",
    "save_every_steps",
    "no_regularisation",
    "feat_proj_dropout",
    "attention_dropout",
    "hidden_dropout",
    "activation_dropout",
    "layerdrop",
    "mask_time_prob",
    "mask_time_length",
    "mask_time_min_masks",
    "pos_encoder_dropout",
    "audio2rig_dropout",
];

/// Layers of an ablation decoder when not given (the paper gives no size).
const ABLATION_LAYERS: usize = 2;

#[derive(Clone, Copy, clap::ValueEnum)]
enum DecoderArg {
    Transformer,
    Lstm,
    Fc,
}

#[derive(Args)]
pub struct TrainArgs {
    /// Training data: a folder in the reference layout (DATA/WAV/<name>.wav with
    /// DATA/VALID_CTR/<name>.txt) or a CSV manifest, as `emoface dataset check` takes.
    #[arg(long, value_name = "DATA", required_unless_present = "resume")]
    data: Option<PathBuf>,
    /// Folder of the run: checkpoints (last.safetensors, best.safetensors), metrics.jsonl,
    /// loss.png, run.json and the training state.
    #[arg(long, value_name = "DIR", required_unless_present = "resume")]
    out: Option<PathBuf>,
    /// Continue the run in DIR exactly where its state was saved (after a kill too), with its
    /// options; --epochs may raise the number of epochs, --data/--val-data point to moved data.
    #[arg(long, value_name = "DIR", conflicts_with_all = RUN_FLAGS)]
    resume: Option<PathBuf>,
    /// Separate validation data (default: --val-fraction of --data is held out).
    #[arg(long, value_name = "DATA")]
    val_data: Option<PathBuf>,
    /// Share of --data held out for validation, chosen by --seed (0: no validation) [default: 0.05].
    #[arg(long, value_name = "F", conflicts_with = "val_data")]
    val_fraction: Option<f64>,
    /// Network sizes and form as JSON (the `config` object of a run's run.json has the fields);
    /// default: the paper's sizes.
    #[arg(long, value_name = "FILE", conflicts_with = "tiny")]
    config: Option<PathBuf>,
    /// A tiny network (wav2vec 2.0 width 32, Audio2Rig width 32, 2 + 2 layers) for smoke runs.
    #[arg(long)]
    tiny: bool,
    /// Audio2Rig form: `reference` (as the reference code behaves: no positions, frames
    /// independent) or `intended` (the paper's: positions, attention across time).
    #[arg(long, value_enum)]
    form: Option<FormArg>,
    /// The decoder: `transformer` (the paper's Audio2Rig) or one of its ablations, `lstm` (torch's
    /// nn.LSTM, width as Audio2Rig's) or `fc` (Linear + ReLU layers of that width).
    #[arg(long, value_enum)]
    decoder: Option<DecoderArg>,
    /// Layers of the `lstm` or `fc` decoder [default: 2].
    #[arg(long, value_name = "N")]
    decoder_layers: Option<usize>,
    /// Leave the positional encoding out (the paper's ablation).
    #[arg(long)]
    no_positional_encoding: bool,
    /// Start wav2vec 2.0 from a Hugging Face checkpoint: a folder with config.json and
    /// model.safetensors or pytorch_model.bin, or a hub id in the local hub cache (e.g.
    /// facebook/wav2vec2-base-960h, as the paper). Without it wav2vec 2.0 starts random.
    #[arg(long, value_name = "MODEL")]
    wav2vec2: Option<String>,
    /// Epochs to train [default: 3000, the paper's].
    #[arg(long, value_name = "N")]
    epochs: Option<usize>,
    /// Adam learning rate [default: 1e-5, the paper's].
    #[arg(long, value_name = "LR")]
    lr: Option<f64>,
    /// StepLR: multiply the learning rate by --gamma every this many epochs [default: 100].
    #[arg(long, value_name = "EPOCHS")]
    step_size: Option<usize>,
    /// StepLR factor [default: 0.995].
    #[arg(long, value_name = "GAMMA")]
    gamma: Option<f64>,
    /// Clips per optimizer step (batch 1, gradients averaged over N clips) [default: 1].
    #[arg(long, value_name = "N")]
    accumulate: Option<usize>,
    /// Seed of the initialisation, the validation split and the clip order [default: 0].
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Validate (MAE full / mouth / eye) every N epochs and after the last [default: 10].
    #[arg(long, value_name = "N")]
    val_every: Option<usize>,
    /// Also save the training state every N optimizer steps (default: after every epoch only).
    #[arg(long, value_name = "N")]
    save_every_steps: Option<usize>,
    /// Train without dropout, LayerDrop or SpecAugment (every probability 0; the flags below may
    /// then turn single ones on).
    #[arg(long)]
    no_regularisation: bool,
    /// wav2vec 2.0 dropout after the feature projection [default: 0.1, as wav2vec2-base-960h].
    #[arg(long, value_name = "P")]
    feat_proj_dropout: Option<f64>,
    /// wav2vec 2.0 dropout on the attention probabilities [default: 0.1].
    #[arg(long, value_name = "P")]
    attention_dropout: Option<f64>,
    /// wav2vec 2.0 dropout after the encoder's layer norm, each attention and each FFN
    /// [default: 0.1].
    #[arg(long, value_name = "P")]
    hidden_dropout: Option<f64>,
    /// wav2vec 2.0 dropout inside each FFN, after the GELU [default: 0.1].
    #[arg(long, value_name = "P")]
    activation_dropout: Option<f64>,
    /// wav2vec 2.0 LayerDrop: probability of skipping each encoder layer [default: 0.1].
    #[arg(long, value_name = "P")]
    layerdrop: Option<f64>,
    /// SpecAugment time masking: share of frames that start a span [default: 0.05].
    #[arg(long, value_name = "P")]
    mask_time_prob: Option<f64>,
    /// SpecAugment: frames per masked span [default: 10].
    #[arg(long, value_name = "N")]
    mask_time_length: Option<usize>,
    /// SpecAugment: fewest spans per clip [default: 2].
    #[arg(long, value_name = "N")]
    mask_time_min_masks: Option<usize>,
    /// Dropout after the positional encoding [default: 0.1].
    #[arg(long, value_name = "P")]
    pos_encoder_dropout: Option<f64>,
    /// Audio2Rig's dropout (attention, after it, in and after the FFN) [default: 0.1].
    #[arg(long, value_name = "P")]
    audio2rig_dropout: Option<f64>,
    /// Stop after N optimizer steps in all, with the state saved (for tests and time-sliced jobs).
    #[arg(long, value_name = "N", hide = true)]
    stop_after_steps: Option<u64>,
}

pub fn run(args: TrainArgs) -> Result<()> {
    let mut progress = Progress::new();
    let outcome = if let Some(dir) = &args.resume {
        let changes = Resume {
            epochs: args.epochs,
            data: args.data.clone(),
            val_data: args.val_data.clone(),
        };
        train::resume(dir, changes, args.stop_after_steps, &mut |e| {
            progress.event(e)
        })
    } else {
        let (Some(data), Some(out)) = (&args.data, &args.out) else {
            bail!("--data and --out are needed (or --resume DIR)");
        };
        let options = options(&args, data)?;
        train::train(out, options, args.stop_after_steps, &mut |e| {
            progress.event(e)
        })
    };
    progress.finish();
    let outcome = outcome?;
    let dir = &outcome.dir;
    if outcome.stopped {
        eprintln!(
            "stopped after {} steps ({} epochs done); continue with `emoface train --resume {}`",
            outcome.steps,
            outcome.epochs_done,
            dir.display()
        );
        return Ok(());
    }
    eprintln!(
        "trained {} epochs ({} steps): {}",
        outcome.epochs_done,
        outcome.steps,
        dir.join(LAST).display()
    );
    if let Some((epoch, full)) = outcome.best {
        eprintln!(
            "best validation MAE {full:.5} (full face) at epoch {epoch}: {}",
            dir.join(BEST).display()
        );
    }
    if let Some(b) = &outcome.baseline {
        eprintln!(
            "baseline (mean training frame) validation MAE {:.5} / {:.5} / {:.5} (full / mouth / eye)",
            b.full, b.mouth, b.eye
        );
    }
    eprintln!(
        "metrics {}, loss curves {}",
        dir.join(METRICS).display(),
        dir.join(LOSS_PNG).display()
    );
    Ok(())
}

/// The run's options from the flags, the paper's settings where a flag is not given.
fn options(args: &TrainArgs, data: &Path) -> Result<TrainOptions> {
    let mut config = match (&args.config, args.tiny) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            serde_json::from_str::<EmoFaceConfig>(&text)
                .with_context(|| format!("{}: not a network config", path.display()))?
        }
        (None, true) => emoface_train::init::tiny_config(Form::Reference),
        (None, false) => EmoFaceConfig::base(Form::Reference),
    };
    if let Some(form) = args.form {
        config.form = match form {
            FormArg::Reference => Form::Reference,
            FormArg::Intended => Form::Intended,
        };
    }
    let layers = args.decoder_layers.unwrap_or(ABLATION_LAYERS);
    config.decoder = match args.decoder {
        Some(DecoderArg::Lstm) => Decoder::Lstm { layers },
        Some(DecoderArg::Fc) => Decoder::Fc { layers },
        Some(DecoderArg::Transformer) => Decoder::Transformer,
        None => config.decoder,
    };
    if args.decoder_layers.is_some() && config.decoder == Decoder::Transformer {
        bail!("--decoder-layers is for --decoder lstm or fc (the transformer's are in --config)");
    }
    if args.no_positional_encoding {
        config.positional_encoding = false;
    }
    let mut o = TrainOptions::paper(data.to_path_buf(), config);
    o.val_data = args.val_data.clone();
    if let Some(f) = args.val_fraction {
        o.val_fraction = f;
    }
    o.wav2vec2 = args.wav2vec2.clone();
    macro_rules! set {
        ($($field:ident),*) => { $( if let Some(v) = args.$field { o.$field = v; } )* };
    }
    set!(
        epochs,
        lr,
        step_size,
        gamma,
        accumulate,
        seed,
        val_every,
        save_every_steps
    );
    if args.no_regularisation {
        o.regularisation = Regularisation::none();
    }
    let r = &mut o.regularisation;
    macro_rules! set_regularisation {
        ($($field:ident),*) => { $( if let Some(v) = args.$field { r.$field = v; } )* };
    }
    set_regularisation!(
        feat_proj_dropout,
        attention_dropout,
        hidden_dropout,
        activation_dropout,
        layerdrop,
        mask_time_prob,
        mask_time_length,
        mask_time_min_masks,
        pos_encoder_dropout,
        audio2rig_dropout
    );
    Ok(o)
}

/// A progress bar over the run's clips, with the running loss; epoch lines above it.
struct Progress {
    bar: Option<ProgressBar>,
}

impl Progress {
    fn new() -> Self {
        Self { bar: None }
    }

    fn say(&self, line: String) {
        match &self.bar {
            Some(bar) => bar.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }

    fn event(&mut self, e: Event<'_>) {
        match e {
            Event::Loading { done, total } => {
                let bar = self
                    .bar
                    .get_or_insert_with(|| bar(total as u64, "{msg} [{bar:30}] {pos}/{len} clips"));
                bar.set_message("loading");
                bar.set_position(done as u64);
            }
            Event::Started(s) => {
                if let Some(bar) = self.bar.take() {
                    bar.finish_and_clear();
                }
                let mut line = format!(
                    "{} training clips ({:.1} min), {} validation clips; {} parameters, {} trained",
                    s.train_clips,
                    s.train_frames as f64 / 3600.0,
                    s.val_clips,
                    s.parameters,
                    s.trained
                );
                if let Some(b) = &s.baseline {
                    line.push_str(&format!(
                        "; baseline validation MAE {:.5} / {:.5} / {:.5}",
                        b.full, b.mouth, b.eye
                    ));
                }
                if let Some((epochs, steps)) = s.resumed {
                    line.push_str(&format!("; resuming after {steps} steps ({epochs} epochs)"));
                }
                self.say(line);
                if !s.missing_wav2vec2.is_empty() {
                    self.say(format!(
                        "note: the wav2vec 2.0 checkpoint lacks {}; they start random",
                        s.missing_wav2vec2.join(", ")
                    ));
                }
                let total = (s.epochs * s.train_clips) as u64;
                let bar = bar(total, "{msg} [{bar:30}] {pos}/{len} clips ({eta})");
                if let Some((epochs, _)) = s.resumed {
                    bar.set_position((epochs * s.train_clips) as u64);
                }
                self.bar = Some(bar);
            }
            Event::Step {
                epoch,
                position,
                clips,
                epoch_loss,
                lr,
                ..
            } => {
                if let Some(bar) = &self.bar {
                    bar.set_position((epoch * clips + position) as u64);
                    bar.set_message(format!(
                        "epoch {} loss {epoch_loss:.6} lr {lr:.2e}",
                        epoch + 1
                    ));
                }
            }
            Event::Validating { epoch } => {
                if let Some(bar) = &self.bar {
                    bar.set_message(format!("epoch {} validating", epoch + 1));
                }
            }
            Event::Epoch(r) => {
                let mut line = format!(
                    "epoch {:>5}  loss {:.6}  lr {:.3e}",
                    r.epoch, r.train_loss, r.lr
                );
                if let Some(m) = r.val() {
                    line.push_str(&format!(
                        "  val MAE {:.5} / {:.5} / {:.5}{}",
                        m.full,
                        m.mouth,
                        m.eye,
                        if r.best { " (best)" } else { "" }
                    ));
                }
                self.say(line);
            }
        }
    }

    fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

fn bar(len: u64, template: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}
