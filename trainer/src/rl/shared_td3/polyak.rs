//! Polyak averaging of the target networks, `theta' <- tau theta + (1 - tau) theta'` (the
//! paper's Policy module section), with two module visitors: one collects the online
//! network's parameters in traversal order, the other mixes them into the target's.

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;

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
            let dims = t.dims();
            t.mul_scalar(1.0 - tau) + online.reshape(dims).mul_scalar(tau)
        })
    }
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
}
