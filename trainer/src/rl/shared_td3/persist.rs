//! The learner's whole state as named files (a checkpoint's learner files): every online and
//! target network and the three Adam states (burnpack records, through [`crate::modbytes`]),
//! and `learner.bin` (the iteration counter and the target-policy noise RNG); the acting
//! policy's two networks likewise. One table per type lists each file and the part it holds;
//! saving and loading both walk it, so each file name is written once.

use burn::module::Module;
use burn::store::RecordError;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::learner::{SharedTd3, StepOptimizer};
use super::policy::Policy;
use crate::checkpoint::CheckpointError;
use crate::modbytes;

/// Why the learner's or the policy's state could not be saved or restored.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    /// A file of the state is not in the checkpoint.
    #[error(transparent)]
    Missing(#[from] CheckpointError),
    /// A file that does not decode into this learner (written by another config, or damaged).
    #[error("`{file}` does not fit this learner: {reason}")]
    Invalid { file: &'static str, reason: String },
    /// A part that could not be encoded.
    #[error("encoding `{file}`: {reason}")]
    Encode { file: &'static str, reason: String },
}

/// A network or an optimiser state, as bytes and back.
trait Part {
    fn to_bytes(&self) -> Result<Vec<u8>, RecordError>;
    fn load(&mut self, bytes: &[u8]) -> Result<(), RecordError>;
}

impl<M: Module> Part for M {
    fn to_bytes(&self) -> Result<Vec<u8>, RecordError> {
        modbytes::module_to_bytes(self)
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), RecordError> {
        *self = modbytes::module_from_bytes(self.clone(), bytes)?;
        Ok(())
    }
}

impl Part for StepOptimizer {
    fn to_bytes(&self) -> Result<Vec<u8>, RecordError> {
        modbytes::optimizer_to_bytes(&self.0)
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), RecordError> {
        let template = std::mem::replace(&mut self.0, StepOptimizer::fresh().0);
        self.0 = modbytes::optimizer_from_bytes(template, bytes)?;
        Ok(())
    }
}

/// The learner's parts, one row per file: its name and the field that holds it (`None`: a
/// network the variant does not have). `$b` is the borrow, `&` to save or `&mut` to load, so
/// that both expand this one table.
macro_rules! learner_parts {
    ($l:expr, $($b:tt)+) => {{
        let parts: [(&'static str, Option<$($b)+ dyn Part>); 12] = [
            ("encoder.bpk", Some($($b)+ $l.encoder)),
            ("actor.bpk", Some($($b)+ $l.actor)),
            ("critic.bpk", Some($($b)+ $l.critic)),
            ("target_encoder.bpk", Some($($b)+ $l.target_encoder)),
            ("target_actor.bpk", Some($($b)+ $l.target_actor)),
            ("target_critic.bpk", Some($($b)+ $l.target_critic)),
            ("opt_decoder_step.bpk", Some($($b)+ $l.opt_decoder_step)),
            ("opt_critic_step.bpk", Some($($b)+ $l.opt_critic_step)),
            ("opt_actor_step.bpk", Some($($b)+ $l.opt_actor_step)),
            // The matches borrow an optional network's content (as the table's trait object).
            ("actor_encoder.bpk", match $($b)+ $l.actor_encoder {
                Some(m) => Some(m),
                None => None,
            }),
            ("target_actor_encoder.bpk", match $($b)+ $l.target_actor_encoder {
                Some(m) => Some(m),
                None => None,
            }),
            ("decoder.bpk", match $($b)+ $l.decoder {
                Some(m) => Some(m),
                None => None,
            }),
        ];
        parts
    }};
}

/// The policy's parts, as `learner_parts!` lists the learner's.
macro_rules! policy_parts {
    ($p:expr, $($b:tt)+) => {{
        let parts: [(&'static str, $($b)+ dyn Part); 2] = [
            ("policy_encoder.bpk", $($b)+ $p.encoder),
            ("policy_actor.bpk", $($b)+ $p.actor),
        ];
        parts
    }};
}

/// The learner's counters and RNG, `learner.bin`.
const COUNTERS: &str = "learner.bin";

#[derive(Serialize, Deserialize)]
struct LearnerCounters {
    iteration: u64,
    noise_rng: ChaCha8Rng,
}

fn encode(file: &'static str, part: &dyn Part) -> Result<(String, Vec<u8>), StateError> {
    let bytes = part.to_bytes().map_err(|e| StateError::Encode {
        file,
        reason: e.to_string(),
    })?;
    Ok((file.to_string(), bytes))
}

fn decode(file: &'static str, part: &mut dyn Part, bytes: &[u8]) -> Result<(), StateError> {
    part.load(bytes).map_err(|e| StateError::Invalid {
        file,
        reason: e.to_string(),
    })
}

impl SharedTd3 {
    /// The learner's whole state as named files; [`load_state_files`](Self::load_state_files)
    /// restores it exactly.
    pub fn state_files(&self) -> Result<Vec<(String, Vec<u8>)>, StateError> {
        let mut out = Vec::new();
        for (file, part) in learner_parts!(self, &) {
            if let Some(part) = part {
                out.push(encode(file, part)?);
            }
        }
        let counters = LearnerCounters {
            iteration: self.iteration,
            noise_rng: self.noise_rng.clone(),
        };
        let bytes =
            bincode::serde::encode_to_vec(&counters, bincode::config::standard()).map_err(|e| {
                StateError::Encode {
                    file: COUNTERS,
                    reason: e.to_string(),
                }
            })?;
        out.push((COUNTERS.to_string(), bytes));
        Ok(out)
    }

    /// Restores [`state_files`](Self::state_files) into a learner built from the same config.
    /// `get(name)` returns a file's bytes; a missing or malformed file is an error naming it.
    pub fn load_state_files<'a>(
        &mut self,
        get: impl Fn(&str) -> Result<&'a [u8], CheckpointError>,
    ) -> Result<(), StateError> {
        for (file, part) in learner_parts!(self, &mut) {
            if let Some(part) = part {
                decode(file, part, get(file)?)?;
            }
        }
        let (counters, _): (LearnerCounters, usize) =
            bincode::serde::decode_from_slice(get(COUNTERS)?, bincode::config::standard())
                .map_err(|e| StateError::Invalid {
                    file: COUNTERS,
                    reason: e.to_string(),
                })?;
        self.iteration = counters.iteration;
        self.noise_rng = counters.noise_rng;
        Ok(())
    }
}

impl Policy {
    /// The policy's two networks as named files.
    pub fn state_files(&self) -> Result<Vec<(String, Vec<u8>)>, StateError> {
        policy_parts!(self, &)
            .into_iter()
            .map(|(file, part)| encode(file, part))
            .collect()
    }

    /// Loads [`state_files`](Self::state_files) over a policy of the same shape.
    pub fn load_state_files<'a>(
        &mut self,
        get: impl Fn(&str) -> Result<&'a [u8], CheckpointError>,
    ) -> Result<(), StateError> {
        for (file, part) in policy_parts!(self, &mut) {
            decode(file, part, get(file)?)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::learner::tests::{batch, device, small};
    use super::super::polyak::values;
    use super::super::{SharedTd3, Variant};
    use crate::checkpoint::Loaded;

    fn loaded(files: Vec<(String, Vec<u8>)>) -> Loaded {
        Loaded {
            step: 0,
            dir: "memory".into(),
            files: files.into_iter().collect(),
        }
    }

    /// Saving mid-run and loading into a fresh learner continues bit for bit: networks,
    /// targets, Adam moments, the iteration counter and the target-noise RNG all come back.
    #[test]
    fn state_files_restore_exactly() {
        for variant in Variant::ALL {
            let c = small(variant);
            let mut a = SharedTd3::new(c.clone(), &device());
            for k in 0..3 {
                a.update(&batch(&c, k));
            }
            let files = loaded(a.state_files().unwrap());
            let mut b = SharedTd3::new(c.clone().with_seed(99), &device());
            b.load_state_files(|name| files.file(name)).unwrap();
            assert_eq!(a.parameters(), b.parameters(), "{variant:?} after load");
            for k in 3..6 {
                let (sa, sb) = (a.update(&batch(&c, k)), b.update(&batch(&c, k)));
                assert_eq!(sa, sb, "{variant:?} iteration {k}");
            }
            assert_eq!(a.parameters(), b.parameters(), "{variant:?} continued");
            let (pa, pb) = (a.policy(), b.policy());
            let files = loaded(pa.state_files().unwrap());
            let mut pc = SharedTd3::new(c.clone().with_seed(5), &device()).policy();
            pc.load_state_files(|n| files.file(n)).unwrap();
            assert_eq!(values(&pb.actor), values(&pc.actor));
            assert_eq!(values(&pb.encoder), values(&pc.encoder));
        }
    }

    #[test]
    fn a_missing_or_foreign_file_is_named() {
        let c = small(Variant::SharedTd3);
        let a = SharedTd3::new(c.clone(), &device());
        let mut files = a.state_files().unwrap();
        files.retain(|(n, _)| n != "decoder.bpk");
        let mut b = SharedTd3::new(c.clone(), &device());
        let files = loaded(files);
        let err = b.load_state_files(|n| files.file(n)).unwrap_err();
        assert!(err.to_string().contains("decoder.bpk"), "{err}");
        // The critic's file of another learner's shape does not fit.
        let other = SharedTd3::new(c.clone().with_d_critic(9), &device());
        let mut files: std::collections::BTreeMap<_, _> =
            a.state_files().unwrap().into_iter().collect();
        let critic = other
            .state_files()
            .unwrap()
            .into_iter()
            .find(|(n, _)| n == "critic.bpk");
        files.insert("critic.bpk".into(), critic.unwrap().1);
        let files = loaded(files.into_iter().collect());
        let err = b.load_state_files(|n| files.file(n)).unwrap_err();
        assert!(
            matches!(
                err,
                super::StateError::Invalid {
                    file: "critic.bpk",
                    ..
                }
            ),
            "{err}"
        );
    }
}
