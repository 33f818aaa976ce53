//! Burn modules and optimiser states as bytes and back: the one place that writes and reads
//! burnpack records. The learner's checkpoint files, the perception checkpoints and the
//! exported encoder all go through it.
//!
//! Loading needs a template of the same structure (a module or optimiser built from the same
//! config): the record's tensors replace the template's, and a record of another structure
//! (a missing, extra or misshapen tensor) is an error.

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::{ModuleRecord, RecordError};
use burn::tensor::Bytes;

/// The burnpack record of `module`'s parameters.
pub fn module_to_bytes<M: Module>(module: &M) -> Result<Vec<u8>, RecordError> {
    Ok(module.clone().into_record().into_bytes()?.to_vec())
}

/// `template` with the parameters of the record `bytes`.
pub fn module_from_bytes<M: Module>(template: M, bytes: &[u8]) -> Result<M, RecordError> {
    template.try_load_record(ModuleRecord::from_bytes(Bytes::from_bytes_vec(
        bytes.to_vec(),
    ))?)
}

/// The record of an optimiser's state (Adam's moments and step counts).
pub fn optimizer_to_bytes(optimizer: &ModuleOptimizer) -> Result<Vec<u8>, RecordError> {
    Ok(optimizer.into_bytes()?.to_vec())
}

/// `template` with the state of the record `bytes`.
pub fn optimizer_from_bytes(
    template: ModuleOptimizer,
    bytes: &[u8],
) -> Result<ModuleOptimizer, RecordError> {
    template.from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::optim::AdamConfig;
    use burn::prelude::*;
    use burn::tensor::TensorData;

    #[derive(Module, Debug)]
    struct Layer {
        weight: Param<Tensor<2>>,
    }

    fn layer(rows: usize, fill: f32, device: &Device) -> Layer {
        let data = TensorData::new(vec![fill; rows * 3], [rows, 3]);
        Layer {
            weight: Param::from_data(data, device),
        }
    }

    fn values(l: &Layer) -> Vec<f32> {
        l.weight.val().into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn modules_round_trip_and_other_shapes_are_refused() {
        let dev = Device::flex();
        let bytes = module_to_bytes(&layer(2, 0.5, &dev)).unwrap();
        let loaded = module_from_bytes(layer(2, 0.0, &dev), &bytes).unwrap();
        assert_eq!(values(&loaded), vec![0.5; 6]);
        assert!(module_from_bytes(layer(4, 0.0, &dev), &bytes).is_err());
        assert!(module_from_bytes(layer(2, 0.0, &dev), &bytes[..bytes.len() / 2]).is_err());
    }

    #[test]
    fn optimizer_state_round_trips() {
        let fresh = AdamConfig::new().init();
        let bytes = optimizer_to_bytes(&fresh).unwrap();
        let loaded = optimizer_from_bytes(AdamConfig::new().init(), &bytes).unwrap();
        assert_eq!(optimizer_to_bytes(&loaded).unwrap(), bytes);
        assert!(optimizer_from_bytes(AdamConfig::new().init(), b"not a record").is_err());
    }
}
