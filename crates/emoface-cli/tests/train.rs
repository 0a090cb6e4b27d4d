//! `emoface train` end to end: a tiny run on a synthetic dataset whose checkpoint `animate --model`
//! and `eval` read, a run killed with SIGKILL and resumed that ends with the bytes of an
//! uninterrupted one, and errors on one line.

mod common;
#[path = "../../emoface-train/tests/common/mod.rs"]
mod synth;
#[path = "../../emoface/tests/support/tools.rs"]
mod tools;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{emoface, saved, stderr, temp_files};

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 temporary path")
}

fn error_line(out: &std::process::Output) -> String {
    let err = stderr(out);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one error line: {err}");
    assert!(lines[0].starts_with("error: "), "{err}");
    lines[0].to_string()
}

/// Flags of a small, quick run.
fn tiny_run(data: &Path, out: &Path, epochs: &str) -> Vec<String> {
    [
        "train",
        "--data",
        s(data),
        "--out",
        s(out),
        "--tiny",
        "--epochs",
        epochs,
        "--lr",
        "2e-3",
        "--val-fraction",
        "0.2",
        "--val-every",
        "2",
        "--seed",
        "4",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect()
}

fn run(args: &[String]) -> std::process::Output {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    emoface(&args)
}

#[test]
fn a_trained_checkpoint_animates_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    synth::synthetic_dataset(&data, 10, 4, 5);
    let out = dir.path().join("run");
    let mut args = tiny_run(&data, &out, "3");
    args.extend(["--form", "intended"].map(String::from));
    let r = run(&args);
    assert!(r.status.success(), "{}", stderr(&r));
    let log = stderr(&r);
    assert!(
        log.contains("trained 3 epochs") && log.contains("baseline"),
        "{log}"
    );
    for name in [
        "last.safetensors",
        "best.safetensors",
        "loss.png",
        "run.json",
    ] {
        assert!(out.join(name).is_file(), "{name}");
    }
    let lines = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 3);
    let first: serde_json::Value = serde_json::from_str(lines.lines().next().unwrap()).unwrap();
    assert!(first["train_loss"].as_f64().unwrap() > 0.0);

    let model = out.join("last.safetensors");
    let info = emoface(&["inspect", s(&model)]);
    assert!(info.status.success(), "{}", stderr(&info));
    assert!(String::from_utf8_lossy(&info.stdout).contains("form        intended"));
    let wav = data.join("WAV/hap_000.wav");
    let anim = emoface(&["animate", s(&wav), "--model", s(&model), "-o", "-"]);
    assert!(anim.status.success(), "{}", stderr(&anim));
    // 4 segments of 100 ms: 24 frames of 174 values.
    let text = String::from_utf8(anim.stdout).unwrap();
    assert_eq!(text.lines().count(), 24);
    assert!(text.lines().all(|l| l.split(',').count() == 174));
    let eval = emoface(&[
        "eval",
        "--model",
        s(&out.join("best.safetensors")),
        "--data",
        s(&data),
    ]);
    assert!(eval.status.success(), "{}", stderr(&eval));
}

#[test]
fn wav2vec2_starts_from_a_hugging_face_folder() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    synth::synthetic_dataset(&data, 4, 3, 6);
    let hf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface-neural/tests/fixtures/hf/safetensors");
    let mut args = tiny_run(&data, &dir.path().join("run"), "1");
    args.extend(["--wav2vec2".to_string(), s(&hf).to_string()]);
    let r = run(&args);
    assert!(r.status.success(), "{}", stderr(&r));
    // The base sizes do not fit the tiny checkpoint.
    let r = emoface(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&dir.path().join("base")),
        "--wav2vec2",
        s(&hf),
    ]);
    assert!(!r.status.success());
    assert!(error_line(&r).contains("sizes"));
}

/// An ablation (the LSTM decoder) trains from the flags; `inspect` and `animate --model` read it.
#[test]
fn an_ablation_trains_inspects_and_animates() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    synth::synthetic_dataset(&data, 4, 3, 8);
    let out = dir.path().join("run");
    let mut args = tiny_run(&data, &out, "1");
    args.extend(["--decoder", "lstm", "--no-positional-encoding"].map(String::from));
    let r = run(&args);
    assert!(r.status.success(), "{}", stderr(&r));
    let model = out.join("last.safetensors");
    let info = emoface(&["inspect", s(&model)]);
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(text.contains("decoder     LSTM, 2 layers"), "{text}");
    assert!(text.contains("no positional encoding"), "{text}");
    let wav = data.join("WAV/hap_000.wav");
    let anim = emoface(&["animate", s(&wav), "--model", s(&model), "-o", "-"]);
    assert!(anim.status.success(), "{}", stderr(&anim));
    let r = emoface(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&dir.path().join("x")),
        "--tiny",
        "--decoder-layers",
        "3",
    ]);
    assert!(error_line(&r).contains("--decoder-layers"));
}

#[test]
fn a_killed_run_resumes_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    // 18 clips, 4 held out: 14 steps an epoch.
    synth::synthetic_dataset(&data, 18, 4, 7);
    // The run to kill is given 10,000 epochs, so that it cannot end before the kill, however fast
    // the machine; it is killed once its saved state holds 20 steps (the first epoch's checkpoint
    // written). The resume then cuts it to the epochs that the uninterrupted run is given, which
    // are chosen from the step the kill reached: nothing depends on how soon the kill lands.
    let parts = dir.path().join("parts");
    let mut args = tiny_run(&data, &parts, "10000");
    args.extend(["--save-every-steps", "1"].map(String::from));
    let mut child = Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let state = parts.join("train-state.safetensors");
    let start = Instant::now();
    while saved(&state).steps < 20 {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before it could be killed");
        }
        assert!(start.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let killed_at = saved(&state).steps;
    assert!(parts.join("last.safetensors").exists());
    // Two more epochs than the kill reached: the resume finishes the cut epoch and does one whole.
    let epochs = (killed_at / 14 + 2).to_string();

    let whole = dir.path().join("whole");
    let mut args = tiny_run(&data, &whole, &epochs);
    args.extend(["--save-every-steps", "1"].map(String::from));
    let r = run(&args);
    assert!(r.status.success(), "{}", stderr(&r));

    let r = emoface(&["train", "--resume", s(&parts), "--epochs", &epochs]);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(stderr(&r).contains("resuming after"), "{}", stderr(&r));
    for name in ["last.safetensors", "best.safetensors"] {
        assert!(
            std::fs::read(whole.join(name)).unwrap() == std::fs::read(parts.join(name)).unwrap(),
            "{name} differs after the kill and resume (killed at step {killed_at})"
        );
    }
    let epochs = |p: &Path| {
        std::fs::read_to_string(p.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["epoch"].clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(epochs(&parts), epochs(&whole));
    // No temporary files are left behind.
    let leftovers = temp_files(&parts);
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn training_errors_are_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing");
    let r = emoface(&[
        "train",
        "--data",
        s(&missing),
        "--out",
        s(&dir.path().join("run")),
        "--tiny",
    ]);
    assert!(!r.status.success());
    assert!(error_line(&r).contains("nothing"));
    let r = emoface(&["train", "--resume", s(dir.path())]);
    assert!(!r.status.success());
    assert!(error_line(&r).contains("no training state"));
    // Options of a run cannot change on resume.
    let r = emoface(&["train", "--resume", s(dir.path()), "--lr", "1e-3"]);
    assert!(!r.status.success());
    assert!(stderr(&r).contains("cannot be used with"), "{}", stderr(&r));
}

/// The validation MAE a run logs is what `emoface eval` gives its checkpoint on the same data.
#[test]
fn validation_mae_during_training_is_what_eval_gives_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let (data, val) = (dir.path().join("data"), dir.path().join("val"));
    synth::synthetic_dataset(&data, 6, 3, 8);
    synth::synthetic_dataset(&val, 3, 4, 9);
    let out = dir.path().join("run");
    let mut args = tiny_run(&data, &out, "2");
    let at = args.iter().position(|a| a == "--val-fraction").unwrap();
    args[at] = "--val-data".into();
    args[at + 1] = s(&val).into();
    let r = run(&args);
    assert!(r.status.success(), "{}", stderr(&r));
    let lines = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    let last: serde_json::Value = serde_json::from_str(lines.lines().last().unwrap()).unwrap();
    assert_eq!(last["epoch"], 2);
    let model = out.join("last.safetensors");
    let e = emoface(&[
        "eval",
        "--model",
        s(&model),
        "--data",
        s(&val),
        "--json",
        "-",
    ]);
    assert!(e.status.success(), "{}", stderr(&e));
    let json: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    let overall = &json["models"][0]["overall"];
    for region in ["full", "mouth", "eye"] {
        let logged = last[format!("val_{region}")].as_f64().unwrap();
        let evaluated = overall[region].as_f64().unwrap();
        assert!(
            (logged - evaluated).abs() <= 1e-9 * logged.abs(),
            "{region}: logged {logged}, eval {evaluated}"
        );
    }
}

/// PyTorch's reference model takes a trained checkpoint with `load_state_dict(strict=True)` and
/// computes what `animate --model` computes. Needs `$EMOFACE_PYTHON` (see `tools`).
#[test]
fn pytorch_loads_a_trained_checkpoint_strictly() {
    let Some(python) = tools::torch_python() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    synth::synthetic_dataset(&data, 6, 3, 8);
    let out = dir.path().join("run");
    let r = run(&tiny_run(&data, &out, "2"));
    assert!(r.status.success(), "{}", stderr(&r));
    let wav = data.join("WAV/sad_001.wav");
    let model = out.join("last.safetensors");
    let anim = emoface(&[
        "animate",
        s(&wav),
        "--emotion",
        "sad",
        "--model",
        s(&model),
        "--no-smooth",
        "--no-blink",
        "--no-gaze",
        "-o",
        s(&dir.path().join("rust.txt")),
    ]);
    assert!(anim.status.success(), "{}", stderr(&anim));
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts");
    let code = r#"
import sys, wave
import numpy as np, torch
from safetensors.torch import load_file
from transformers import Wav2Vec2Config
sys.path.insert(0, sys.argv[1])
from emoface_reference import EmoFace, normalise
w2v = Wav2Vec2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
    conv_dim=[16, 24, 24, 32, 32, 32, 24], num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=4,
    feat_extract_norm="group", do_stable_layer_norm=False, conv_bias=False, attn_implementation="eager")
m = EmoFace(w2v, d_model=32, nhead=2, ffn=64, layers=2, emo_dim=16).eval()
m.load_state_dict(load_file(sys.argv[2]), strict=True)
with wave.open(sys.argv[3]) as f:
    x = np.frombuffer(f.readframes(f.getnframes()), "<i2").astype("float32") / 32768
x = normalise(x)
t = len(x) * 60 // 16000
w = np.zeros((t, 7), "float32"); w[:, 5] = 1
with torch.no_grad():
    y = m(torch.from_numpy(x)[None], torch.from_numpy(w), "reference").numpy()
r = np.loadtxt(sys.argv[4], delimiter=",")
print(float(np.abs(y - r).max()))
"#;
    let py = Command::new(&python)
        .args([
            "-c",
            code,
            s(&scripts),
            s(&model),
            s(&wav),
            s(&dir.path().join("rust.txt")),
        ])
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let diff: f64 = String::from_utf8_lossy(&py.stdout).trim().parse().unwrap();
    // The text format has 6 decimals.
    assert!(diff < 2e-6, "torch and animate differ by {diff}");
}
