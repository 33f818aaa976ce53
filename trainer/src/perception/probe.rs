//! The latent probe: how much of what the policy needs can be read linearly off the frozen
//! encoder's mean latent.
//!
//! The actor sees the platforms only through the 24-dim mean latent (paper: Policy module,
//! appendix B), and both success tests need the UAV placed within about a tenth of a metre of the
//! goal platform and its yaw within 20 degrees of the platform's orientation. The probe renders
//! held-out scenes (a seed apart from the training dataset's) with the UAV hovering over a
//! platform, encodes the low-fidelity cameras the policy loop sees, and fits a ridge regression
//! from the standardised latent to
//! - the platform centre's position relative to the UAV in the body frame (x forward, y left) and
//!   the UAV's height above the platform top, metres;
//! - the platform's yaw relative to the UAV as `(cos, sin)` (the full turn, which only the
//!   orientation marker tells) and as `(cos 4r, sin 4r)` (the yaw modulo 90 degrees, which the
//!   platform's edges alone tell).
//!
//! The ridge penalty is chosen by k-fold cross-validation on the training scenes; errors are
//! measured on held-out scenes, beside the same errors of a predictor that always answers the
//! training mean (what a latent that knows nothing scores), and of a nearest-neighbour
//! read-out (the mean target of the `k` training latents nearest in the standardised latent
//! space, `k` cross-validated too): the ridge tells whether a linear map reads a quantity, the
//! neighbours whether the latent holds it at all, in whatever form.

use super::config::PerceptionConfig;
use super::dataset::{TARGETS, batch_views, nearest_platform, scene_batch, targets};
use super::encoder::FrozenEncoder;
use super::error::{PerceptionError, Result};
use renderer::{Fidelity, ImageBatch, Renderer};
use serde::{Deserialize, Serialize};

/// Errors of one predictor on the held-out poses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ProbeErrors {
    /// Root-mean-square horizontal distance between predicted and true platform centre, metres.
    pub position_rmse_m: f64,
    /// Median of that distance, metres.
    pub position_median_m: f64,
    /// Root-mean-square error of the height above the platform top, metres.
    pub height_rmse_m: f64,
    /// Median absolute error of the full relative yaw, degrees.
    pub yaw_median_deg: f64,
    /// Fraction of poses whose full relative yaw is predicted within 20 degrees.
    pub yaw_within_20deg: f64,
    /// Median absolute error of the relative yaw modulo 90 degrees, degrees.
    pub yaw_mod90_median_deg: f64,
}

/// What the probe measured for one encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProbeReport {
    pub train_poses: usize,
    pub test_poses: usize,
    /// The cross-validated ridge penalty.
    pub penalty: f64,
    /// The probe from the latent.
    pub latent: ProbeErrors,
    /// The training mean, for reference.
    pub mean_predictor: ProbeErrors,
    /// The cross-validated neighbour count of the nearest-neighbour read-out (absent in
    /// reports written before the read-out existed).
    #[serde(default)]
    pub neighbours: Option<usize>,
    /// The nearest-neighbour read-out from the latent (nonlinear).
    #[serde(default)]
    pub nearest: Option<ProbeErrors>,
}

/// The neighbour counts the cross-validation chooses from.
const NEIGHBOURS: [usize; 6] = [1, 3, 5, 10, 20, 40];

/// Held-out style poses: every pose hovers over a platform, from the probe's own seed.
fn probe_config(cfg: &PerceptionConfig) -> PerceptionConfig {
    let mut c = cfg.clone();
    c.dataset.seed = cfg.probe.seed;
    c.dataset.over_platform_fraction = 1.0;
    c
}

/// Renders and encodes the probe's poses: per scene, the latents (`[poses, latent]`) and the
/// targets.
fn encode_scenes(
    cfg: &PerceptionConfig,
    encoder: &mut FrozenEncoder,
    renderer: &mut Renderer,
) -> Result<Vec<SceneRows>> {
    let pc = probe_config(cfg);
    let mut cams = ImageBatch::zeros(0, 0, 0);
    let mut out = Vec::with_capacity(pc.probe.scenes);
    let chunk = pc.dataset.scenes_per_batch.max(1);
    let mut s0 = 0;
    while s0 < pc.probe.scenes {
        let s1 = (s0 + chunk).min(pc.probe.scenes);
        let batch = scene_batch(&pc, s0..s1);
        let views = batch_views(&batch, pc.dataset.seed);
        renderer.render_cameras_into(&views, Fidelity::Low, &mut cams)?;
        let latents = encoder.encode(&cams)?;
        let l = encoder.latent();
        let mut row = 0;
        for (_, scene, poses) in &batch {
            let mut xs = Vec::new();
            let mut ys = Vec::new();
            for pose in poses {
                if let Some(p) = nearest_platform(scene, pose) {
                    xs.push(
                        latents[row * l..(row + 1) * l]
                            .iter()
                            .map(|&v| f64::from(v))
                            .collect(),
                    );
                    ys.push(targets(p, pose));
                }
                row += 1;
            }
            out.push((xs, ys));
        }
        s0 = s1;
    }
    Ok(out)
}

/// Solves `a x = b` for symmetric positive definite `a` (`n x n`, row-major) by Cholesky;
/// `b` holds `m` right-hand sides column by column (`n x m`, row-major).
fn solve_spd(a: &[f64], b: &[f64], n: usize, m: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s <= 0.0 {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    let mut x = b.to_vec();
    for c in 0..m {
        for i in 0..n {
            let mut s = x[i * m + c];
            for k in 0..i {
                s -= l[i * n + k] * x[k * m + c];
            }
            x[i * m + c] = s / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut s = x[i * m + c];
            for k in i + 1..n {
                s -= l[k * n + i] * x[k * m + c];
            }
            x[i * m + c] = s / l[i * n + i];
        }
    }
    Some(x)
}

/// Per-dimension mean and (population) standard deviation of `xs`; `None` without rows.
fn moments(xs: &[&Vec<f64>]) -> Option<(Vec<f64>, Vec<f64>)> {
    let n = xs.len();
    let d = xs.first()?.len();
    let mut mean = vec![0.0; d];
    for x in xs {
        for (m, v) in mean.iter_mut().zip(x.iter()) {
            *m += v / n as f64;
        }
    }
    let mut var = vec![0.0; d];
    for x in xs {
        for ((s, v), m) in var.iter_mut().zip(x.iter()).zip(&mean) {
            *s += (v - m) * (v - m) / n as f64;
        }
    }
    Some((mean, var.into_iter().map(f64::sqrt).collect()))
}

/// A fitted ridge regression on standardised inputs (intercept unpenalised).
struct Ridge {
    mean: Vec<f64>,
    scale: Vec<f64>,
    /// `(d + 1) x TARGETS`, the last row the intercept.
    w: Vec<f64>,
}

impl Ridge {
    fn fit(xs: &[&Vec<f64>], ys: &[&[f64; TARGETS]], penalty: f64) -> Option<Self> {
        let n = xs.len();
        let (mean, std) = moments(xs)?;
        let d = mean.len();
        let scale: Vec<f64> = std.iter().map(|s| s.max(1e-9)).collect();
        let p = d + 1;
        let mut a = vec![0.0; p * p];
        let mut b = vec![0.0; p * TARGETS];
        let mut z = vec![0.0; p];
        for (x, y) in xs.iter().zip(ys) {
            for k in 0..d {
                z[k] = (x[k] - mean[k]) / scale[k];
            }
            z[d] = 1.0;
            for i in 0..p {
                for j in 0..p {
                    a[i * p + j] += z[i] * z[j];
                }
                for t in 0..TARGETS {
                    b[i * TARGETS + t] += z[i] * y[t];
                }
            }
        }
        for i in 0..d {
            a[i * p + i] += penalty * n as f64;
        }
        let w = solve_spd(&a, &b, p, TARGETS)?;
        Some(Self { mean, scale, w })
    }

    fn predict(&self, x: &[f64]) -> [f64; TARGETS] {
        let d = self.mean.len();
        let mut y = [0.0; TARGETS];
        for (t, yt) in y.iter_mut().enumerate() {
            *yt = self.w[d * TARGETS + t];
            for (k, xk) in x.iter().enumerate().take(d) {
                *yt += (xk - self.mean[k]) / self.scale[k] * self.w[k * TARGETS + t];
            }
        }
        y
    }
}

/// The nearest-neighbour read-out: the mean target (for the yaw, the mean of its cosines and
/// sines, a circular mean) of the `k` training latents nearest to a latent, by Euclidean
/// distance on latents standardised per dimension over the training poses; dimensions that are
/// constant over the training poses (a collapsed VAE dimension) are left out, as the ridge
/// gives them no weight. Ties go to the earlier training pose, and the neighbours are summed in
/// pose order, so the read-out is deterministic.
struct Nearest<'a> {
    mean: Vec<f64>,
    scale: Vec<f64>,
    xs: Vec<Vec<f64>>,
    ys: Vec<&'a [f64; TARGETS]>,
    k: usize,
}

impl<'a> Nearest<'a> {
    fn fit(xs: &[&Vec<f64>], ys: &[&'a [f64; TARGETS]], k: usize) -> Option<Self> {
        let (mean, std) = moments(xs)?;
        // 0 marks a constant dimension, which `standardise` drops.
        let scale = std
            .iter()
            .map(|&s| if s > 1e-6 { s } else { 0.0 })
            .collect();
        let mut model = Self {
            xs: Vec::with_capacity(xs.len()),
            ys: ys.to_vec(),
            k: k.clamp(1, xs.len()),
            mean,
            scale,
        };
        model.xs = xs.iter().map(|x| model.standardise(x)).collect();
        Some(model)
    }

    fn standardise(&self, x: &[f64]) -> Vec<f64> {
        x.iter()
            .zip(&self.mean)
            .zip(&self.scale)
            .map(|((v, m), s)| if *s > 0.0 { (v - m) / s } else { 0.0 })
            .collect()
    }

    fn predict(&self, x: &[f64]) -> [f64; TARGETS] {
        let z = self.standardise(x);
        let mut dist: Vec<(f64, usize)> = self
            .xs
            .iter()
            .enumerate()
            .map(|(i, t)| (t.iter().zip(&z).map(|(a, b)| (a - b).powi(2)).sum(), i))
            .collect();
        let k = self.k;
        if k < dist.len() {
            dist.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
        let near = &mut dist[..k];
        near.sort_unstable_by_key(|&(_, i)| i);
        let mut y = [0.0; TARGETS];
        for &(_, i) in near.iter() {
            for (acc, v) in y.iter_mut().zip(self.ys[i].iter()) {
                *acc += v / k as f64;
            }
        }
        y
    }
}

fn median(v: &[f64]) -> f64 {
    crate::stats::median(v).unwrap_or(0.0)
}

/// Errors of predictions `pred` against `truth`.
fn errors(pred: &[[f64; TARGETS]], truth: &[&[f64; TARGETS]]) -> ProbeErrors {
    let n = truth.len().max(1) as f64;
    let mut dist: Vec<f64> = Vec::with_capacity(truth.len());
    let mut yaw: Vec<f64> = Vec::with_capacity(truth.len());
    let mut yaw90: Vec<f64> = Vec::with_capacity(truth.len());
    let mut h2 = 0.0;
    for (p, t) in pred.iter().zip(truth) {
        dist.push(((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt());
        h2 += (p[2] - t[2]).powi(2);
        let angle = |c: f64, s: f64| s.atan2(c);
        let e = wrap(angle(p[3], p[4]) - angle(t[3], t[4]));
        yaw.push(e.abs().to_degrees());
        let e4 = wrap(angle(p[5], p[6]) - angle(t[5], t[6])) / 4.0;
        yaw90.push(e4.abs().to_degrees());
    }
    let rmse = (dist.iter().map(|d| d * d).sum::<f64>() / n).sqrt();
    let within = yaw.iter().filter(|&&e| e <= 20.0).count() as f64 / n;
    ProbeErrors {
        position_rmse_m: rmse,
        position_median_m: median(&dist),
        height_rmse_m: (h2 / n).sqrt(),
        yaw_median_deg: median(&yaw),
        yaw_within_20deg: within,
        yaw_mod90_median_deg: median(&yaw90),
    }
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}

type SceneRows = (Vec<Vec<f64>>, Vec<[f64; TARGETS]>);

/// The poses of `part`'s scenes as input and target rows.
fn flat<'a>(
    part: impl IntoIterator<Item = &'a SceneRows> + Clone,
) -> (Vec<&'a Vec<f64>>, Vec<&'a [f64; TARGETS]>) {
    let xs = part
        .clone()
        .into_iter()
        .flat_map(|(x, _)| x.iter())
        .collect();
    let ys = part.into_iter().flat_map(|(_, y)| y.iter()).collect();
    (xs, ys)
}

/// Sum of squared prediction errors over all targets (what cross-validation minimises).
fn sse(
    predict: impl Fn(&[f64]) -> [f64; TARGETS],
    xs: &[&Vec<f64>],
    ys: &[&[f64; TARGETS]],
) -> f64 {
    xs.iter()
        .zip(ys)
        .map(|(x, y)| {
            let p = predict(x);
            p.iter()
                .zip(y.iter())
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
        })
        .sum()
}

type Rows<'a> = (Vec<&'a Vec<f64>>, Vec<&'a [f64; TARGETS]>);

/// The candidate with the least validation error summed over `folds` folds of the training
/// scenes (scenes, not poses, are split); `fold_sse(candidate, fit rows, validation rows)`.
fn cross_validate<C: Copy>(
    train: &[SceneRows],
    folds: usize,
    candidates: &[C],
    fold_sse: impl Fn(C, &Rows, &Rows) -> Result<f64>,
) -> Option<Result<C>> {
    let mut best: Option<(C, f64)> = None;
    for &c in candidates {
        let mut total = 0.0;
        for f in 0..folds {
            let fold = |keep: bool| {
                train
                    .iter()
                    .enumerate()
                    .filter(move |(i, _)| (i % folds == f) == keep)
                    .map(|(_, s)| s)
            };
            match fold_sse(c, &flat(fold(false)), &flat(fold(true))) {
                Ok(e) => total += e,
                Err(e) => return Some(Err(e)),
            }
        }
        if best.is_none_or(|(_, b)| total < b) {
            best = Some((c, total));
        }
    }
    best.map(|(c, _)| Ok(c))
}

/// Runs the probe of `cfg.probe` on `encoder`, rendering with `renderer` (the rig of the
/// encoder's cameras).
pub fn probe(
    cfg: &PerceptionConfig,
    encoder: &mut FrozenEncoder,
    renderer: &mut Renderer,
) -> Result<ProbeReport> {
    let pc = &cfg.probe;
    let per_scene = encode_scenes(cfg, encoder, renderer)?;
    let test_scenes = ((per_scene.len() as f64 * pc.test_fraction).round() as usize)
        .clamp(1, per_scene.len() - 1);
    let (train, test) = per_scene.split_at(per_scene.len() - test_scenes);
    let fail = |what: &str| PerceptionError::Input(format!("probe: {what}"));

    // The ridge penalty and the neighbour count by k-fold cross-validation.
    let folds = pc.folds.min(train.len());
    let penalty = cross_validate(
        train,
        folds,
        &pc.penalties,
        |penalty, (fx, fy), (vx, vy)| {
            let model = Ridge::fit(fx, fy, penalty).ok_or_else(|| fail("singular fit"))?;
            Ok(sse(|x| model.predict(x), vx, vy))
        },
    )
    .ok_or_else(|| fail("no penalty"))??;
    let neighbours = cross_validate(train, folds, &NEIGHBOURS, |k, (fx, fy), (vx, vy)| {
        let model = Nearest::fit(fx, fy, k).ok_or_else(|| fail("no training poses"))?;
        Ok(sse(|x| model.predict(x), vx, vy))
    })
    .ok_or_else(|| fail("no neighbour count"))??;
    let (tx, ty) = flat(train);
    let (ex, ey) = flat(test);
    if tx.is_empty() || ex.is_empty() {
        return Err(fail("no poses over a platform"));
    }
    let model = Ridge::fit(&tx, &ty, penalty).ok_or_else(|| fail("singular fit"))?;
    let pred: Vec<[f64; TARGETS]> = ex.iter().map(|x| model.predict(x)).collect();
    let mut mean = [0.0; TARGETS];
    for y in &ty {
        for (m, v) in mean.iter_mut().zip(y.iter()) {
            *m += v / ty.len() as f64;
        }
    }
    let mean_pred = vec![mean; ex.len()];
    let nearest = Nearest::fit(&tx, &ty, neighbours).ok_or_else(|| fail("no training poses"))?;
    let near_pred: Vec<[f64; TARGETS]> = ex.iter().map(|x| nearest.predict(x)).collect();
    Ok(ProbeReport {
        train_poses: tx.len(),
        test_poses: ex.len(),
        penalty,
        latent: errors(&pred, &ey),
        mean_predictor: errors(&mean_pred, &ey),
        neighbours: Some(neighbours),
        nearest: Some(errors(&near_pred, &ey)),
    })
}

/// The report as text: the latent's errors by the ridge and by the neighbours, and the mean predictor's.
pub fn describe(r: &ProbeReport) -> String {
    let line = |name: &str, e: &ProbeErrors| {
        format!(
            "  {name:<14} position rmse {:.3} m (median {:.3}), height rmse {:.3} m, yaw median {:.1} deg ({:.0} % within 20), yaw mod 90 median {:.1} deg",
            e.position_rmse_m,
            e.position_median_m,
            e.height_rmse_m,
            e.yaw_median_deg,
            100.0 * e.yaw_within_20deg,
            e.yaw_mod90_median_deg
        )
    };
    let nearest = match (r.neighbours, &r.nearest) {
        (Some(k), Some(e)) => format!("\n{}", line(&format!("{k} neighbours"), e)),
        _ => String::new(),
    };
    format!(
        "probe ({} training poses, {} held-out, ridge penalty {}):\n{}{}\n{}",
        r.train_poses,
        r.test_poses,
        r.penalty,
        line("latent", &r.latent),
        nearest,
        line("mean predictor", &r.mean_predictor)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use envsim::math::{UavPose, Vec2, wrap_angle};
    use envsim::scene::Platform;

    /// A latent that holds the yaw only nonlinearly (the angle itself, one number): the ridge
    /// cannot read `(cos, sin)` off it, the neighbours can.
    #[test]
    fn neighbours_read_what_a_linear_map_cannot() {
        let pose = |i: usize| {
            let r = -3.1 + 6.2 * ((i * 37) % 500) as f64 / 500.0;
            let mut y = [0.0; TARGETS];
            y[3] = r.cos();
            y[4] = r.sin();
            y[5] = (4.0 * r).cos();
            y[6] = (4.0 * r).sin();
            (vec![r], y)
        };
        let train: Vec<(Vec<f64>, [f64; TARGETS])> = (0..400).map(pose).collect();
        let test: Vec<(Vec<f64>, [f64; TARGETS])> = (400..500).map(pose).collect();
        let tx: Vec<&Vec<f64>> = train.iter().map(|(x, _)| x).collect();
        let ty: Vec<&[f64; TARGETS]> = train.iter().map(|(_, y)| y).collect();
        let ex: Vec<&Vec<f64>> = test.iter().map(|(x, _)| x).collect();
        let ey: Vec<&[f64; TARGETS]> = test.iter().map(|(_, y)| y).collect();
        let ridge = Ridge::fit(&tx, &ty, 1e-3).unwrap();
        let near = Nearest::fit(&tx, &ty, 3).unwrap();
        let linear = errors(
            &ex.iter().map(|x| ridge.predict(x)).collect::<Vec<_>>(),
            &ey,
        );
        let nonlinear = errors(&ex.iter().map(|x| near.predict(x)).collect::<Vec<_>>(), &ey);
        assert!(linear.yaw_median_deg > 20.0, "ridge: {linear:?}");
        assert!(nonlinear.yaw_median_deg < 3.0, "neighbours: {nonlinear:?}");
        assert!(
            nonlinear.yaw_mod90_median_deg < 3.0,
            "neighbours: {nonlinear:?}"
        );
        assert!(nonlinear.yaw_within_20deg > 0.95);
        // k = 1 on a training pose returns that pose's target exactly.
        let one = Nearest::fit(&tx, &ty, 1).unwrap();
        assert_eq!(one.predict(tx[7]), *ty[7]);
    }

    #[test]
    fn cholesky_solves_a_known_system() {
        // [[4, 2], [2, 3]] x = [[2, 1], [1, 2]] column-wise.
        let a = [4.0, 2.0, 2.0, 3.0];
        let b = [2.0, 1.0, 1.0, 2.0];
        let x = solve_spd(&a, &b, 2, 2).unwrap();
        // First column: solution of 4x + 2y = 2, 2x + 3y = 1 -> x = 0.5, y = 0.
        assert!((x[0] - 0.5).abs() < 1e-12 && x[2].abs() < 1e-12);
        // Second column: 4x + 2y = 1, 2x + 3y = 2 -> x = -0.125, y = 0.75.
        assert!((x[1] + 0.125).abs() < 1e-12 && (x[3] - 0.75).abs() < 1e-12);
        assert!(solve_spd(&[0.0], &[1.0], 1, 1).is_none());
    }

    #[test]
    fn ridge_recovers_a_linear_map_and_beats_the_mean() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let xs: Vec<Vec<f64>> = (0..400)
            .map(|_| (0..5).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect();
        let ys: Vec<[f64; TARGETS]> = xs
            .iter()
            .map(|x| {
                let mut y = [0.0; TARGETS];
                for (t, yt) in y.iter_mut().enumerate() {
                    *yt = 0.5 + x[t % 5] * (t as f64 + 1.0) - 0.3 * x[(t + 1) % 5];
                }
                y
            })
            .collect();
        let xr: Vec<&Vec<f64>> = xs.iter().collect();
        let yr: Vec<&[f64; TARGETS]> = ys.iter().collect();
        let model = Ridge::fit(&xr, &yr, 1e-9).unwrap();
        for (x, y) in xs.iter().zip(&ys).take(20) {
            let p = model.predict(x);
            for t in 0..TARGETS {
                assert!(
                    (p[t] - y[t]).abs() < 1e-6,
                    "target {t}: {} vs {}",
                    p[t],
                    y[t]
                );
            }
        }
        // A strong penalty shrinks the fit towards the mean.
        let strong = Ridge::fit(&xr, &yr, 1e6).unwrap();
        assert!(
            sse(|x| strong.predict(x), &xr, &yr)
                > 100.0 * sse(|x| model.predict(x), &xr, &yr).max(1e-12)
        );
    }

    #[test]
    fn errors_are_zero_for_the_truth_and_yaw_wraps() {
        let p = Platform {
            center: Vec2::new(1.0, 0.0),
            yaw: 3.0,
            width: 0.5,
            length: 0.5,
            height: 0.12,
        };
        let pose = UavPose {
            position: envsim::math::Vec3::new(0.0, 0.0, 1.12),
            yaw: -3.0,
        };
        let t = targets(&p, &pose);
        // The platform lies 1 m ahead along the world x axis; the UAV faces about -x.
        assert!((t[0] + 0.98999).abs() < 1e-3, "{t:?}");
        assert!((t[2] - 1.0).abs() < 1e-6);
        let e = errors(&[t], &[&t]);
        assert!(e.position_rmse_m < 1e-9 && e.yaw_median_deg < 1e-6);
        assert_eq!(e.yaw_within_20deg, 1.0);
        // A yaw 90 degrees off is wrong in full but right modulo 90 degrees.
        let r = f64::from(wrap_angle(p.yaw - pose.yaw)) + std::f64::consts::FRAC_PI_2;
        let mut off = t;
        off[3] = r.cos();
        off[4] = r.sin();
        off[5] = (4.0 * r).cos();
        off[6] = (4.0 * r).sin();
        let e = errors(&[off], &[&t]);
        assert!((e.yaw_median_deg - 90.0).abs() < 1e-6);
        assert!(e.yaw_mod90_median_deg < 1e-6);
    }
}
