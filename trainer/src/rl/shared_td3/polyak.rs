//! Polyak averaging of the target networks, `theta' <- tau theta + (1 - tau) theta'` (the
//! paper's Policy module section), with two module visitors: one collects the online
//! network's parameters in traversal order, the other mixes them into the target's.

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::TensorData;

/// Collects a module's float parameters (plain, flattened) in traversal order.
pub(crate) struct CollectParams(pub Vec<Tensor<1>>);

impl ModuleVisitor for CollectParams {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().inner();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

/// Replaces each float parameter by `tau * online + (1 - tau) * target`, in traversal order.
struct Polyak {
    online: std::vec::IntoIter<Tensor<1>>,
    tau: f64,
}

impl ModuleMapper for Polyak {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let online = self
            .online
            .next()
            .expect("target and online modules differ");
        let tau = self.tau;
        param.map(|t| {
            if crate::rl::fused_lstm::supported(&t.device()) {
                mix_fused(t, online, tau)
            } else {
                mix_composed(t, online, tau)
            }
        })
    }
}

/// `t (1 - tau) + online tau` in burn tensor ops.
fn mix_composed<const D: usize>(t: Tensor<D>, online: Tensor<1>, tau: f64) -> Tensor<D> {
    let dims = t.dims();
    t.mul_scalar(1.0 - tau) + online.reshape(dims).mul_scalar(tau)
}

/// [`mix_composed`] in one pass over host values, split over the rayon threads: the same
/// f32 arithmetic in the same order, so the same bits, at a third of the memory traffic.
fn mix_fused<const D: usize>(t: Tensor<D>, online: Tensor<1>, tau: f64) -> Tensor<D> {
    use rayon::prelude::*;
    let (shape, device) = (t.shape(), t.device());
    let values = |x: TensorData| {
        x.convert::<f32>()
            .try_into_vec::<f32>()
            .expect("f32 tensor")
    };
    let mut mixed = values(t.into_data());
    let online = values(online.into_data());
    let (keep, take) = ((1.0 - tau) as f32, tau as f32);
    mixed
        .par_chunks_mut(16 * 1024)
        .zip(online.par_chunks(16 * 1024))
        .for_each(|(t, o)| {
            for (t, &o) in t.iter_mut().zip(o) {
                *t = *t * keep + o * take;
            }
        });
    Tensor::from_data(TensorData::new(mixed, shape), &device)
}

/// `target <- tau * online + (1 - tau) * target` for two modules of the same structure.
pub fn soft_update<M: Module>(target: M, online: &M, tau: f64) -> M {
    let mut collect = CollectParams(Vec::new());
    online.visit(&mut collect);
    let mut polyak = Polyak {
        online: collect.0.into_iter(),
        tau,
    };
    target.map(&mut polyak)
}

/// Every float parameter of `module`, one vector per parameter, in traversal order.
#[cfg(test)]
pub(crate) fn values<M: Module>(module: &M) -> Vec<Vec<f32>> {
    let mut collect = CollectParams(Vec::new());
    module.visit(&mut collect);
    collect
        .0
        .into_iter()
        .map(|t| t.into_data().try_to_vec::<f32>().unwrap())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::models::TemporalEncoderConfig;

    #[test]
    fn soft_update_mixes_by_tau() {
        let dev = Device::flex().autodiff();
        let online = TemporalEncoderConfig::new()
            .with_d_input(3)
            .with_d_hidden(2)
            .with_seed(1)
            .init(&dev);
        let target = TemporalEncoderConfig::new()
            .with_d_input(3)
            .with_d_hidden(2)
            .with_seed(2)
            .init(&dev)
            .valid();
        let (o, t) = (values(&online), values(&target));
        let mixed = values(&soft_update(target, &online, 0.25));
        for ((m, o), t) in mixed
            .iter()
            .flatten()
            .zip(o.iter().flatten())
            .zip(t.iter().flatten())
        {
            assert!((m - (0.25 * o + 0.75 * t)).abs() < 1e-6);
        }
    }

    /// The one-pass mix gives the bits of the composed tensor ops, on a parameter large enough
    /// to be split over threads.
    #[test]
    fn fused_mix_equals_the_composed_ops() {
        let dev = Device::flex();
        let n = 70_000;
        let wave = |k: f32| -> Vec<f32> { (0..n).map(|i| (i as f32 * k).sin()).collect() };
        let t = Tensor::<2>::from_data(TensorData::new(wave(0.37), [350, 200]), &dev);
        let o = Tensor::<1>::from_data(TensorData::new(wave(0.11), [n]), &dev);
        let bits = |x: Tensor<2>| x.into_data().try_to_vec::<f32>().unwrap();
        let fused = bits(mix_fused(t.clone(), o.clone(), 0.005));
        assert_eq!(fused, bits(mix_composed(t.clone(), o, 0.005)));
        assert_ne!(fused, bits(t));
    }
}
