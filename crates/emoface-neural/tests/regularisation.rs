//! Training-time regularisation: SpecAugment's spans against transformers' `_compute_mask_indices`
//! (tests/fixtures/spec_augment.json, made by scripts/make_regularisation_fixtures.py), dropout's
//! rate and scale, and the training forward without regularisation equal to the inference forward.

mod common;
use common::fixture;

use candle_core::Tensor;
use emoface::Emotion;
use emoface::emotion::EmotionTrack;
use emoface_neural::regularisation::{masked_span_count, time_mask};
use emoface_neural::{EmoFace, EmoFaceConfig, Form, Regularisation, TrainPass};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    prob: f64,
    length: usize,
    min_masks: usize,
    draws_per_length: usize,
    counts: Vec<Count>,
    draws: Vec<Draws>,
}

#[derive(Deserialize)]
struct Count {
    len: usize,
    prob: f64,
    length: usize,
    min_masks: usize,
    epsilon: f64,
    spans: usize,
}

#[derive(Deserialize)]
struct Draws {
    len: usize,
    frame_rate: Vec<f64>,
    masked_frames: Vec<u64>,
}

fn spec_augment() -> Fixture {
    let text = std::fs::read_to_string(fixture("spec_augment.json")).expect("fixture");
    serde_json::from_str(&text).expect("fixture parses")
}

#[test]
fn span_counts_are_transformers() {
    let f = spec_augment();
    assert!(f.counts.len() > 200);
    for c in &f.counts {
        assert_eq!(
            masked_span_count(c.len, c.prob, c.length, c.min_masks, c.epsilon),
            c.spans,
            "len {} prob {} length {} min {} epsilon {}",
            c.len,
            c.prob,
            c.length,
            c.min_masks,
            c.epsilon
        );
    }
}

/// Two estimates of a probability from `n1` and `n2` draws agree within 5 standard errors (and a
/// hair for probabilities near 0 or 1).
fn agree(p1: f64, n1: f64, p2: f64, n2: f64) -> bool {
    let p = (p1 * n1 + p2 * n2) / (n1 + n2);
    let se = (p * (1.0 - p) * (1.0 / n1 + 1.0 / n2)).sqrt();
    (p1 - p2).abs() <= 5.0 * se + 1e-4
}

#[test]
fn mask_placement_and_size_follow_transformers_distribution() {
    let f = spec_augment();
    let n = 40_000usize;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for d in &f.draws {
        let mut per_frame = vec![0u64; d.len];
        let mut masked = vec![0u64; d.len + 1];
        for _ in 0..n {
            let m = time_mask(d.len, f.prob, f.length, f.min_masks, &mut rng);
            for (c, &x) in per_frame.iter_mut().zip(&m) {
                *c += u64::from(x);
            }
            masked[m.iter().filter(|&&x| x).count()] += 1;
        }
        let (n1, n2) = (n as f64, f.draws_per_length as f64);
        for (i, (&ours, &theirs)) in per_frame.iter().zip(&d.frame_rate).enumerate() {
            let ours = ours as f64 / n1;
            assert!(
                agree(ours, n1, theirs, n2),
                "len {}: frame {i} masked at rate {ours:.4}, transformers {theirs:.4}",
                d.len
            );
        }
        for (k, (&ours, &theirs)) in masked.iter().zip(&d.masked_frames).enumerate() {
            let (ours, theirs) = (ours as f64 / n1, theirs as f64 / n2);
            assert!(
                agree(ours, n1, theirs, n2),
                "len {}: {k} frames masked at rate {ours:.4}, transformers {theirs:.4}",
                d.len
            );
        }
        let mean = |h: &[f64]| h.iter().sum::<f64>();
        eprintln!(
            "len {}: mean masked frames {:.3} here, {:.3} transformers",
            d.len,
            mean(&per_frame.iter().map(|&c| c as f64 / n1).collect::<Vec<_>>()),
            mean(&d.frame_rate)
        );
    }
}

#[test]
fn dropout_keeps_one_minus_p_scaled_by_its_inverse() {
    let settings = Regularisation::reference();
    for (p, seed) in [(0.1, 1u64), (0.5, 2), (0.9, 3)] {
        let mut pass = TrainPass::new(&settings, seed);
        let n = 200_000usize;
        let mask = pass.keep_mask(&[n], p).unwrap().to_vec1::<f32>().unwrap();
        let scale = (1.0 / (1.0 - p)) as f32;
        assert!(mask.iter().all(|&m| m == 0.0 || m == scale));
        let dropped = mask.iter().filter(|&&m| m == 0.0).count() as f64 / n as f64;
        let se = (p * (1.0 - p) / n as f64).sqrt();
        eprintln!("p {p}: dropped {dropped:.5} (6 se = {:.5})", 6.0 * se);
        assert!((dropped - p).abs() < 6.0 * se, "p {p}: dropped {dropped}");
        // The kept values average to 1: the expectation is unchanged.
        let mean = mask.iter().map(|&m| f64::from(m)).sum::<f64>() / n as f64;
        assert!(
            (mean - 1.0).abs() < 6.0 * se / (1.0 - p),
            "p {p}: mean {mean}"
        );
    }
}

#[test]
fn same_seed_same_draws_other_seed_other_draws() {
    let settings = Regularisation::reference();
    let draw = |seed| {
        TrainPass::new(&settings, seed)
            .keep_mask(&[1000], 0.3)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    };
    assert_eq!(draw(5), draw(5));
    assert_ne!(draw(5), draw(6));
}

fn clip(model: &EmoFace, samples: usize) -> (Tensor, Vec<emoface::emotion::EmotionWeights>) {
    let audio: Vec<f32> = (0..samples)
        .map(|i| ((i as f32) * 0.03).sin() + 0.3 * ((i as f32) * 0.17).cos())
        .collect();
    let t = samples * 60 / 16_000;
    let features = model
        .features(&emoface::audio::normalise(&audio), t)
        .unwrap();
    let weights = EmotionTrack::from(Emotion::Happy).frame_weights(t, 60);
    (features, weights)
}

#[test]
fn the_training_forward_without_regularisation_is_the_inference_forward() {
    for (file, form) in [
        ("tiny_a.pth", Form::Reference),
        ("tiny_a.pth", Form::Intended),
    ] {
        let w = emoface_neural::checkpoint::load(&fixture(file)).unwrap();
        let config = EmoFaceConfig {
            form,
            ..EmoFaceConfig::infer(&w).unwrap()
        };
        let model = EmoFace::with_config(&w, config, emoface_neural::Precision::F32).unwrap();
        let (features, weights) = clip(&model, 16_000);
        let eval = model.decode(&features, 0, &weights).unwrap();
        let none = Regularisation::none();
        let train = model
            .decode_train(&features, &weights, &mut TrainPass::new(&none, 3))
            .unwrap();
        let (a, b) = (
            eval.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            train.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        );
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{}: the training forward differs",
            form.name()
        );
        // With regularisation it differs, and the pass reports what it masked.
        let on = Regularisation::reference();
        let mut pass = TrainPass::new(&on, 3);
        let regularised = model.decode_train(&features, &weights, &mut pass);
        if form == Form::Intended {
            let r = regularised.unwrap();
            let r = r.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert!(a.iter().zip(&r).any(|(x, y)| x != y));
            assert!(pass.masked_frames() >= 10, "{}", pass.masked_frames());
        } else {
            // The reference form's attention dropout needs the split value path of a
            // training build (weights that track gradients).
            let e = regularised.unwrap_err().to_string();
            assert!(e.contains("training build"), "{e}");
        }
    }
}

/// A training build (every tensor a `Var`) runs the regularised forward in both forms, and the
/// gradient reaches `masked_spec_embed` through the masked frames.
#[test]
fn a_training_build_regularises_and_trains_the_mask_vector() {
    let w = emoface_neural::checkpoint::load(&fixture("tiny_a.pth")).unwrap();
    let inferred = EmoFaceConfig::infer(&w).unwrap();
    let plain = EmoFace::with_config(&w, inferred.clone(), emoface_neural::Precision::F32).unwrap();
    let (features, weights) = clip(&plain, 16_000);
    for form in [Form::Reference, Form::Intended] {
        let mut vars = Vec::new();
        let map = w
            .tensors()
            .unwrap()
            .into_iter()
            .map(|(k, t)| {
                let v = candle_core::Var::from_tensor(&t).unwrap();
                vars.push((k.to_string(), v.clone()));
                (k.to_string(), v.as_tensor().clone())
            })
            .collect();
        let config = EmoFaceConfig {
            form,
            ..inferred.clone()
        };
        let tw = emoface_neural::checkpoint::Weights::from_tensors(
            map,
            emoface_neural::checkpoint::Source::Safetensors,
            Some(config.clone()),
        )
        .unwrap();
        let model = EmoFace::with_config(&tw, config, emoface_neural::Precision::F32).unwrap();
        let on = Regularisation::reference();
        let mut pass = TrainPass::new(&on, 8);
        let y = model.decode_train(&features, &weights, &mut pass).unwrap();
        let grads = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let (_, embed) = vars
            .iter()
            .find(|(k, _)| k == "audio_encoder.masked_spec_embed")
            .unwrap();
        assert!(pass.masked_frames() >= 10);
        let g = grads
            .get(embed.as_tensor())
            .expect("a gradient for masked_spec_embed");
        let norm: f32 = g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap();
        assert!(norm > 0.0, "{}: zero gradient", form.name());
    }
}
