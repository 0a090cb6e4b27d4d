//! The articulation model's inputs for each frame of some clips, for fitting it
//! (`scripts/train_acoustic_model.py`): `articulation_inputs LAYOUT.json OUT_DIR AUDIO...` writes
//! `OUT_DIR/<audio stem>.npy`, float32, one row of inputs per 60 fps frame, and `OUT_DIR/_silence.npy`,
//! the inputs of a second of digital silence (the readouts are shifted to give a shut mouth there).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use emoface::audio::{self, Speech};
use emoface::engine::acoustic::{clip_cues, model::InputLayout};

fn main() -> Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [layout, out, audio @ ..] = args.as_slice() else {
        bail!("usage: articulation_inputs LAYOUT.json OUT_DIR AUDIO...");
    };
    let layout: InputLayout = serde_json::from_str(
        &std::fs::read_to_string(layout)
            .with_context(|| format!("reading {}", layout.display()))?,
    )
    .with_context(|| format!("parsing {}", layout.display()))?;
    std::fs::create_dir_all(out)?;
    let silence = Speech::from_samples_16k(vec![0.0; audio::SAMPLE_RATE as usize])?;
    write_inputs(&layout, &silence, &out.join("_silence.npy"))?;
    for path in audio {
        let stem = path.file_stem().context("audio path without a name")?;
        let out = out.join(stem).with_extension("npy");
        write_inputs(&layout, &audio::load(path)?, &out)?;
    }
    Ok(())
}

fn write_inputs(layout: &InputLayout, speech: &Speech, path: &Path) -> Result<()> {
    let inputs = layout.clip_inputs(&clip_cues(speech));
    write_npy(path, speech.frame_count(), layout.len(), &inputs)
}

/// A 2-D little-endian float32 array in NumPy's .npy format (version 1.0).
fn write_npy(path: &Path, rows: usize, cols: usize, data: &[f32]) -> Result<()> {
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // Magic (6) + version (2) + length (2) + header, padded with spaces to a multiple of 64, then \n.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in data {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}
