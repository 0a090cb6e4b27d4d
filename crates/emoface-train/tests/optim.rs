//! Adam and StepLR against torch.optim: tests/fixtures/adam_steplr.safetensors, made by
//! scripts/make_optim_fixtures.py (torch.optim.Adam at its defaults with StepLR, given gradients,
//! one parameter without a gradient at two steps), replayed through `optim::Adam` and `step_lr`.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use emoface_train::optim::{Adam, step_lr};

const NAMES: [&str; 3] = ["a", "b", "c"];
/// The README's figure ("replay `torch.optim` to 8e-8 relative"), the largest value that rounds to
/// it: f32 Adam in the same operations as torch's, so other CPUs round alike.
const README_RELATIVE: f64 = 8.5e-8;

fn fixture() -> HashMap<String, Tensor> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/adam_steplr.safetensors");
    candle_core::safetensors::load(path, &Device::Cpu).expect("fixture readable")
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn adam_and_step_lr_replay_torch() {
    let f = fixture();
    let lrs = f["lr"].to_vec1::<f64>().unwrap();
    let mut params: Vec<Vec<f32>> = NAMES
        .iter()
        .map(|k| values(&f[&format!("init.{k}")]))
        .collect();
    let mut adam = Adam::new(params.iter().map(Vec::len));
    let (lr0, step_size, gamma, per_epoch) = (0.01, 2, 0.7, 2);
    let mut worst = 0f64;
    for (step, &torch_lr) in lrs.iter().enumerate() {
        let lr = step_lr(lr0, step_size, gamma, step / per_epoch);
        assert!(
            ((lr - torch_lr) / torch_lr).abs() < 1e-15,
            "step {step}: lr {lr}, torch {torch_lr}"
        );
        let grads: Vec<Option<Vec<f32>>> = NAMES
            .iter()
            .map(|k| f.get(&format!("grad.{step}.{k}")).map(values))
            .collect();
        let grads: Vec<Option<&[f32]>> = grads.iter().map(|g| g.as_deref()).collect();
        let mut slices: Vec<&mut [f32]> = params.iter_mut().map(Vec::as_mut_slice).collect();
        adam.step(lr, &mut slices, &grads);
        for (k, p) in NAMES.iter().zip(&params) {
            let want = values(&f[&format!("after.{step}.{k}")]);
            for (i, (&x, &y)) in p.iter().zip(&want).enumerate() {
                let rel = f64::from((x - y).abs()) / f64::from(y.abs()).max(1e-3);
                worst = worst.max(rel);
                assert!(
                    rel <= README_RELATIVE,
                    "step {step} {k}[{i}]: {x} against torch's {y} ({rel:.2e})"
                );
            }
        }
    }
    eprintln!("{} steps, worst relative difference {worst:.2e}", lrs.len());
    assert_eq!(adam.t, lrs.len() as u64);
    // `b` had no gradient twice: two steps fewer, as torch counts them.
    assert_eq!(adam.steps, vec![12, 10, 12]);
}
