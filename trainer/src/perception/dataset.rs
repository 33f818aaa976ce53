//! The CM-SVAE dataset: generation with the renderer, the on-disk format and the streaming
//! loader.
//!
//! **Generation** (paper, appendix A): `scenes` random scenes of `N_p` platforms
//! (`[env.scene]`), `poses_per_scene` random poses each, every pose rendered in both modes: the
//! left and right cameras in low and high fidelity (the inputs `x_bar`, `x`) and the combined view
//! in low fidelity, area-downsampled to the targets `y_bar` (grey, depth, safe-to-land
//! segmentation, 96 x 64 by default). High-fidelity images are stored clean; the loader applies
//! the sensor-noise function `G_n` on the fly. Scene `s` is drawn from a ChaCha8 stream selected
//! by `(seed, s)`, so the dataset is a pure function of the config.
//!
//! **Format**: a directory with `manifest.json` and shard files `shard-NNNN.bin` of
//! fixed-size little-endian records, one per pose:
//!
//! | bytes | content |
//! |---|---|
//! | 24 | scene u32, pose u32, position 3 x f32, yaw f32 |
//! | 2 HW | low-fidelity grey, left then right, u8 (grey x 255) |
//! | 2 HW | high-fidelity grey, left then right, u8 |
//! | 4 HW | depth, left then right, u16 millimetres (identical in both modes, stored once) |
//! | T | target grey u8 |
//! | 2 T | target depth u16 millimetres |
//! | T | target segmentation u8 (safe-to-land fraction x 255) |
//!
//! `H x W` is the camera size, `T` the target's pixel count. About 226 KB per pose at the
//! paper's sizes. The manifest holds the sizes, the config that made the data and a CRC-32 per
//! shard.
//!
//! **Loading**: [`Loader`] streams mini-batches in a seeded order (a fresh permutation of all
//! records per epoch), reading only the records a batch needs, on a background thread that
//! decodes them and applies `G_n` to the high-fidelity inputs with rayon workers while the
//! learner trains on the previous batch. Batch `k` is a pure function of `(train seed, k)`, so
//! a resumed run sees the same batches as an uninterrupted one.

use super::config::{DatasetConfig, Dims, PerceptionConfig};
use super::error::{PerceptionError, Result};
use envsim::camera::CameraRig;
use envsim::math::{UavPose, Vec2, Vec3, wrap_angle};
use envsim::scene::{Platform, Scene, SceneConfig};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use renderer::{EnvView, Fidelity, ImageBatch, Renderer, RendererConfig, SensorNoiseConfig};
use serde::{Deserialize, Serialize};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Format version written to the manifest.
pub const FORMAT_VERSION: u32 = 1;
const META_BYTES: usize = 24;

/// Bytes of one record of a dataset of `dims`.
pub fn record_bytes(dims: &Dims) -> usize {
    META_BYTES + 8 * dims.cam_px() + 4 * dims.target_px()
}

/// One shard file of the manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardEntry {
    pub file: String,
    pub records: usize,
    pub crc32: u32,
}

/// `manifest.json` of a dataset directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format_version: u32,
    pub dims: Dims,
    pub record_bytes: usize,
    pub records: usize,
    pub dataset: DatasetConfig,
    pub scene: SceneConfig,
    pub renderer: RendererConfig,
    pub shards: Vec<ShardEntry>,
}

/// An error about the dataset file `path`.
fn dataset_error(path: &Path, reason: impl ToString) -> PerceptionError {
    PerceptionError::Dataset {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// Writes `bytes` to `path` atomically ([`crate::fsio::write_atomic`]).
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::fsio::write_atomic(path, bytes).map_err(|e| PerceptionError::Write {
        path: path.to_path_buf(),
        reason: format!("{e:#}"),
    })
}

impl Manifest {
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path).map_err(|e| dataset_error(&path, e))?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| dataset_error(&path, e))?;
        if m.format_version != FORMAT_VERSION || m.record_bytes != record_bytes(&m.dims) {
            return Err(dataset_error(
                &path,
                format!(
                    "format version {} / record size {} not supported",
                    m.format_version, m.record_bytes
                ),
            ));
        }
        Ok(m)
    }

    /// Whether this dataset was made by `cfg` (same dataset, scene, renderer and camera
    /// sections), so that a run can reuse it.
    pub fn made_by(&self, cfg: &PerceptionConfig, rig: &CameraRig) -> bool {
        self.dataset == cfg.dataset
            && self.scene == cfg.env.scene
            && self.renderer == cfg.renderer
            && self.dims == Dims::of(rig)
    }

    /// Verifies every shard's size and CRC-32.
    pub fn verify(&self, dir: &Path) -> Result<()> {
        for s in &self.shards {
            let path = dir.join(&s.file);
            let bytes = std::fs::read(&path).map_err(|e| dataset_error(&path, e))?;
            if bytes.len() != s.records * self.record_bytes {
                return Err(dataset_error(
                    &path,
                    format!(
                        "{} bytes, expected {}",
                        bytes.len(),
                        s.records * self.record_bytes
                    ),
                ));
            }
            if crc32fast::hash(&bytes) != s.crc32 {
                return Err(dataset_error(&path, "fails its CRC-32 check"));
            }
        }
        Ok(())
    }
}

/// A random pose of scene `scene`: hovering above a platform or uniform over the arena.
fn random_pose(
    cfg: &DatasetConfig,
    scene_cfg: &SceneConfig,
    scene: &Scene,
    rng: &mut ChaCha8Rng,
) -> UavPose {
    let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    if !scene.platforms.is_empty() && rng.random::<f32>() < cfg.over_platform_fraction {
        let p = scene.platforms[rng.random_range(0..scene.platforms.len())];
        UavPose {
            position: Vec3::new(
                p.center.x + rng.random_range(-0.4..0.4),
                p.center.y + rng.random_range(-0.4..0.4),
                p.height + rng.random_range(cfg.hover_m[0]..cfg.hover_m[1]),
            ),
            yaw,
        }
    } else {
        let r = (scene_cfg.placement_radius_m + 0.3) * rng.random::<f32>().sqrt();
        let phi = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        UavPose {
            position: Vec3::new(
                r * phi.cos(),
                r * phi.sin(),
                rng.random_range(cfg.altitude_m[0]..cfg.altitude_m[1]),
            ),
            yaw,
        }
    }
}

/// Scene `s` of the dataset and its poses (pure function of the config and `s`).
pub fn scene_and_poses(cfg: &PerceptionConfig, s: usize) -> (Scene, Vec<UavPose>) {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.dataset.seed);
    rng.set_stream(s as u64);
    let scene = cfg.env.scene.generate(&mut rng);
    let poses = (0..cfg.dataset.poses_per_scene)
        .map(|_| random_pose(&cfg.dataset, &cfg.env.scene, &scene, &mut rng))
        .collect();
    (scene, poses)
}

/// Targets per pose: body-frame dx, dy, height, cos r, sin r, cos 4r, sin 4r.
pub(crate) const TARGETS: usize = 7;

/// The platform nearest below the UAV (its horizontal distance to the centre).
pub(crate) fn nearest_platform<'a>(scene: &'a Scene, pose: &UavPose) -> Option<&'a Platform> {
    let xy = Vec2::new(pose.position.x, pose.position.y);
    scene.platforms.iter().min_by(|a, b| {
        (a.center - xy)
            .length()
            .total_cmp(&(b.center - xy).length())
    })
}

pub(crate) fn targets(p: &Platform, pose: &UavPose) -> [f64; TARGETS] {
    let d = p.center - Vec2::new(pose.position.x, pose.position.y);
    let (s, c) = (-pose.yaw).sin_cos();
    let body = Vec2::new(c * d.x - s * d.y, s * d.x + c * d.y);
    let r = f64::from(wrap_angle(p.yaw - pose.yaw));
    [
        f64::from(body.x),
        f64::from(body.y),
        f64::from(pose.position.z - p.height),
        r.cos(),
        r.sin(),
        (4.0 * r).cos(),
        (4.0 * r).sin(),
    ]
}

/// Horizontal distance from a platform's centre within which a pose counts as over it, for
/// the pose term: the dataset's hovering poses lie within 0.4 m of the centre on each axis.
pub const OVER_PLATFORM_M: f32 = 0.6;

/// Targets of the pose term: body-frame dx, dy, the height and `(cos r, sin r)`, the first
/// five of [`targets`], the lengths in units of `model.pose_unit_m`.
pub const POSE_TARGETS: usize = 5;

/// The pose term's target of every `(scene, pose)` of a dataset, `None` where no platform is
/// within [`OVER_PLATFORM_M`] (a pure function of the config, as the dataset is).
#[derive(Clone, Debug)]
pub struct PoseLabels {
    per_scene: Vec<Vec<Option<[f32; POSE_TARGETS]>>>,
}

impl PoseLabels {
    pub fn new(cfg: &PerceptionConfig) -> Self {
        let per_scene = (0..cfg.dataset.scenes)
            .map(|s| {
                let (scene, poses) = scene_and_poses(cfg, s);
                let unit = cfg.model.pose_unit_m;
                poses
                    .iter()
                    .map(|pose| pose_label(&scene, pose, unit))
                    .collect()
            })
            .collect();
        Self { per_scene }
    }

    /// The labels of `ids` (`(scene, pose)`), `None` for an id outside the dataset.
    pub fn of(&self, ids: &[(u32, u32)]) -> Vec<Option<[f32; POSE_TARGETS]>> {
        ids.iter()
            .map(|&(s, p)| {
                *self
                    .per_scene
                    .get(s as usize)
                    .and_then(|v| v.get(p as usize))?
            })
            .collect()
    }
}

/// The pose term's target of `pose` in `scene`, if it is over a platform, with lengths in
/// units of `unit_m` metres.
pub fn pose_label(scene: &Scene, pose: &UavPose, unit_m: f32) -> Option<[f32; POSE_TARGETS]> {
    let t = targets(nearest_platform(scene, pose)?, pose);
    // The body-frame offset is as long as the world one.
    if t[0].hypot(t[1]) > f64::from(OVER_PLATFORM_M) {
        return None;
    }
    let unit = |i: usize| if i < 3 { unit_m } else { 1.0 };
    Some(std::array::from_fn(|i| t[i] as f32 / unit(i)))
}

/// Scenes `range` of the dataset `cfg` describes, each with its index and poses.
pub(crate) fn scene_batch(
    cfg: &PerceptionConfig,
    range: std::ops::Range<usize>,
) -> Vec<(usize, Scene, Vec<UavPose>)> {
    range
        .map(|s| {
            let (scene, poses) = scene_and_poses(cfg, s);
            (s, scene, poses)
        })
        .collect()
}

/// The renderer's views of a scene batch, pose by pose, with each scene's appearance seed.
pub(crate) fn batch_views(
    batch: &[(usize, Scene, Vec<UavPose>)],
    dataset_seed: u64,
) -> Vec<EnvView<'_>> {
    batch
        .iter()
        .flat_map(|(s, scene, poses)| {
            poses.iter().map(move |pose| EnvView {
                scene,
                pose: *pose,
                appearance_seed: appearance_seed(dataset_seed, *s),
            })
        })
        .collect()
}

/// Seed of scene `s`'s high-fidelity lighting and materials.
pub fn appearance_seed(dataset_seed: u64, s: usize) -> u64 {
    dataset_seed
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add(s as u64)
}

fn quant_u8(x: f32) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0).round() as u8
}

fn quant_mm(d: f32) -> u16 {
    (d.max(0.0) * 1000.0).round().min(65535.0) as u16
}

/// Generates the dataset of `cfg` into `dir` (created; existing shards are overwritten).
/// `on_scene` is called with the number of scenes done.
pub fn generate(
    cfg: &PerceptionConfig,
    renderer: &mut Renderer,
    dir: &Path,
    mut on_scene: impl FnMut(usize),
) -> Result<Manifest> {
    let rig = *renderer.rig();
    let dims = Dims::of(&rig);
    let d = &cfg.dataset;
    std::fs::create_dir_all(dir).map_err(|e| PerceptionError::Write {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    })?;
    let (mut cams_low, mut cams_high, mut combined) = (
        ImageBatch::zeros(0, 0, 0),
        ImageBatch::zeros(0, 0, 0),
        ImageBatch::zeros(0, 0, 0),
    );
    let mut shards = Vec::new();
    let mut shard_buf: Vec<u8> = Vec::new();
    let mut shard_records = 0;
    let mut s0 = 0;
    while s0 < d.scenes {
        let s1 = (s0 + d.scenes_per_batch).min(d.scenes);
        let batch = scene_batch(cfg, s0..s1);
        let views = batch_views(&batch, d.seed);
        renderer.render_cameras_into(&views, Fidelity::Low, &mut cams_low)?;
        renderer.render_cameras_into(&views, Fidelity::High, &mut cams_high)?;
        renderer.render_combined_into(&views, Fidelity::Low, &mut combined)?;
        let targets = combined.downsample(dims.target_width, dims.target_height);
        let mut v = 0;
        for (s, _, poses) in &batch {
            for (p, pose) in poses.iter().enumerate() {
                encode_record(
                    &mut shard_buf,
                    &dims,
                    *s,
                    p,
                    pose,
                    &cams_low,
                    &cams_high,
                    &targets,
                    v,
                )?;
                v += 1;
                shard_records += 1;
            }
            if (s + 1) % d.scenes_per_shard == 0 || s + 1 == d.scenes {
                let file = format!("shard-{:04}.bin", shards.len());
                write_file(&dir.join(&file), &shard_buf)?;
                shards.push(ShardEntry {
                    file,
                    records: shard_records,
                    crc32: crc32fast::hash(&shard_buf),
                });
                shard_buf.clear();
                shard_records = 0;
            }
        }
        s0 = s1;
        on_scene(s0);
    }
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        dims,
        record_bytes: record_bytes(&dims),
        records: d.scenes * d.poses_per_scene,
        dataset: d.clone(),
        scene: cfg.env.scene.clone(),
        renderer: cfg.renderer.clone(),
        shards,
    };
    let text = serde_json::to_string_pretty(&manifest).expect("a manifest serialises");
    write_file(&dir.join("manifest.json"), text.as_bytes())?;
    Ok(manifest)
}

/// Appends the record of view `v` (scene `s`, pose `p`) to `out`.
#[allow(clippy::too_many_arguments)]
fn encode_record(
    out: &mut Vec<u8>,
    dims: &Dims,
    s: usize,
    p: usize,
    pose: &UavPose,
    low: &ImageBatch,
    high: &ImageBatch,
    targets: &ImageBatch,
    v: usize,
) -> Result<()> {
    let start = out.len();
    out.extend_from_slice(&(s as u32).to_le_bytes());
    out.extend_from_slice(&(p as u32).to_le_bytes());
    for x in pose.position.to_array() {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out.extend_from_slice(&pose.yaw.to_le_bytes());
    for batch in [low, high] {
        for side in 0..2 {
            out.extend(
                batch
                    .channel(2 * v + side, ImageBatch::GRAY)
                    .iter()
                    .map(|&g| quant_u8(g)),
            );
        }
    }
    for side in 0..2 {
        let (dl, dh) = (
            low.channel(2 * v + side, ImageBatch::DEPTH),
            high.channel(2 * v + side, ImageBatch::DEPTH),
        );
        if let Some(k) = dl.iter().zip(dh).position(|(a, b)| (a - b).abs() > 1e-3) {
            return Err(PerceptionError::Renderer(format!(
                "depth differs between the modes at scene {s} pose {p} pixel {k} ({} vs {} m)",
                dl[k], dh[k]
            )));
        }
        for &x in dl {
            out.extend_from_slice(&quant_mm(x).to_le_bytes());
        }
    }
    out.extend(
        targets
            .channel(v, ImageBatch::GRAY)
            .iter()
            .map(|&g| quant_u8(g)),
    );
    for &x in targets.channel(v, ImageBatch::DEPTH) {
        out.extend_from_slice(&quant_mm(x).to_le_bytes());
    }
    out.extend(
        targets
            .channel(v, ImageBatch::SEG)
            .iter()
            .map(|&g| quant_u8(g)),
    );
    debug_assert_eq!(out.len() - start, record_bytes(dims));
    Ok(())
}

/// A mini-batch, f32 and ready for tensors. Inputs are `[pose, camera (left, right), channel
/// (grey, depth / depth_max), H, W]`; targets `[pose, channel (grey, depth / depth_max, seg),
/// TH, TW]`, all in [0, 1].
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    pub poses: usize,
    pub dims: Dims,
    /// Low-fidelity inputs `x_bar`.
    pub low: Vec<f32>,
    /// High-fidelity inputs `x` after `G_n`.
    pub high: Vec<f32>,
    /// Low-fidelity targets `y_bar`.
    pub targets: Vec<f32>,
    /// `(scene, pose)` of each element.
    pub ids: Vec<(u32, u32)>,
}

/// Decoded record: inputs with clean high-fidelity grey, as camera `ImageBatch`es (2 images).
struct Decoded {
    ids: (u32, u32),
    low: ImageBatch,
    high: ImageBatch,
    targets: ImageBatch,
}

fn decode_record(bytes: &[u8], dims: &Dims) -> Decoded {
    let (hw, t) = (dims.cam_px(), dims.target_px());
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
    let ids = (u32_at(0), u32_at(4));
    let mut low = ImageBatch::zeros(2, dims.cam_height, dims.cam_width);
    let mut high = ImageBatch::zeros(2, dims.cam_height, dims.cam_width);
    let mut o = META_BYTES;
    for batch in [&mut low, &mut high] {
        for side in 0..2 {
            for (dst, &g) in batch
                .channel_mut(side, ImageBatch::GRAY)
                .iter_mut()
                .zip(&bytes[o..o + hw])
            {
                *dst = g as f32 / 255.0;
            }
            o += hw;
        }
    }
    for side in 0..2 {
        let depth: Vec<f32> = bytes[o..o + 2 * hw]
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]) as f32 / 1000.0)
            .collect();
        low.channel_mut(side, ImageBatch::DEPTH)
            .copy_from_slice(&depth);
        high.channel_mut(side, ImageBatch::DEPTH)
            .copy_from_slice(&depth);
        o += 2 * hw;
    }
    let mut targets = ImageBatch::zeros(1, dims.target_height, dims.target_width);
    for (dst, &g) in targets
        .channel_mut(0, ImageBatch::GRAY)
        .iter_mut()
        .zip(&bytes[o..o + t])
    {
        *dst = g as f32 / 255.0;
    }
    o += t;
    for (dst, c) in targets
        .channel_mut(0, ImageBatch::DEPTH)
        .iter_mut()
        .zip(bytes[o..o + 2 * t].chunks_exact(2))
    {
        *dst = u16::from_le_bytes([c[0], c[1]]) as f32 / 1000.0;
    }
    o += 2 * t;
    for (dst, &g) in targets
        .channel_mut(0, ImageBatch::SEG)
        .iter_mut()
        .zip(&bytes[o..o + t])
    {
        *dst = g as f32 / 255.0;
    }
    Decoded {
        ids,
        low,
        high,
        targets,
    }
}

/// Appends the grey and normalised depth channels of every image of `cams` to `out`:
/// `[image, 2, H, W]`. This is the encoder's input layout, shared with the policy loop.
pub fn push_inputs(out: &mut Vec<f32>, cams: &ImageBatch, depth_max_m: f32) {
    let inv = 1.0 / depth_max_m;
    for i in 0..cams.images {
        out.extend_from_slice(cams.channel(i, ImageBatch::GRAY));
        out.extend(
            cams.channel(i, ImageBatch::DEPTH)
                .iter()
                .map(|d| (d * inv).clamp(0.0, 1.0)),
        );
    }
}

/// Random access to the records of a dataset directory.
pub struct Records {
    dir: PathBuf,
    pub manifest: Manifest,
    /// First record index of each shard.
    offsets: Vec<usize>,
}

impl Records {
    pub fn open(dir: &Path) -> Result<Self> {
        let manifest = Manifest::read(dir)?;
        let mut offsets = Vec::with_capacity(manifest.shards.len());
        let mut n = 0;
        for s in &manifest.shards {
            offsets.push(n);
            n += s.records;
        }
        if n != manifest.records || n == 0 {
            return Err(dataset_error(
                &dir.join("manifest.json"),
                "the record counts disagree or the dataset is empty",
            ));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            offsets,
        })
    }

    pub fn len(&self) -> usize {
        self.manifest.records
    }

    pub fn is_empty(&self) -> bool {
        self.manifest.records == 0
    }

    /// Reads record `i` (bytes).
    fn read(&self, i: usize, buf: &mut Vec<u8>) -> Result<()> {
        let shard = self.offsets.partition_point(|&o| o <= i) - 1;
        let entry = &self.manifest.shards[shard];
        let size = self.manifest.record_bytes;
        let path = self.dir.join(&entry.file);
        let mut f = std::fs::File::open(&path).map_err(|e| dataset_error(&path, e))?;
        buf.resize(size, 0);
        f.seek(SeekFrom::Start(((i - self.offsets[shard]) * size) as u64))
            .and_then(|_| f.read_exact(buf))
            .map_err(|e| dataset_error(&path, format!("record {i}: {e}")))
    }

    /// Builds the batch of records `indices`, with `G_n` (seeded by `noise_seed`) applied to
    /// the high-fidelity inputs by rayon workers.
    pub fn batch(
        &self,
        indices: &[usize],
        noise: &SensorNoiseConfig,
        noise_seed: u64,
        depth_max_m: f32,
    ) -> Result<Batch> {
        let dims = self.manifest.dims;
        let mut buf = Vec::new();
        let mut decoded = Vec::with_capacity(indices.len());
        for &i in indices {
            self.read(i, &mut buf)?;
            decoded.push(decode_record(&buf, &dims));
        }
        // All high-fidelity camera images of the batch in one ImageBatch for G_n.
        let mut high = ImageBatch::zeros(2 * indices.len(), dims.cam_height, dims.cam_width);
        let per = 2 * ImageBatch::CHANNELS * dims.cam_px();
        for (k, d) in decoded.iter().enumerate() {
            high.pixels[k * per..(k + 1) * per].copy_from_slice(&d.high.pixels);
        }
        noise.apply(&mut high, noise_seed);
        let n = indices.len();
        let mut low = Vec::with_capacity(n * 4 * dims.cam_px());
        let mut targets = Vec::with_capacity(n * 3 * dims.target_px());
        for d in &decoded {
            push_inputs(&mut low, &d.low, depth_max_m);
            let inv = 1.0 / depth_max_m;
            targets.extend_from_slice(d.targets.channel(0, ImageBatch::GRAY));
            targets.extend(
                d.targets
                    .channel(0, ImageBatch::DEPTH)
                    .iter()
                    .map(|x| (x * inv).clamp(0.0, 1.0)),
            );
            targets.extend_from_slice(d.targets.channel(0, ImageBatch::SEG));
        }
        let mut high_in = Vec::with_capacity(low.len());
        push_inputs(&mut high_in, &high, depth_max_m);
        Ok(Batch {
            poses: n,
            dims,
            low,
            high: high_in,
            targets,
            ids: decoded.iter().map(|d| d.ids).collect(),
        })
    }
}

/// Record indices of training batch `k` (`batch` records from a fresh seeded permutation of
/// all `n` records per epoch; an epoch's tail that does not fill a batch is skipped).
pub fn batch_indices(n: usize, batch: usize, seed: u64, k: u64) -> Vec<usize> {
    let per_epoch = (n / batch).max(1) as u64;
    let (epoch, j) = (k / per_epoch, (k % per_epoch) as usize);
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0da7_a5e7);
    rng.set_stream(epoch);
    order.shuffle(&mut rng);
    order
        .iter()
        .cycle()
        .skip(j * batch)
        .take(batch)
        .copied()
        .collect()
}

/// Seed of `G_n` for training batch `k`.
pub fn noise_seed(seed: u64, k: u64) -> u64 {
    (seed ^ 0x6e01_5e00)
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add(k)
}

/// Streams training batches `start, start + 1, ...` from a background thread (two batches
/// ahead), each built by [`Records::batch`].
pub struct Loader {
    rx: Option<crossbeam::channel::Receiver<Result<Batch>>>,
    handle: Option<std::thread::JoinHandle<()>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Loader {
    pub fn new(
        records: std::sync::Arc<Records>,
        batch: usize,
        seed: u64,
        start: u64,
        noise: SensorNoiseConfig,
        depth_max_m: f32,
    ) -> Self {
        let (tx, rx) = crossbeam::channel::bounded(2);
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stop2 = stop.clone();
        let handle = std::thread::Builder::new()
            .name("perception-loader".into())
            .spawn(move || {
                let mut k = start;
                while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
                    let idx = batch_indices(records.len(), batch, seed, k);
                    let b = records.batch(&idx, &noise, noise_seed(seed, k), depth_max_m);
                    let failed = b.is_err();
                    if tx.send(b).is_err() || failed {
                        break;
                    }
                    k += 1;
                }
            })
            .expect("spawning the loader thread");
        Self {
            rx: Some(rx),
            handle: Some(handle),
            stop,
        }
    }

    /// The next batch.
    pub fn next_batch(&self) -> Result<Batch> {
        self.rx
            .as_ref()
            .expect("receiver lives until drop")
            .recv()
            .map_err(|_| PerceptionError::LoaderStopped)?
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        // Dropping the receiver fails the thread's next (or pending) send, so it exits.
        drop(self.rx.take());
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
