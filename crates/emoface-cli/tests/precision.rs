//! `animate --model M --precision bf16`: the AMX path where the CPU has it, a clear refusal where
//! it does not.

mod common;

use common::{emoface, speech, stderr};

fn model() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface-neural/tests/fixtures/tiny_a.pth")
}

fn animate(out: &std::path::Path, precision: &str) -> std::process::Output {
    emoface(&[
        "animate",
        speech("speech_16k.wav").to_str().unwrap(),
        "--emotion",
        "happy",
        "--model",
        model().to_str().unwrap(),
        "--precision",
        precision,
        "--no-smooth",
        "--no-blink",
        "--no-gaze",
        "-o",
        out.to_str().unwrap(),
    ])
}

#[test]
fn bf16_stays_near_f32_or_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let (exact, fast) = (dir.path().join("f32.txt"), dir.path().join("bf16.txt"));
    let run = animate(&exact, "f32");
    assert!(run.status.success(), "{}", stderr(&run));
    let run = animate(&fast, "bf16");
    if !emoface_neural::amx_available() {
        assert!(!run.status.success());
        assert!(stderr(&run).contains("AMX"), "{}", stderr(&run));
        assert!(!fast.exists());
        return;
    }
    assert!(run.status.success(), "{}", stderr(&run));
    let a = emoface::formats::read_file(&exact).unwrap();
    let b = emoface::formats::read_file(&fast).unwrap();
    assert_eq!(a.len(), b.len());
    let worst = a
        .frames()
        .iter()
        .zip(b.frames())
        .flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs()))
        .fold(0f32, f32::max);
    // bf16 keeps 8 significant bits: the outputs move, but stay close (a few 1e-3 on this model).
    assert!(
        worst > 0.0,
        "bf16 gave bit-identical output: not the bf16 path"
    );
    assert!(worst < 0.05, "bf16 is {worst} from f32");
}
