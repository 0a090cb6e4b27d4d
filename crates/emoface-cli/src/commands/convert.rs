//! `emoface convert`: a checkpoint checked and written as safetensors.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use emoface_neural::checkpoint;
use emoface_neural::{EmoFace, Form};

use crate::engine::load;

#[derive(Clone, Copy, ValueEnum)]
pub enum FormArg {
    Reference,
    Intended,
}

#[derive(Args)]
pub struct ConvertArgs {
    /// Checkpoint to read (.pth or .safetensors).
    input: PathBuf,
    /// safetensors file to write, with the model's form and sizes in its metadata.
    output: PathBuf,
    /// Record this form instead of the input's (a reference checkpoint means `reference`).
    #[arg(long, value_enum)]
    form: Option<FormArg>,
}

/// `emoface convert IN OUT.safetensors`: check the model, then write it with its config.
pub fn convert(args: ConvertArgs) -> Result<()> {
    if args.output.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        bail!(
            "{}: the output must be a .safetensors file",
            args.output.display()
        );
    }
    let weights = load(&args.input)?;
    let mut config = EmoFace::from_weights(&weights)
        .with_context(|| format!("{}", args.input.display()))?
        .config()
        .clone();
    if let Some(form) = args.form {
        config.form = match form {
            FormArg::Reference => Form::Reference,
            FormArg::Intended => Form::Intended,
        };
    }
    checkpoint::save_safetensors(&weights.tensors()?, &config, &args.output)?;
    eprintln!(
        "wrote {} ({} form, {} parameters)",
        args.output.display(),
        config.form.name(),
        weights.parameter_count()
    );
    Ok(())
}
