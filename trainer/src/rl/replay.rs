//! Sequence replay: one fixed-capacity ring per env stream, sampled as windows of `n` lags.
//!
//! # What is stored
//! One flat f32 record per env and step (no envsim types): the step's `s_T` lag record
//! (`d_lag`, the *previous* latent, user action and assistant action, as they are known when the
//! step starts), `s_A`, `s_C`, the action taken, its cost, the decoder targets `y`, plus one flag
//! byte (episode start, done). Windows of `n` lags are assembled at sampling time, so nothing is
//! stored `n` times. With the default dims a transition takes
//! `(36 + 29 + 63 + 7 + 1 + 9) * 4 + 1 = 581` bytes ([`ReplayConfig::bytes_per_transition`]);
//! the default 24 streams x 50 000 steps hold 1.2 M transitions in ~0.7 GB.
//!
//! # Windows, padding and mask
//! The state at step `t` is the window of lag records `t-n+1 ..= t` (oldest first). A window never
//! reaches before the start of `t`'s episode, nor before the oldest record still retained after
//! wraparound: the missing lags are zero records at the **front** of the window with mask 0
//! (real lags have mask 1). The encoder holds its state at zero while the mask is 0, so a padded
//! window encodes exactly like the shorter one.
//!
//! # Transitions
//! The next state of step `t` is step `t+1` of the same stream. A step is sampleable when it is
//! terminal (`done`: the next state is then unused; it is returned as zeros) or when step `t+1`
//! exists and does not start a new episode. A time-limit truncation without `done` has no stored
//! successor and is never sampled.

use std::fmt;

use burn::prelude::*;
use burn::tensor::TensorData;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

const FLAG_EPISODE_START: u8 = 1;
const FLAG_DONE: u8 = 2;

/// Replay layout and capacity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayConfig {
    /// Env streams (one ring each), e.g. the 24 concurrent UAVs.
    pub num_streams: usize,
    /// Steps kept per stream before the oldest are overwritten.
    pub capacity_per_stream: usize,
    /// Lags per window (`n`).
    pub seq_len: usize,
    /// Features per `s_T` lag record.
    pub d_lag: usize,
    /// `s_A` features.
    pub d_actor: usize,
    /// `s_C` features.
    pub d_critic: usize,
    /// Action features.
    pub d_action: usize,
    /// Decoder target features.
    pub d_target: usize,
    /// Seed of the sampling RNG.
    pub seed: u64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            num_streams: 24,
            capacity_per_stream: 50_000,
            seq_len: 50,
            d_lag: 36,
            d_actor: 29,
            d_critic: 63,
            d_action: 7,
            d_target: 9,
            seed: 0,
        }
    }
}

impl ReplayConfig {
    fn record_len(&self) -> usize {
        self.d_lag + self.d_actor + self.d_critic + self.d_action + 1 + self.d_target
    }

    /// Bytes of storage per transition (f32 record plus one flag byte).
    pub fn bytes_per_transition(&self) -> usize {
        self.record_len() * 4 + 1
    }
}

/// One step of one env stream, as pushed.
#[derive(Debug, Clone, Copy)]
pub struct Transition<'a> {
    /// This step starts a new episode (its window has no earlier lags).
    pub episode_start: bool,
    /// The `s_T` lag record known when this step starts, `[d_lag]`.
    pub lag: &'a [f32],
    /// `[d_actor]`
    pub s_a: &'a [f32],
    /// `[d_critic]`
    pub s_c: &'a [f32],
    /// The action taken, `[d_action]`.
    pub action: &'a [f32],
    /// The step's cost (lower is better).
    pub cost: f32,
    /// The episode ended in a terminal state after this step.
    pub done: bool,
    /// Decoder targets `y` for this step, `[d_target]`.
    pub y: &'a [f32],
}

/// Replay errors (all are caller mistakes).
#[derive(Debug, Clone, PartialEq)]
pub enum ReplayError {
    StreamOutOfRange {
        stream: usize,
        num_streams: usize,
    },
    BadLength {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    NothingToSample,
    Decode(String),
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::StreamOutOfRange {
                stream,
                num_streams,
            } => {
                write!(f, "stream {stream} out of range (0..{num_streams})")
            }
            Self::BadLength {
                field,
                expected,
                got,
            } => {
                write!(f, "{field}: expected {expected} values, got {got}")
            }
            Self::NothingToSample => f.write_str("replay holds no sampleable transition"),
            Self::Decode(e) => write!(f, "replay checkpoint: {e}"),
        }
    }
}

impl std::error::Error for ReplayError {}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Stream {
    /// `capacity * record_len` values, ring-ordered.
    data: Vec<f32>,
    flags: Vec<u8>,
    /// Next physical slot to write.
    head: usize,
    /// Records held (<= capacity).
    len: usize,
}

/// A sampled mini-batch on the host, row-major, ready to become tensors.
#[derive(Debug, Clone, PartialEq)]
pub struct HostBatch {
    pub batch: usize,
    pub seq_len: usize,
    /// `[batch, n, d_lag]`
    pub s_t: Vec<f32>,
    /// `[batch, n]`
    pub mask: Vec<f32>,
    /// `[batch, d_actor]`
    pub s_a: Vec<f32>,
    /// `[batch, d_critic]`
    pub s_c: Vec<f32>,
    /// `[batch, d_action]`
    pub action: Vec<f32>,
    /// `[batch, 1]`
    pub cost: Vec<f32>,
    /// `[batch, n, d_lag]`
    pub next_s_t: Vec<f32>,
    /// `[batch, n]`
    pub next_mask: Vec<f32>,
    /// `[batch, d_actor]`
    pub next_s_a: Vec<f32>,
    /// `[batch, d_critic]`
    pub next_s_c: Vec<f32>,
    /// `[batch, 1]`, 1.0 when terminal
    pub done: Vec<f32>,
    /// `[batch, d_target]`
    pub y: Vec<f32>,
    /// `[batch, d_action]`: the actor step's prior actions, when the caller sets them (the
    /// replay leaves `None`).
    pub prior: Option<Vec<f32>>,
    /// Which (stream, logical index) each row came from, oldest retained step = 0.
    pub origin: Vec<(usize, usize)>,
}

/// A mini-batch as tensors on the learner's device (shapes as in [`HostBatch`]).
#[derive(Debug, Clone)]
pub struct Batch {
    pub s_t: Tensor<3>,
    pub mask: Tensor<2>,
    pub s_a: Tensor<2>,
    pub s_c: Tensor<2>,
    pub action: Tensor<2>,
    pub cost: Tensor<2>,
    pub next_s_t: Tensor<3>,
    pub next_mask: Tensor<2>,
    pub next_s_a: Tensor<2>,
    pub next_s_c: Tensor<2>,
    pub done: Tensor<2>,
    pub y: Tensor<2>,
    pub prior: Option<Tensor<2>>,
}

impl HostBatch {
    /// A random batch with the replay's dims (benchmarks and tests): values uniform in [-1, 1],
    /// 0/1 values for the last two targets, some windows front-padded, ~5% terminal.
    pub fn synthetic(cfg: &ReplayConfig, batch: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = cfg.seq_len;
        let mut vals =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.random_range(-1.0..=1.0)).collect() };
        let (s_t, next_s_t) = (vals(batch * n * cfg.d_lag), vals(batch * n * cfg.d_lag));
        let (s_a, s_c, action) = (
            vals(batch * cfg.d_actor),
            vals(batch * cfg.d_critic),
            vals(batch * cfg.d_action),
        );
        let (next_s_a, next_s_c, cost) = (
            vals(batch * cfg.d_actor),
            vals(batch * cfg.d_critic),
            vals(batch),
        );
        let mut y = vals(batch * cfg.d_target);
        let mut mask = vec![1.0; batch * n];
        let mut done = vec![0.0; batch];
        for row in 0..batch {
            if cfg.d_target >= 2 {
                for k in cfg.d_target - 2..cfg.d_target {
                    let v = &mut y[row * cfg.d_target + k];
                    *v = if *v > 0.0 { 1.0 } else { 0.0 };
                }
            }
            let pad = if rng.random_bool(0.25) {
                rng.random_range(0..n)
            } else {
                0
            };
            mask[row * n..row * n + pad].fill(0.0);
            done[row] = if rng.random_bool(0.05) { 1.0 } else { 0.0 };
        }
        let mut s_t = s_t;
        for (i, m) in mask.iter().enumerate() {
            if *m == 0.0 {
                s_t[i * cfg.d_lag..(i + 1) * cfg.d_lag].fill(0.0);
            }
        }
        Self {
            batch,
            seq_len: n,
            s_t,
            next_mask: mask.clone(),
            mask,
            s_a,
            s_c,
            action,
            cost,
            next_s_t,
            next_s_a,
            next_s_c,
            done,
            y,
            prior: None,
            origin: Vec::new(),
        }
    }

    /// Uploads the batch. `dims` gives the feature sizes (the replay's config).
    pub fn to_device(&self, cfg: &ReplayConfig, device: &Device) -> Batch {
        let (b, n) = (self.batch, self.seq_len);
        let t2 = |v: &Vec<f32>, d: usize| {
            Tensor::<2>::from_data(TensorData::new(v.clone(), [b, d]), device)
        };
        let t3 = |v: &Vec<f32>| {
            Tensor::<3>::from_data(TensorData::new(v.clone(), [b, n, cfg.d_lag]), device)
        };
        Batch {
            s_t: t3(&self.s_t),
            mask: t2(&self.mask, n),
            s_a: t2(&self.s_a, cfg.d_actor),
            s_c: t2(&self.s_c, cfg.d_critic),
            action: t2(&self.action, cfg.d_action),
            cost: t2(&self.cost, 1),
            next_s_t: t3(&self.next_s_t),
            next_mask: t2(&self.next_mask, n),
            next_s_a: t2(&self.next_s_a, cfg.d_actor),
            next_s_c: t2(&self.next_s_c, cfg.d_critic),
            done: t2(&self.done, 1),
            y: t2(&self.y, cfg.d_target),
            prior: self.prior.as_ref().map(|p| t2(p, cfg.d_action)),
        }
    }
}

/// The sequence replay buffer (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceReplay {
    config: ReplayConfig,
    streams: Vec<Stream>,
    rng: ChaCha8Rng,
}

impl SequenceReplay {
    pub fn new(config: ReplayConfig) -> Self {
        assert!(config.num_streams > 0 && config.capacity_per_stream > 1 && config.seq_len > 0);
        let rec = config.record_len();
        let stream = Stream {
            data: vec![0.0; config.capacity_per_stream * rec],
            flags: vec![0; config.capacity_per_stream],
            head: 0,
            len: 0,
        };
        Self {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            streams: vec![stream; config.num_streams],
            config,
        }
    }

    pub fn config(&self) -> &ReplayConfig {
        &self.config
    }

    /// Restarts the sampling RNG from `seed` (e.g. for a side copy that draws a fixed batch).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Records held over all streams.
    pub fn len(&self) -> usize {
        self.streams.iter().map(|s| s.len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Records held by one stream.
    pub fn stream_len(&self, stream: usize) -> usize {
        self.streams[stream].len
    }

    /// Appends one step to `stream`, overwriting its oldest step when full.
    pub fn push(&mut self, stream: usize, t: &Transition<'_>) -> Result<(), ReplayError> {
        let c = &self.config;
        if stream >= c.num_streams {
            return Err(ReplayError::StreamOutOfRange {
                stream,
                num_streams: c.num_streams,
            });
        }
        for (field, expected, got) in [
            ("lag", c.d_lag, t.lag.len()),
            ("s_a", c.d_actor, t.s_a.len()),
            ("s_c", c.d_critic, t.s_c.len()),
            ("action", c.d_action, t.action.len()),
            ("y", c.d_target, t.y.len()),
        ] {
            if expected != got {
                return Err(ReplayError::BadLength {
                    field,
                    expected,
                    got,
                });
            }
        }
        let rec = c.record_len();
        let cap = c.capacity_per_stream;
        let s = &mut self.streams[stream];
        let slot = &mut s.data[s.head * rec..(s.head + 1) * rec];
        let mut o = 0;
        for part in [t.lag, t.s_a, t.s_c, t.action, &[t.cost], t.y] {
            slot[o..o + part.len()].copy_from_slice(part);
            o += part.len();
        }
        s.flags[s.head] =
            u8::from(t.episode_start) * FLAG_EPISODE_START + u8::from(t.done) * FLAG_DONE;
        s.head = (s.head + 1) % cap;
        s.len = (s.len + 1).min(cap);
        Ok(())
    }

    fn physical(&self, stream: usize, logical: usize) -> usize {
        let s = &self.streams[stream];
        let cap = self.config.capacity_per_stream;
        (s.head + cap - s.len + logical) % cap
    }

    fn flags(&self, stream: usize, logical: usize) -> u8 {
        self.streams[stream].flags[self.physical(stream, logical)]
    }

    fn record(&self, stream: usize, logical: usize) -> &[f32] {
        let rec = self.config.record_len();
        let p = self.physical(stream, logical);
        &self.streams[stream].data[p * rec..(p + 1) * rec]
    }

    /// Whether step `logical` of `stream` can be sampled (see the module docs).
    pub fn is_sampleable(&self, stream: usize, logical: usize) -> bool {
        let len = self.streams[stream].len;
        if logical >= len {
            return false;
        }
        self.flags(stream, logical) & FLAG_DONE != 0
            || (logical + 1 < len && self.flags(stream, logical + 1) & FLAG_EPISODE_START == 0)
    }

    /// First logical index of the window ending at `end`: at most `n - 1` lags back, never before
    /// the episode's start nor before the oldest retained step.
    pub fn window_start(&self, stream: usize, end: usize) -> usize {
        let mut start = end;
        while start > 0
            && end - start + 1 < self.config.seq_len
            && self.flags(stream, start) & FLAG_EPISODE_START == 0
        {
            start -= 1;
        }
        start
    }

    /// Writes the window ending at `end` into `out: [n, d_lag]` and `mask: [n]` (front padding).
    fn write_window(&self, stream: usize, end: usize, out: &mut [f32], mask: &mut [f32]) {
        let (n, d) = (self.config.seq_len, self.config.d_lag);
        let start = self.window_start(stream, end);
        let pad = n - (end - start + 1);
        out[..pad * d].fill(0.0);
        mask[..pad].fill(0.0);
        for (k, logical) in (start..=end).enumerate() {
            let row = pad + k;
            out[row * d..(row + 1) * d].copy_from_slice(&self.record(stream, logical)[..d]);
            mask[row] = 1.0;
        }
    }

    /// Samples `batch` sampleable steps uniformly over all held steps (seeded; rejection of the
    /// few unsampleable ones).
    pub fn sample(&mut self, batch: usize) -> Result<HostBatch, ReplayError> {
        let total = self.len();
        if total == 0 {
            return Err(ReplayError::NothingToSample);
        }
        let mut origin = Vec::with_capacity(batch);
        let mut tries = 0usize;
        while origin.len() < batch {
            tries += 1;
            if tries > 1000 * batch.max(1) + 10_000 {
                return Err(ReplayError::NothingToSample);
            }
            let mut k = self.rng.random_range(0..total);
            let mut stream = 0;
            while k >= self.streams[stream].len {
                k -= self.streams[stream].len;
                stream += 1;
            }
            if self.is_sampleable(stream, k) {
                origin.push((stream, k));
            }
        }
        Ok(self.gather(&origin))
    }

    /// Assembles the rows for explicit (stream, logical step) pairs, each sampleable.
    pub fn gather(&self, origin: &[(usize, usize)]) -> HostBatch {
        let c = &self.config;
        let (b, n) = (origin.len(), c.seq_len);
        let mut hb = HostBatch {
            batch: b,
            seq_len: n,
            s_t: vec![0.0; b * n * c.d_lag],
            mask: vec![0.0; b * n],
            s_a: Vec::with_capacity(b * c.d_actor),
            s_c: Vec::with_capacity(b * c.d_critic),
            action: Vec::with_capacity(b * c.d_action),
            cost: Vec::with_capacity(b),
            next_s_t: vec![0.0; b * n * c.d_lag],
            next_mask: vec![0.0; b * n],
            next_s_a: Vec::with_capacity(b * c.d_actor),
            next_s_c: Vec::with_capacity(b * c.d_critic),
            done: Vec::with_capacity(b),
            y: Vec::with_capacity(b * c.d_target),
            prior: None,
            origin: origin.to_vec(),
        };
        let (o_a, o_c) = (c.d_lag, c.d_lag + c.d_actor);
        let o_act = o_c + c.d_critic;
        let o_cost = o_act + c.d_action;
        let o_y = o_cost + 1;
        let win = n * c.d_lag;
        for (row, &(stream, t)) in origin.iter().enumerate() {
            debug_assert!(self.is_sampleable(stream, t));
            let r = self.record(stream, t);
            self.write_window(
                stream,
                t,
                &mut hb.s_t[row * win..(row + 1) * win],
                &mut hb.mask[row * n..(row + 1) * n],
            );
            hb.s_a.extend_from_slice(&r[o_a..o_c]);
            hb.s_c.extend_from_slice(&r[o_c..o_act]);
            hb.action.extend_from_slice(&r[o_act..o_cost]);
            hb.cost.push(r[o_cost]);
            hb.y.extend_from_slice(&r[o_y..o_y + c.d_target]);
            let done = self.flags(stream, t) & FLAG_DONE != 0;
            hb.done.push(f32::from(u8::from(done)));
            if done {
                // The next state is unused (masked by `done`): zeros, mask 0.
                hb.next_s_a.extend(std::iter::repeat_n(0.0, c.d_actor));
                hb.next_s_c.extend(std::iter::repeat_n(0.0, c.d_critic));
            } else {
                let rn = self.record(stream, t + 1);
                self.write_window(
                    stream,
                    t + 1,
                    &mut hb.next_s_t[row * win..(row + 1) * win],
                    &mut hb.next_mask[row * n..(row + 1) * n],
                );
                hb.next_s_a.extend_from_slice(&rn[o_a..o_c]);
                hb.next_s_c.extend_from_slice(&rn[o_c..o_act]);
            }
        }
        hb
    }

    /// Serialises the whole buffer (records, ring positions and sampling RNG) for a checkpoint.
    pub fn to_bytes(&self) -> Vec<u8> {
        bincode::serde::encode_to_vec(self, bincode::config::standard())
            .expect("replay serialisation into memory cannot fail")
    }

    /// Restores a buffer written by [`to_bytes`](Self::to_bytes); sampling continues identically.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ReplayError> {
        let (buf, _): (Self, usize) =
            bincode::serde::decode_from_slice(bytes, bincode::config::standard())
                .map_err(|e| ReplayError::Decode(e.to_string()))?;
        Ok(buf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(cap: usize, n: usize, streams: usize) -> SequenceReplay {
        SequenceReplay::new(ReplayConfig {
            num_streams: streams,
            capacity_per_stream: cap,
            seq_len: n,
            d_lag: 2,
            d_actor: 1,
            d_critic: 1,
            d_action: 1,
            d_target: 1,
            seed: 7,
        })
    }

    /// Pushes step `id` with every value derived from `id`, so rows can be traced back.
    fn push_id(buf: &mut SequenceReplay, stream: usize, id: f32, start: bool, done: bool) {
        buf.push(
            stream,
            &Transition {
                episode_start: start,
                lag: &[id, -id],
                s_a: &[id + 0.25],
                s_c: &[id + 0.5],
                action: &[id + 0.75],
                cost: id * 10.0,
                done,
                y: &[id * 100.0],
            },
        )
        .unwrap();
    }

    /// Episode lengths `eps` pushed into one stream, ids 1, 2, ... in order.
    fn fill(buf: &mut SequenceReplay, stream: usize, eps: &[usize], first_id: f32) -> f32 {
        let mut id = first_id;
        for &len in eps {
            for k in 0..len {
                push_id(buf, stream, id, k == 0, k + 1 == len);
                id += 1.0;
            }
        }
        id
    }

    #[test]
    fn windows_never_cross_episode_starts() {
        let mut buf = small(64, 5, 2);
        // Episode boundaries at ids 1, 4, 6, 13 (stream 0) and 100, 102 (stream 1).
        fill(&mut buf, 0, &[3, 2, 7, 4], 1.0);
        fill(&mut buf, 1, &[2, 9], 100.0);
        let starts0: Vec<f32> = vec![1.0, 4.0, 6.0, 13.0];
        let starts1: Vec<f32> = vec![100.0, 102.0];
        let hb = buf.sample(256).unwrap();
        for row in 0..hb.batch {
            let (stream, _) = hb.origin[row];
            let starts = if stream == 0 { &starts0 } else { &starts1 };
            let id = hb.s_a[row] - 0.25;
            let ep_start = starts
                .iter()
                .copied()
                .filter(|&s| s <= id)
                .fold(f32::MIN, f32::max);
            for (win, mask, end) in [
                (&hb.s_t, &hb.mask, id),
                (&hb.next_s_t, &hb.next_mask, id + 1.0),
            ] {
                if hb.done[row] == 1.0 && end == id + 1.0 {
                    assert!(
                        hb.next_mask[row * 5..(row + 1) * 5]
                            .iter()
                            .all(|&m| m == 0.0)
                    );
                    continue;
                }
                let ids: Vec<f32> = (0..5).map(|k| win[(row * 5 + k) * 2]).collect();
                let m: Vec<f32> = mask[row * 5..(row + 1) * 5].to_vec();
                let expected_len = ((end - ep_start) as usize + 1).min(5);
                let pad = 5 - expected_len;
                for k in 0..5 {
                    if k < pad {
                        assert_eq!((ids[k], m[k]), (0.0, 0.0), "row {row} id {id}: padding");
                    } else {
                        let lag_id = end - (4 - k) as f32;
                        assert!(lag_id >= ep_start, "window crossed an episode start");
                        assert_eq!((ids[k], m[k]), (lag_id, 1.0), "row {row} id {id}");
                    }
                }
            }
            assert_eq!(hb.cost[row], id * 10.0);
            assert_eq!(hb.y[row], id * 100.0);
            assert_eq!(hb.action[row], id + 0.75);
            if hb.done[row] == 0.0 {
                assert_eq!(hb.next_s_a[row], id + 1.25);
            }
        }
        // Every episode here ends `done`: both terminal and non-terminal rows were drawn.
        assert!(hb.done.contains(&1.0) && hb.done.contains(&0.0));
    }

    #[test]
    fn truncated_and_latest_steps_are_not_sampled() {
        let mut buf = small(16, 3, 1);
        push_id(&mut buf, 0, 1.0, true, false);
        push_id(&mut buf, 0, 2.0, false, false); // truncated: the next step starts an episode
        push_id(&mut buf, 0, 3.0, true, false);
        push_id(&mut buf, 0, 4.0, false, false); // latest: no successor yet
        assert!(buf.is_sampleable(0, 0));
        assert!(!buf.is_sampleable(0, 1));
        assert!(buf.is_sampleable(0, 2));
        assert!(!buf.is_sampleable(0, 3));
        let hb = buf.sample(64).unwrap();
        assert!(hb.origin.iter().all(|&(_, t)| t == 0 || t == 2));
    }

    #[test]
    fn wraparound_keeps_the_newest_and_stops_windows_at_the_oldest() {
        let mut buf = small(8, 4, 1);
        // One long episode of 20 steps into a ring of 8: ids 13..=20 remain.
        fill(&mut buf, 0, &[20], 1.0);
        assert_eq!(buf.stream_len(0), 8);
        assert_eq!(buf.record(0, 0)[0], 13.0);
        assert_eq!(buf.record(0, 7)[0], 20.0);
        // The oldest retained step has no earlier lags: it is padded like an episode start.
        assert_eq!(buf.window_start(0, 0), 0);
        assert_eq!(buf.window_start(0, 1), 0);
        assert_eq!(buf.window_start(0, 5), 2);
        let hb = buf.gather(&[(0, 1)]);
        assert_eq!(hb.mask, vec![0.0, 0.0, 1.0, 1.0]);
        assert_eq!(hb.s_t, vec![0.0, 0.0, 0.0, 0.0, 13.0, -13.0, 14.0, -14.0]);
        assert_eq!(hb.next_s_t[6], 15.0);
        // Step 20 ends the episode (`done`), so it is the one sampleable step without a successor.
        assert!(buf.is_sampleable(0, 7));
    }

    #[test]
    fn sampling_is_seeded() {
        let build = || {
            let mut buf = small(32, 4, 3);
            for s in 0..3 {
                fill(&mut buf, s, &[5, 7, 9], 1.0 + 100.0 * s as f32);
            }
            buf
        };
        let (mut a, mut b) = (build(), build());
        for _ in 0..3 {
            assert_eq!(a.sample(16).unwrap(), b.sample(16).unwrap());
        }
        let mut c = build();
        c.rng = ChaCha8Rng::seed_from_u64(8);
        assert_ne!(
            build().sample(16).unwrap().origin,
            c.sample(16).unwrap().origin
        );
    }

    #[test]
    fn round_trip_serialisation_continues_identically() {
        let mut buf = small(16, 4, 2);
        fill(&mut buf, 0, &[10, 12], 1.0);
        fill(&mut buf, 1, &[6], 50.0);
        buf.sample(8).unwrap();
        let bytes = buf.to_bytes();
        let mut restored = SequenceReplay::from_bytes(&bytes).unwrap();
        assert_eq!(restored, buf);
        assert_eq!(restored.sample(32).unwrap(), buf.sample(32).unwrap());
        assert!(SequenceReplay::from_bytes(&bytes[..bytes.len() / 2]).is_err());
    }

    #[test]
    fn rejects_bad_input() {
        let mut buf = small(4, 2, 1);
        assert_eq!(buf.sample(1), Err(ReplayError::NothingToSample));
        let t = Transition {
            episode_start: true,
            lag: &[1.0],
            s_a: &[0.0],
            s_c: &[0.0],
            action: &[0.0],
            cost: 0.0,
            done: false,
            y: &[0.0],
        };
        assert!(matches!(
            buf.push(0, &t),
            Err(ReplayError::BadLength { field: "lag", .. })
        ));
        assert!(matches!(
            buf.push(3, &t),
            Err(ReplayError::StreamOutOfRange { .. })
        ));
        assert_eq!(ReplayConfig::default().bytes_per_transition(), 581);
    }
}
