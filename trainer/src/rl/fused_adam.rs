//! Adam in one pass per parameter on the flex backend, with burn's arithmetic and burn's state.
//!
//! burn's `Adam` updates a parameter in about ten tensor ops (the two moments, the bias
//! corrections, the square root, the division, the step), each a full read and write of the
//! parameter's size; the learner's parameters are a few hundred kB, so the optimiser steps were
//! memory traffic on one thread. [`FusedAdam`] does the same arithmetic, element by element in
//! the same order and the same f32 roundings, in one loop split over the rayon threads. Its
//! results equal burn's `Adam` bit for bit (tested), and its per-parameter state is burn's
//! [`AdamState`], so checkpoints keep their format. Other backends run burn's `Adam` itself.

use burn::optim::{
    AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer,
};
use burn::prelude::*;
use burn::tensor::TensorData;
use rayon::prelude::*;

/// Elements per rayon job: below this a parameter is updated on the calling thread.
const CHUNK: usize = 16 * 1024;

/// Adam with burn's default constants (`AdamConfig::new()`: beta 0.9 / 0.999, epsilon 1e-5,
/// no weight decay, no AMSGrad).
#[derive(Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    /// burn's own Adam with the same constants, for the backends the fused pass does not serve.
    composed: burn::optim::Adam,
}

impl FusedAdam {
    pub fn new() -> Self {
        // `AdamConfig::new()`'s defaults (the test below holds the two to each other).
        Self {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-5,
            composed: AdamConfig::new().build(),
        }
    }

    /// A module optimiser (burn's per-parameter bookkeeping and records) stepping with this.
    pub fn module_optimizer() -> ModuleOptimizer {
        ModuleOptimizer::from(Self::new())
    }
}

impl Default for FusedAdam {
    fn default() -> Self {
        Self::new()
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 tensor")
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let device = tensor.device();
        if !super::fused_lstm::supported(&device) {
            return self.composed.step(lr, tensor, grad, state);
        }
        let shape = tensor.shape();
        let n = shape.num_elements();
        let mut p = values(tensor);
        let g = values(grad);
        let (b1, b2) = (self.beta_1, self.beta_2);
        let (f1, f2) = (1.0 - b1, 1.0 - b2);
        let (mut m, mut v, time, first) = match state {
            Some(s) => (
                values(s.momentum.moment_1),
                values(s.momentum.moment_2),
                s.momentum.time + 1,
                false,
            ),
            None => (vec![0.0; n], vec![0.0; n], 1, true),
        };
        let bias_correction2_sqrt = (1.0 - b2.powi(time as i32)).sqrt();
        let combined = bias_correction2_sqrt / (1.0 - b1.powi(time as i32));
        let eps = self.epsilon * bias_correction2_sqrt;
        let lr = lr as f32;
        // burn's order: m = m b1 + g f1; v = v b2 + g^2 f2 (on the first step m = g f1 and
        // v = g^2 f2, which keeps the sign of a -0.0 gradient as burn does);
        // p - (m c / (sqrt(v) + eps)) lr.
        let update = |p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]| {
            for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                if first {
                    *m = g * f1;
                    *v = (g * g) * f2;
                } else {
                    *m = *m * b1 + g * f1;
                    *v = *v * b2 + (g * g) * f2;
                }
                *p -= (*m * combined / (v.sqrt() + eps)) * lr;
            }
        };
        if n <= CHUNK {
            update(&mut p, &mut m, &mut v, &g);
        } else {
            p.par_chunks_mut(CHUNK)
                .zip(m.par_chunks_mut(CHUNK))
                .zip(v.par_chunks_mut(CHUNK))
                .zip(g.par_chunks(CHUNK))
                .for_each(|(((p, m), v), g)| update(p, m, v, g));
        }
        let tensor =
            |x: Vec<f32>| Tensor::<D>::from_data(TensorData::new(x, shape.clone()), &device);
        let momentum = AdaptiveMomentumState::new(time, tensor(m), tensor(v));
        (tensor(p), Some(AdamState::new(momentum)))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        burn::optim::Adam::to_device(state, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::GradientsParams;

    fn weights(l: &Linear) -> Vec<f32> {
        let w: &Param<Tensor<2>> = &l.weight;
        let mut out = w.val().into_data().try_into_vec::<f32>().unwrap();
        out.extend(
            l.bias
                .as_ref()
                .unwrap()
                .val()
                .into_data()
                .try_into_vec::<f32>()
                .unwrap(),
        );
        out
    }

    /// Three steps of a layer large enough to be split over threads, from the same gradients:
    /// the parameters equal burn's Adam bit for bit. Then a fused optimiser restored from burn's
    /// Adam record (a checkpoint written before) takes a fourth step equal to burn's again.
    #[test]
    fn equals_burns_adam_bit_for_bit() {
        let device = Device::flex().autodiff();
        let layer: Linear = LinearConfig::new(300, 200).init(&device);
        let initial = weights(&layer);
        let mut fused = FusedAdam::module_optimizer();
        let mut burns = AdamConfig::new().init();
        let (mut a, mut b) = (layer.clone(), layer);
        let grads_of = |l: &Linear, k: usize| {
            let x = Tensor::<2>::from_data(
                TensorData::new(
                    (0..4 * 300)
                        .map(|i| ((i * 7 + k) % 13) as f32 / 13.0 - 0.5)
                        .collect(),
                    [4, 300],
                ),
                &device,
            );
            let loss = l.forward(x).powi_scalar(2).sum();
            GradientsParams::from_grads(loss.backward(), l)
        };
        for k in 0..3 {
            let (ga, gb) = (grads_of(&a, k), grads_of(&b, k));
            a = fused.step(1e-3, a, ga);
            b = burns.step(1e-3, b, gb);
        }
        assert!(
            weights(&a) == weights(&b),
            "three steps differ from burn's Adam"
        );
        assert_ne!(weights(&a), initial, "the steps moved the parameters");
        let record = crate::modbytes::optimizer_to_bytes(&burns).unwrap();
        let mut resumed =
            crate::modbytes::optimizer_from_bytes(FusedAdam::module_optimizer(), &record).unwrap();
        let (ga, gb) = (grads_of(&a, 3), grads_of(&b, 3));
        a = resumed.step(1e-3, a, ga);
        b = burns.step(1e-3, b, gb);
        assert!(
            weights(&a) == weights(&b),
            "the resumed step differs from burn's Adam"
        );
    }
}
