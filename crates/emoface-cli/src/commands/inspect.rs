//! `emoface inspect`: a checkpoint's format, form, sizes and parameter count.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use emoface_neural::checkpoint::Source;
use emoface_neural::{Decoder, EmoFace};

use crate::engine::load;

#[derive(Args)]
pub struct InspectArgs {
    /// Checkpoint (.pth or .safetensors).
    model: PathBuf,
}

/// `emoface inspect MODEL`: format, form, sizes, parameter count.
pub fn inspect(args: InspectArgs) -> Result<()> {
    let weights = load(&args.model)?;
    let model =
        EmoFace::from_weights(&weights).with_context(|| format!("{}", args.model.display()))?;
    let c = model.config();
    let a = &c.audio;
    let format = match &weights.source {
        Source::Pth { nested_key: None } => "PyTorch state_dict (.pth)".to_string(),
        Source::Pth {
            nested_key: Some(k),
        } => format!("PyTorch state_dict under key {k:?} (.pth)"),
        Source::Safetensors => "safetensors".to_string(),
    };
    let sizes_from = if weights.config.is_some() {
        "metadata"
    } else {
        "tensor shapes (heads = width / 64)"
    };
    println!("file        {}", args.model.display());
    println!("format      {format}");
    if weights.legacy_weight_norm {
        println!("weight norm weight_g / weight_v (older transformers)");
    }
    println!("form        {} (sizes from {sizes_from})", c.form.name());
    println!("wav2vec 2.0 {a}");
    println!("emotion     embedding {} -> {}", c.emotion_dim, c.d_model);
    match c.decoder {
        Decoder::Transformer => println!(
            "Audio2Rig   {} layers, width {}, {} heads, FFN {}",
            c.layers, c.d_model, c.heads, c.ffn_dim
        ),
        Decoder::Lstm { layers } => {
            println!("decoder     LSTM, {layers} layers, width {}", c.d_model)
        }
        Decoder::Fc { layers } => println!(
            "decoder     fully connected, {layers} layers of width {} with ReLU",
            c.d_model
        ),
    }
    if !c.positional_encoding {
        println!("positions   no positional encoding");
    }
    println!("parameters  {}", weights.parameter_count());
    Ok(())
}
