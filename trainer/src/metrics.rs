//! The training curves as typed records: one struct per MCAP topic of a run's
//! `logs/seg-NNNN.mcap`, with the topic's name beside it. The training server writes them and
//! `trainer report` reads them back, so the two sides share one definition of every field.
//!
//! Reading is tolerant of segments written before a field existed: a missing count reads as 0,
//! a missing figure as NaN (which the report leaves out of its curves), and so does a figure
//! logged as NaN (JSON has no NaN; serde_json writes `null`). Unknown fields are ignored.

use serde::de::{Deserializer, MapAccess, Visitor};
use serde::ser::Serializer;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::marker::PhantomData;

/// Topic of [`EpochRecord`].
pub const EPOCH_TOPIC: &str = "train/epoch";
/// Topic of [`UpdateRecord`].
pub const UPDATE_TOPIC: &str = "train/update";
/// Topic of [`RunRecord`].
pub const RUN_TOPIC: &str = "train/run";
/// Topic of [`CheckpointRecord`].
pub const CHECKPOINT_TOPIC: &str = "train/checkpoint";
/// Topic of [`EvalRecord`]: evaluation during training.
pub const EVAL_TOPIC: &str = "eval/protocol";
/// Topic of [`EvalBetaRecord`] in `trainer eval`'s `eval.mcap`.
pub const EVAL_BETA_TOPIC: &str = "eval/beta";
/// Topic of [`EvalBandRecord`] in `trainer eval`'s `eval.mcap`.
pub const EVAL_BAND_TOPIC: &str = "eval/band";
/// Topic of [`EvalSummaryRecord`] in `trainer eval`'s `eval.mcap`.
pub const EVAL_SUMMARY_TOPIC: &str = "eval/summary";

/// `eval/protocol`: the reduced validation protocol flown during training (`[eval]`) with the
/// learner's policy after an epoch's updates, and by the pilot alone (step: the epoch).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EvalRecord {
    pub epoch: u64,
    pub iteration: u64,
    /// Episodes of one flight.
    pub episodes: u64,
    #[serde(deserialize_with = "figure")]
    pub landing_success: f64,
    #[serde(deserialize_with = "figure")]
    pub inspection_success: f64,
    #[serde(deserialize_with = "figure")]
    pub unassisted_landing_success: f64,
    #[serde(deserialize_with = "figure")]
    pub unassisted_inspection_success: f64,
    #[serde(deserialize_with = "figure")]
    pub capture_request_ratio: f64,
    #[serde(deserialize_with = "figure")]
    pub request_to_capture_steps: f64,
    /// Wall time of the assisted flight.
    #[serde(deserialize_with = "figure")]
    pub seconds: f64,
}

impl Default for EvalRecord {
    fn default() -> Self {
        Self {
            epoch: 0,
            iteration: 0,
            episodes: 0,
            landing_success: f64::NAN,
            inspection_success: f64::NAN,
            unassisted_landing_success: f64::NAN,
            unassisted_inspection_success: f64::NAN,
            capture_request_ratio: f64::NAN,
            request_to_capture_steps: f64::NAN,
            seconds: f64::NAN,
        }
    }
}

/// `eval/beta`: one beta of one flight of `trainer eval` (step: the beta's index); the figures
/// of `envsim::validation::BetaResult`, undefined ones as `null`. Written for plotting tools;
/// the trainer itself reads `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct EvalBetaRecord<'a> {
    /// `assisted` or `unassisted`.
    pub flight: &'a str,
    #[serde(flatten)]
    pub result: &'a envsim::validation::BetaResult,
}

impl<'a> EvalBetaRecord<'a> {
    pub fn of(flight: &'a str, result: &'a envsim::validation::BetaResult) -> Self {
        Self { flight, result }
    }
}

/// `eval/band`: one skill band of `trainer eval` (step: the band's index, novice first), both
/// flights' figures over its betas.
#[derive(Clone, Debug, Serialize)]
pub struct EvalBandRecord<'a> {
    #[serde(flatten)]
    pub band: &'a crate::protocol::BandFigures,
}

impl<'a> EvalBandRecord<'a> {
    pub fn of(band: &'a crate::protocol::BandFigures) -> Self {
        Self { band }
    }
}

/// `eval/summary`: both flights' figures averaged over betas (step 0).
#[derive(Clone, Debug, Serialize)]
pub struct EvalSummaryRecord<'a> {
    pub assisted: &'a crate::protocol::Figures,
    pub unassisted: &'a crate::protocol::Figures,
}

impl<'a> EvalSummaryRecord<'a> {
    pub fn of(
        assisted: &'a crate::protocol::Figures,
        unassisted: &'a crate::protocol::Figures,
    ) -> Self {
        Self {
            assisted,
            unassisted,
        }
    }
}

/// `train/checkpoint`: one written checkpoint (step: its step), how big it was and how long
/// it took (serialising the state, writing, fsyncing and renaming the files);
/// `trainer sweep --emit slurm` sizes the warning before a job's time limit from these.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CheckpointRecord {
    pub iteration: u64,
    pub bytes: u64,
    pub seconds: f64,
}

/// `train/run`: one per run segment, at its start (step: the learner iteration).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RunRecord {
    /// The segment's file name.
    pub segment: Option<String>,
    pub variant: String,
    pub seed: u64,
    /// The schedule: `synchronous` or `overlapped`.
    pub mode: String,
    /// The checkpoint step this segment resumed from (none for a run's first segment).
    pub resumed_from: Option<u64>,
}

/// `train/epoch`: one collected epoch (step: the epoch).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EpochRecord {
    pub epoch: u64,
    /// The learner iteration when the epoch's transitions entered the replay.
    pub iteration: u64,
    pub transitions: u64,
    /// Transitions in the replay so far, this epoch's included.
    pub total_transitions: u64,
    pub episodes: u64,
    /// Tasks of the epoch's missions; tasks cut off by the time limit never end.
    pub landing_tasks: u64,
    /// Tasks that ended (landing attempts; inspections captured or given up).
    pub landing_attempts: u64,
    pub landing_successes: u64,
    /// Successes over tasks, tasks cut off by the time limit counting as failures (as the
    /// validation protocol counts them).
    #[serde(deserialize_with = "figure")]
    pub landing_success_rate: f64,
    /// Successes over the tasks that ended.
    #[serde(deserialize_with = "figure")]
    pub landing_attempt_success_rate: f64,
    pub inspection_tasks: u64,
    pub inspection_attempts: u64,
    pub inspection_successes: u64,
    #[serde(deserialize_with = "figure")]
    pub inspection_success_rate: f64,
    #[serde(deserialize_with = "figure")]
    pub inspection_attempt_success_rate: f64,
    /// Mean cost per episode: the sum of [`cost_terms`](Self::cost_terms).
    #[serde(deserialize_with = "figure")]
    pub episode_cost: f64,
    /// Mean per episode of each cost term (`cost_<term>` fields, `CostTerms::NAMES`).
    #[serde(flatten)]
    pub cost_terms: Prefixed<Cost>,
    #[serde(deserialize_with = "figure")]
    pub exploration_sigma: f64,
    /// The transitions collected by the process that closed the epoch over its collection
    /// time (an epoch resumed mid-collection counts only what was collected after the resume);
    /// 0 when none was measured.
    #[serde(deserialize_with = "figure")]
    pub collect_transitions_per_s: f64,
    /// The epoch's collection time in the process that closed it.
    #[serde(deserialize_with = "figure")]
    pub collect_seconds: f64,
}

/// `train/update`: means over a window of learner iterations (step: the last iteration).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct UpdateRecord {
    pub iteration: u64,
    pub epoch: u64,
    /// Iterations in the window.
    pub iterations: u64,
    #[serde(deserialize_with = "figure")]
    pub critic_loss: f64,
    /// The window's mean, or the previous window's where the delayed actor did not step.
    #[serde(deserialize_with = "figure")]
    pub actor_loss: f64,
    #[serde(deserialize_with = "figure")]
    pub q1_mean: f64,
    /// 0 when no time was measured.
    #[serde(deserialize_with = "figure")]
    pub iterations_per_s: f64,
    /// The Temporal-Decoder's weighted loss (variants with a decoder only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub decoder_loss: Option<f64>,
    /// Its unweighted loss per target group (`decoder_<target>` fields).
    #[serde(flatten)]
    pub decoder_targets: Prefixed<Decoder>,
}

impl Default for EpochRecord {
    fn default() -> Self {
        Self {
            epoch: 0,
            iteration: 0,
            transitions: 0,
            total_transitions: 0,
            episodes: 0,
            landing_tasks: 0,
            landing_attempts: 0,
            landing_successes: 0,
            landing_success_rate: f64::NAN,
            landing_attempt_success_rate: f64::NAN,
            inspection_tasks: 0,
            inspection_attempts: 0,
            inspection_successes: 0,
            inspection_success_rate: f64::NAN,
            inspection_attempt_success_rate: f64::NAN,
            episode_cost: f64::NAN,
            cost_terms: Prefixed::default(),
            exploration_sigma: f64::NAN,
            collect_transitions_per_s: f64::NAN,
            collect_seconds: f64::NAN,
        }
    }
}

impl Default for UpdateRecord {
    fn default() -> Self {
        Self {
            iteration: 0,
            epoch: 0,
            iterations: 0,
            critic_loss: f64::NAN,
            actor_loss: f64::NAN,
            q1_mean: f64::NAN,
            iterations_per_s: f64::NAN,
            decoder_loss: None,
            decoder_targets: Prefixed::default(),
        }
    }
}

/// A figure: a number, or NaN where it was logged as NaN (`null`).
fn figure<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// The prefix of a family of named fields.
pub trait Prefix {
    const PREFIX: &'static str;
}

/// `cost_<term>`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Cost;

impl Prefix for Cost {
    const PREFIX: &'static str = "cost_";
}

/// `decoder_<target>`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Decoder;

impl Prefix for Decoder {
    const PREFIX: &'static str = "decoder_";
}

/// A record's `<prefix><name>` number fields, by `name`. Flattened into the record: it writes
/// one field per value and reads the record's numeric fields with the prefix that no named
/// field takes (a null reads as NaN; other values are ignored).
#[derive(Clone, Debug, PartialEq)]
pub struct Prefixed<P> {
    pub values: BTreeMap<String, f64>,
    prefix: PhantomData<P>,
}

impl<P> Default for Prefixed<P> {
    fn default() -> Self {
        Self {
            values: BTreeMap::new(),
            prefix: PhantomData,
        }
    }
}

impl<P> FromIterator<(String, f64)> for Prefixed<P> {
    fn from_iter<I: IntoIterator<Item = (String, f64)>>(iter: I) -> Self {
        Self {
            values: iter.into_iter().collect(),
            prefix: PhantomData,
        }
    }
}

impl<P: Prefix> Serialize for Prefixed<P> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(
            self.values
                .iter()
                .map(|(name, v)| (format!("{}{name}", P::PREFIX), v)),
        )
    }
}

impl<'de, P: Prefix> Deserialize<'de> for Prefixed<P> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Fields<P>(PhantomData<P>);
        impl<'de, P: Prefix> Visitor<'de> for Fields<P> {
            type Value = Prefixed<P>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "a record with `{}*` fields", P::PREFIX)
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
                let mut out = Prefixed::default();
                while let Some(key) = map.next_key::<String>()? {
                    let value: serde_json::Value = map.next_value()?;
                    let Some(name) = key.strip_prefix(P::PREFIX) else {
                        continue;
                    };
                    let v = match value {
                        serde_json::Value::Null => f64::NAN,
                        v => match v.as_f64() {
                            Some(x) => x,
                            None => continue,
                        },
                    };
                    out.values.insert(name.to_string(), v);
                }
                Ok(out)
            }
        }
        d.deserialize_map(Fields(PhantomData))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn records_write_flat_fields_and_read_back() {
        let e = EpochRecord {
            epoch: 2,
            landing_success_rate: 0.5,
            episode_cost: 3.0,
            cost_terms: [("red_light".to_string(), 1.0), ("crash".into(), 2.0)]
                .into_iter()
                .collect(),
            collect_transitions_per_s: f64::NAN,
            ..EpochRecord::default()
        };
        let v = serde_json::to_value(&e).unwrap();
        assert_eq!(v["cost_red_light"], 1.0);
        assert_eq!(v["cost_crash"], 2.0);
        assert!(v["collect_transitions_per_s"].is_null(), "NaN is null");
        let back: EpochRecord = serde_json::from_value(v).unwrap();
        assert_eq!(back.cost_terms, e.cost_terms);
        assert_eq!((back.epoch, back.episode_cost), (2, 3.0));
        assert!(back.collect_transitions_per_s.is_nan());

        let u = UpdateRecord {
            iteration: 100,
            critic_loss: 0.25,
            decoder_loss: Some(0.5),
            decoder_targets: [("oct".to_string(), 0.125)].into_iter().collect(),
            ..UpdateRecord::default()
        };
        let v = serde_json::to_value(&u).unwrap();
        assert_eq!(v["decoder_loss"], 0.5);
        assert_eq!(v["decoder_oct"], 0.125);
        let back: UpdateRecord = serde_json::from_value(v).unwrap();
        assert_eq!(back.decoder_loss, Some(0.5));
        assert_eq!(
            back.decoder_targets, u.decoder_targets,
            "decoder_loss is no target"
        );
        let plain = serde_json::to_value(UpdateRecord::default()).unwrap();
        assert!(plain.get("decoder_loss").is_none(), "no decoder, no field");
    }

    #[test]
    fn older_and_newer_segments_read() {
        // Written before `collect_seconds` existed, with a field of a later version.
        let v = json!({"epoch": 1, "landing_success_rate": 0.25, "episode_cost": null,
            "cost_crash": 1.5, "cost_note": "text", "some_future_field": [1], "step": 1});
        let e: EpochRecord = serde_json::from_value(v).unwrap();
        assert_eq!((e.epoch, e.landing_success_rate), (1, 0.25));
        assert!(e.episode_cost.is_nan() && e.collect_seconds.is_nan());
        assert_eq!(e.transitions, 0);
        assert_eq!(e.cost_terms.values.len(), 1, "{:?}", e.cost_terms);
        let r: RunRecord = serde_json::from_value(json!({"variant": "td3", "step": 0})).unwrap();
        assert_eq!((r.variant.as_str(), r.resumed_from), ("td3", None));
    }
}
