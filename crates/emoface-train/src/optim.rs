//! Adam and StepLR with PyTorch's semantics, on host buffers so that their whole state can be saved
//! and restored exactly.
//!
//! - [`Adam`]: `torch.optim.Adam` without weight decay or amsgrad: `m = lerp(m, g, 1 - beta1)`,
//!   `v = beta2 v + (1 - beta2) g^2`, `p -= lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) +
//!   eps)`, the bias corrections in f64 as Python computes them. (candle's `AdamW` is the same with
//!   `weight_decay` 0, but its default is 0.01 and its moments cannot be saved.)
//! - [`step_lr`]: `torch.optim.lr_scheduler.StepLR`, stepped once per epoch: the rate is multiplied
//!   by `gamma` at every `step_size`-th epoch, by repeated multiplication as torch does it.

/// torch's Adam defaults.
pub const BETA1: f64 = 0.9;
pub const BETA2: f64 = 0.999;
pub const EPS: f64 = 1e-8;

/// Adam's moments for a list of parameters, and its step counts.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// First moments, one buffer per parameter.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
    /// Optimizer steps taken.
    pub t: u64,
    /// Steps each parameter has taken (torch's per-parameter `state["step"]`): a parameter that
    /// got no gradient at a step (a layer LayerDrop skipped) is left alone, as torch skips a
    /// parameter whose `grad` is `None`.
    pub steps: Vec<u64>,
}

impl Adam {
    /// Zero moments for parameters of these sizes.
    pub fn new(sizes: impl IntoIterator<Item = usize>) -> Self {
        let (m, v): (Vec<_>, Vec<_>) = sizes
            .into_iter()
            .map(|n| (vec![0f32; n], vec![0f32; n]))
            .unzip();
        Self {
            steps: vec![0; m.len()],
            m,
            v,
            t: 0,
        }
    }

    /// One step at learning rate `lr`: `params[i] -= ...` from `grads[i]`, `None` for a
    /// parameter without a gradient.
    pub fn step(&mut self, lr: f64, params: &mut [&mut [f32]], grads: &[Option<&[f32]>]) {
        self.t += 1;
        let b2 = BETA2 as f32;
        let (w1, w2) = ((1.0 - BETA1) as f32, (1.0 - BETA2) as f32);
        let eps = EPS as f32;
        for ((((p, g), m), v), steps) in params
            .iter_mut()
            .zip(grads)
            .zip(&mut self.m)
            .zip(&mut self.v)
            .zip(&mut self.steps)
        {
            let Some(g) = g else { continue };
            *steps += 1;
            let t = *steps as i32;
            let bias1 = 1.0 - BETA1.powi(t);
            let bias2_sqrt = (1.0 - BETA2.powi(t)).sqrt() as f32;
            let step_size = (lr / bias1) as f32;
            for (((p, &g), m), v) in p.iter_mut().zip(*g).zip(m.iter_mut()).zip(v.iter_mut()) {
                // torch's lerp_: m + w * (g - m).
                *m += w1 * (g - *m);
                *v = *v * b2 + w2 * g * g;
                let denom = v.sqrt() / bias2_sqrt + eps;
                *p -= step_size * (*m / denom);
            }
        }
    }
}

/// The learning rate of epoch `epoch` (0-based) under StepLR from `lr`.
pub fn step_lr(lr: f64, step_size: usize, gamma: f64, epoch: usize) -> f64 {
    let mut rate = lr;
    if step_size == 0 {
        return rate;
    }
    for _ in 0..epoch / step_size {
        rate *= gamma;
    }
    rate
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_lr_decays_every_step_size_epochs() {
        assert_eq!(step_lr(1e-5, 100, 0.995, 0), 1e-5);
        assert_eq!(step_lr(1e-5, 100, 0.995, 99), 1e-5);
        assert_eq!(step_lr(1e-5, 100, 0.995, 100), 1e-5 * 0.995);
        assert_eq!(step_lr(1e-5, 100, 0.995, 250), 1e-5 * 0.995 * 0.995);
    }

    /// The first Adam step moves every parameter by about lr against its gradient's sign.
    #[test]
    fn adam_first_step_is_lr_times_sign() {
        let mut adam = Adam::new([3]);
        let mut p = vec![1.0f32, 1.0, 1.0];
        adam.step(0.1, &mut [&mut p], &[Some(&[2.0, -0.5, 0.0])]);
        assert!((p[0] - 0.9).abs() < 1e-6 && (p[1] - 1.1).abs() < 1e-6 && p[2] == 1.0);
        assert_eq!((adam.t, adam.steps[0]), (1, 1));
    }
}
