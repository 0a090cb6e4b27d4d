//! One training step against PyTorch autograd: tests/fixtures/train_step.safetensors, made by
//! scripts/make_train_step_fixtures.py (the `--tiny` network in the reference form, randomised
//! values, two clips).
//!
//! - `Trainer::step` on both clips (what `--accumulate 2` does): the mean of the clips' MSEs and,
//!   read back from Adam's first moment after the step (`m = (1 - beta1) g` at step 1), the mean
//!   gradient of every trained tensor, against torch's.
//! - Each dropout option on alone, on clip 0: the training forward with the pass torch's masks
//!   came from (the fixture holds the seed and the stream the masks were cut from), its loss and
//!   gradients against torch's with those masks at torch's own sites.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor, Var};
use emoface_neural::checkpoint::{Source, Weights};
use emoface_neural::{EmoFace, EmoFaceConfig, Form, Precision, Regularisation, TrainPass};
use emoface_train::init::{HostTensor, is_trained, tiny_config};
use emoface_train::{Params, TrainClip, Trainer};

/// Adam's beta1 (torch's default, as `optim::Adam` uses): step 1 leaves `m = (1 - beta1) g`.
const BETA1: f32 = 0.9;
/// Largest difference from torch's gradient, relative to the tensor's largest torch gradient:
/// float32 through two encoders. A gradient off by a factor (the MSE's scale, the accumulation's
/// averaging) or through a dropout at the wrong place misses by far more.
const GRAD_TOL: f32 = 1e-4;
/// Below this a gradient is rounding noise: the key biases' (softmax ignores a shift shared by all
/// keys, so theirs is zero up to rounding).
const GRAD_FLOOR: f32 = 1e-7;
/// Relative difference of the loss.
const LOSS_TOL: f64 = 1e-5;

const CASES: [&str; 6] = [
    "feat_proj_dropout",
    "hidden_dropout",
    "activation_dropout",
    "attention_dropout",
    "pos_encoder_dropout",
    "audio2rig_dropout",
];

struct Fixture(HashMap<String, Tensor>);

impl Fixture {
    fn load() -> Self {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/train_step.safetensors");
        Self(candle_core::safetensors::load(path, &Device::Cpu).expect("fixture readable"))
    }

    fn get(&self, name: &str) -> &Tensor {
        self.0
            .get(name)
            .unwrap_or_else(|| panic!("the fixture has no {name}"))
    }

    fn values(&self, name: &str) -> Vec<f32> {
        self.get(name)
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    }

    fn scalar(&self, name: &str) -> f64 {
        self.get(name).to_vec1::<f64>().unwrap()[0]
    }

    fn params(&self) -> Params {
        let tensors: BTreeMap<String, HostTensor> = self
            .0
            .iter()
            .filter_map(|(k, t)| {
                let name = k.strip_prefix("param.")?;
                Some((name.to_string(), HostTensor::from_tensor(t).unwrap()))
            })
            .collect();
        assert!(!tensors.is_empty());
        Params { tensors }
    }

    fn clip(&self, model: &EmoFace, i: usize) -> TrainClip {
        let audio = self.values(&format!("clip{i}.audio"));
        let weights = self.get(&format!("clip{i}.weights"));
        let frames = weights.dim(0).unwrap();
        let weights = weights
            .to_vec2::<f32>()
            .unwrap()
            .into_iter()
            .map(|row| row.try_into().unwrap())
            .collect();
        let labels = self.get(&format!("clip{i}.labels")).clone();
        let rows = labels.dim(0).unwrap();
        assert!(rows <= frames);
        TrainClip {
            features: model.features(&audio, frames).unwrap(),
            weights,
            labels,
            rows,
            audio: PathBuf::from(format!("clip{i}")),
        }
    }
}

fn config() -> EmoFaceConfig {
    tiny_config(Form::Reference)
}

fn trained_names(params: &Params) -> Vec<String> {
    params
        .tensors
        .keys()
        .filter(|k| is_trained(k))
        .cloned()
        .collect()
}

/// Every trained tensor's gradient against the fixture's `case.grad.NAME`; the worst relative
/// difference.
fn compare_grads(f: &Fixture, case: &str, grads: &BTreeMap<String, Vec<f32>>) -> f32 {
    let mut worst = 0f32;
    for (name, got) in grads {
        let want = f.values(&format!("{case}.grad.{name}"));
        assert_eq!(got.len(), want.len(), "{case}: {name}");
        let scale = want.iter().fold(0f32, |m, x| m.max(x.abs()));
        let (i, diff) = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .enumerate()
            .fold(
                (0, 0f32),
                |best, (i, d)| if d > best.1 { (i, d) } else { best },
            );
        let rel = diff / scale.max(GRAD_FLOOR);
        worst = worst.max(rel);
        assert!(
            rel <= GRAD_TOL,
            "{case}: gradient of {name}[{i}] is {} against torch's {} ({rel:.1e} of its largest, \
             {scale:.3e})",
            got[i],
            want[i]
        );
    }
    let expected =
        f.0.keys()
            .filter(|k| k.starts_with(&format!("{case}.grad.")))
            .count();
    assert_eq!(
        grads.len(),
        expected,
        "{case}: every trained tensor compared"
    );
    worst
}

fn assert_loss(f: &Fixture, case: &str, loss: f64) {
    let want = f.scalar(&format!("{case}.loss"));
    let rel = ((loss - want) / want).abs();
    assert!(
        rel <= LOSS_TOL,
        "{case}: loss {loss} against torch's {want} ({rel:.1e})"
    );
}

#[test]
fn an_accumulated_step_has_torchs_loss_and_gradients() {
    let f = Fixture::load();
    let params = f.params();
    let names = trained_names(&params);
    let mut trainer = Trainer::new(config(), params, None).unwrap();
    let model = trainer.inference_model().unwrap();
    let clips = [f.clip(&model, 0), f.clip(&model, 1)];
    assert!(clips[1].rows < clips[1].features.dim(0).unwrap());
    let (loss, _) = trainer.step(&[&clips[0], &clips[1]], 1e-3).unwrap();
    assert_loss(&f, "none", loss);
    let grads: BTreeMap<String, Vec<f32>> = names
        .iter()
        .zip(&trainer.adam.m)
        .map(|(k, m)| (k.clone(), m.iter().map(|x| x / (1.0 - BETA1)).collect()))
        .collect();
    let worst = compare_grads(&f, "none", &grads);
    eprintln!(
        "no regularisation: loss {loss:.6}, {} tensors, worst gradient difference {worst:.1e}",
        grads.len()
    );
}

/// The training forward of clip 0 with `regularisation`, drawn from `seed`, and the gradient of
/// every trained tensor of its MSE.
fn one_clip_step(
    f: &Fixture,
    regularisation: &Regularisation,
    seed: u64,
) -> (f64, BTreeMap<String, Vec<f32>>) {
    let params = f.params();
    let names = trained_names(&params);
    let mut map: HashMap<String, Tensor> = params.to_tensors().unwrap().into_iter().collect();
    let vars: Vec<Var> = names
        .iter()
        .map(|k| Var::from_tensor(&map[k]).unwrap())
        .collect();
    for (k, v) in names.iter().zip(&vars) {
        map.insert(k.clone(), v.as_tensor().clone());
    }
    let w = Weights::from_tensors(map, Source::Safetensors, Some(config())).unwrap();
    let model = EmoFace::with_config(&w, config(), Precision::F32).unwrap();
    let clip = f.clip(&model, 0);
    let mut pass = TrainPass::new(regularisation, seed);
    let y = model
        .decode_train(&clip.features, &clip.weights, &mut pass)
        .unwrap()
        .narrow(0, 0, clip.rows)
        .unwrap();
    let loss = (y - &clip.labels)
        .unwrap()
        .sqr()
        .unwrap()
        .mean_all()
        .unwrap();
    let store = loss.backward().unwrap();
    let grads = names
        .iter()
        .zip(&vars)
        .map(|(k, v)| {
            let g = match store.get(v.as_tensor()) {
                Some(g) => g.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                None => vec![0.0; v.as_tensor().elem_count()],
            };
            (k.clone(), g)
        })
        .collect();
    (f64::from(loss.to_scalar::<f32>().unwrap()), grads)
}

fn with_site(case: &str, p: f64) -> Regularisation {
    let mut r = Regularisation::none();
    let site = match case {
        "feat_proj_dropout" => &mut r.feat_proj_dropout,
        "hidden_dropout" => &mut r.hidden_dropout,
        "activation_dropout" => &mut r.activation_dropout,
        "attention_dropout" => &mut r.attention_dropout,
        "pos_encoder_dropout" => &mut r.pos_encoder_dropout,
        "audio2rig_dropout" => &mut r.audio2rig_dropout,
        other => panic!("no dropout option {other}"),
    };
    *site = p;
    r
}

#[test]
fn each_dropout_site_alone_has_torchs_loss_and_gradients() {
    let f = Fixture::load();
    for case in CASES {
        let seed = f.get(&format!("{case}.seed")).to_vec1::<i64>().unwrap()[0] as u64;
        let p = f.scalar(&format!("{case}.p"));
        let regularisation = with_site(case, p);
        // The masks torch used are this seed's draws (what the pass below draws, in its order).
        let masks = f.values(&format!("{case}.masks"));
        let stream = TrainPass::new(&regularisation, seed)
            .keep_mask(&[masks.len()], p)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(
            stream, masks,
            "{case}: the fixture's masks are not seed {seed}'s"
        );
        let (loss, grads) = one_clip_step(&f, &regularisation, seed);
        assert_loss(&f, case, loss);
        let worst = compare_grads(&f, case, &grads);
        eprintln!(
            "{case}: {} mask values, loss {loss:.6}, worst gradient difference {worst:.1e}",
            masks.len()
        );
    }
}
