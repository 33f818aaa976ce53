//! A run's curves: its MCAP segments (`logs/seg-NNNN.mcap`) read and merged into
//! [`crate::metrics`]' records by step, for `trainer report` (one run) and `trainer compare`
//! (several).
//!
//! Segments are read in name order and merged per topic by step: when the same (topic, step)
//! appears in several segments the later segment wins (a resumed run repeats the steps between
//! its checkpoint and the crash), and each series is ordered by step. A segment cut short by a
//! crash yields the messages before the cut (everything up to the logger's last flush); one that
//! yields nothing is skipped; both are warned about. Messages are read as records (older
//! segments' missing figures read as absent); unknown topics and fields are ignored. Merging
//! ([`merge`]) is pure; [`read`] reads the files. Several runs' series meet on one step grid
//! ([`grid`], [`interpolate`]) for their mean and band ([`mean_band`]).

use crate::mcaplog::read_segment;
use crate::metrics::{
    CHECKPOINT_TOPIC, CheckpointRecord, EPOCH_TOPIC, EVAL_TOPIC, EpochRecord, EvalRecord,
    RUN_TOPIC, RunRecord, UPDATE_TOPIC, UpdateRecord,
};
use crate::train::run_dir::RunDir;
use serde::de::DeserializeOwned;
use serde_json::Value;
use std::collections::BTreeMap;

/// The merged curves of a run.
#[derive(Debug, Default)]
pub struct Curves {
    /// Segments merged.
    pub segments: usize,
    /// `train/epoch` by epoch.
    pub epochs: BTreeMap<u64, EpochRecord>,
    /// `train/update` by learner iteration.
    pub updates: BTreeMap<u64, UpdateRecord>,
    /// `train/run`, in segment order.
    pub runs: Vec<RunRecord>,
    /// `eval/protocol` (evaluation during training) by epoch.
    pub evals: BTreeMap<u64, EvalRecord>,
    /// `train/checkpoint` by checkpoint step.
    pub checkpoints: BTreeMap<u64, CheckpointRecord>,
}

/// A message's step and record, if it is an object with an integer `step` that reads as `T`.
fn record<T: DeserializeOwned>(value: Value) -> Option<(u64, T)> {
    let step = value.get("step")?.as_u64()?;
    Some((step, serde_json::from_value(value).ok()?))
}

/// Merges segments (in order; the later wins for a repeated topic and step). Messages that are
/// not records of their topic with an integer `step`, and unknown topics, are ignored.
pub fn merge(segments: Vec<Vec<(String, Value)>>) -> Curves {
    let mut c = Curves {
        segments: segments.len(),
        ..Curves::default()
    };
    for (topic, value) in segments.into_iter().flatten() {
        match topic.as_str() {
            EPOCH_TOPIC => c.epochs.extend(record(value)),
            UPDATE_TOPIC => c.updates.extend(record(value)),
            RUN_TOPIC => c.runs.extend(record(value).map(|(_, r)| r)),
            EVAL_TOPIC => c.evals.extend(record(value)),
            CHECKPOINT_TOPIC => c.checkpoints.extend(record(value)),
            _ => {}
        }
    }
    c
}

/// `(step, figure)` for the records whose `figure` is finite, by step.
pub fn series<R>(records: &BTreeMap<u64, R>, figure: impl Fn(&R) -> f64) -> Vec<(f64, f64)> {
    records
        .iter()
        .map(|(&s, r)| (s as f64, figure(r)))
        .filter(|p| p.1.is_finite())
        .collect()
}

/// A rate series: the training loop logs 0 where it measured nothing.
pub fn rates<R>(records: &BTreeMap<u64, R>, figure: impl Fn(&R) -> f64) -> Vec<(f64, f64)> {
    let mut v = series(records, figure);
    v.retain(|p| p.1 > 0.0);
    v
}

/// Reads and merges the MCAP segments of `run`, with a warning for each segment cut short or
/// skipped (also logged). Bad input when the run has no segment.
pub fn read(run: &RunDir) -> anyhow::Result<(Curves, Vec<String>)> {
    let mut segments = Vec::new();
    let mut warnings = Vec::new();
    for path in run.segments()? {
        let name = path.display();
        let warning = match read_segment(&path) {
            Err(e) => Some(format!("{name}: skipped: {e:#}")),
            Ok(seg) => {
                let n = seg.messages.len();
                let warning = match &seg.error {
                    Some(e) if n == 0 => Some(format!("{name}: skipped, nothing readable: {e}")),
                    Some(e) => Some(format!("{name}: read {n} messages, then: {e}")),
                    None => None,
                };
                if n > 0 || seg.error.is_none() {
                    segments.push(seg.messages);
                }
                warning
            }
        };
        if let Some(w) = warning {
            tracing::warn!("{w}");
            warnings.push(w);
        }
    }
    Ok((merge(segments), warnings))
}

/// Series of several runs on one step grid: every step any of them has, or `max_points` even
/// steps over their span when there are more.
pub fn grid(series: &[Vec<(f64, f64)>], max_points: usize) -> Vec<f64> {
    let mut xs: Vec<f64> = series.iter().flatten().map(|p| p.0).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    if xs.len() <= max_points {
        return xs;
    }
    let (lo, hi) = (xs[0], xs[xs.len() - 1]);
    let k = max_points.max(2) - 1;
    (0..=k)
        .map(|i| lo + (hi - lo) * i as f64 / k as f64)
        .collect()
}

/// `s` (by x) at `x` by linear interpolation; `None` outside its span.
pub fn interpolate(s: &[(f64, f64)], x: f64) -> Option<f64> {
    let (first, last) = (s.first()?, s.last()?);
    if x < first.0 || x > last.0 {
        return None;
    }
    let i = s.partition_point(|p| p.0 < x);
    let b = s[i];
    if b.0 == x || i == 0 {
        return Some(b.1);
    }
    let a = s[i - 1];
    Some(a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0))
}

/// A band's `(x, low, high)` points.
pub type BandPoints = Vec<(f64, f64, f64)>;

/// The mean over `series` at each grid step that every series covers, and the band of plus
/// and minus one sample standard deviation there (when there are at least two series): a
/// line that is the mean of n series is that at every step, never the mean of the few that
/// ran longest.
pub fn mean_band(series: &[Vec<(f64, f64)>]) -> (Vec<(f64, f64)>, BandPoints) {
    let (mut mean, mut band) = (Vec::new(), Vec::new());
    for x in grid(series, 200) {
        let at: Vec<f64> = series.iter().filter_map(|s| interpolate(s, x)).collect();
        if at.len() < series.len() {
            continue;
        }
        if let Some((m, sd)) = crate::stats::mean_sd(&at) {
            mean.push((x, m));
            if let Some(sd) = sd {
                band.push((x, m - sd, m + sd));
            }
        }
    }
    (mean, band)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_meet_on_one_grid() {
        let a = vec![(0.0, 0.0), (10.0, 1.0)];
        let b = vec![(0.0, 1.0), (5.0, 1.0), (20.0, 4.0)];
        assert_eq!(grid(&[a.clone(), b.clone()], 200), [0.0, 5.0, 10.0, 20.0]);
        assert_eq!(
            grid(&[a.clone(), b.clone()], 3),
            [0.0, 10.0, 20.0],
            "even steps"
        );
        assert_eq!(interpolate(&a, 5.0), Some(0.5));
        assert_eq!(interpolate(&b, 20.0), Some(4.0));
        assert_eq!(interpolate(&a, 11.0), None);
        let (mean, band) = mean_band(&[a.clone(), b.clone()]);
        // Step 20 is covered by one run only: neither mean nor band there.
        assert_eq!(mean, [(0.0, 0.5), (5.0, 0.75), (10.0, 1.5)]);
        assert_eq!(band.len(), 3);
        // One series: its own points, no band.
        assert_eq!(mean_band(std::slice::from_ref(&b)), (b.clone(), Vec::new()));
        // Series that do not overlap have no mean.
        let late = vec![(30.0, 1.0), (40.0, 2.0)];
        assert_eq!(mean_band(&[a, late]), (Vec::new(), Vec::new()));
        let sd0 = 0.5f64.sqrt();
        assert!((band[0].1 - (0.5 - sd0)).abs() < 1e-12 && (band[0].2 - (0.5 + sd0)).abs() < 1e-12);
    }
}
