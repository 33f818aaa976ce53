//! High-fidelity appearance: the procedural material bank and the per-scene randomised lighting.
//!
//! The bank is fixed (material `i` is a pure function of `i`), so a material index means the
//! same surface in every run. A scene's *appearance* draws, from its seed, one material for the
//! floor, one for the wall ring and one for each platform, plus a light: a directional "sun"
//! (elevation, azimuth, colour, strength), an ambient term and an exposure. Same seed, same
//! appearance.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Procedural surface patterns, evaluated in the fragment shader.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Pattern {
    Solid = 0,
    Checker = 1,
    Stripes = 2,
    /// Two-octave value noise (concrete, grass, carpet).
    Grain = 3,
    /// Square tiles with grout lines.
    Tiles = 4,
    /// Concentric rings distorted by noise (wood).
    Rings = 5,
}

const PATTERNS: [Pattern; 6] = [
    Pattern::Solid,
    Pattern::Checker,
    Pattern::Stripes,
    Pattern::Grain,
    Pattern::Tiles,
    Pattern::Rings,
];

/// One material as the GPU reads it (48 bytes, std430).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct MaterialGpu {
    /// Primary colour (linear RGB) and pattern scale in metres.
    pub base: [f32; 4],
    /// Secondary colour (linear RGB) and pattern rotation in radians.
    pub alt: [f32; 4],
    /// Pattern id ([`Pattern`]), then unused.
    pub kind: [u32; 4],
}

/// The default size of the material bank (paper: a database of 500 materials).
pub const DEFAULT_MATERIALS: u32 = 500;

/// The fixed procedural material bank of `count` materials.
pub fn material_bank(count: u32) -> Vec<MaterialGpu> {
    (0..count.max(1))
        .map(|i| {
            let mut rng = ChaCha8Rng::seed_from_u64(0x6d61_7465_7269_616c ^ i as u64);
            let pattern = PATTERNS[i as usize % PATTERNS.len()];
            let hue = rng.random::<f32>();
            let sat = rng.random_range(0.05..0.8f32);
            let val = rng.random_range(0.15..0.95f32);
            let base = hsv_to_rgb(hue, sat, val);
            let contrast = rng.random_range(0.2..0.8f32);
            let hue2 = (hue + rng.random_range(-0.15..0.15f32)).rem_euclid(1.0);
            let alt = hsv_to_rgb(
                hue2,
                sat * rng.random_range(0.5..1.2f32),
                (val * (1.0 - contrast)).max(0.02),
            );
            let scale = match pattern {
                Pattern::Grain => rng.random_range(0.01..0.15f32),
                Pattern::Tiles => rng.random_range(0.1..0.6f32),
                _ => rng.random_range(0.03..0.4f32),
            };
            let rot = rng.random_range(0.0..std::f32::consts::PI);
            MaterialGpu {
                base: [base[0], base[1], base[2], scale],
                alt: [alt[0], alt[1], alt[2], rot],
                kind: [pattern as u32, 0, 0, 0],
            }
        })
        .collect()
}

fn hsv_to_rgb(h: f32, s: f32, v: f32) -> [f32; 3] {
    let s = s.clamp(0.0, 1.0);
    let f = |n: f32| {
        let k = (n + h * 6.0).rem_euclid(6.0);
        v - v * s * k.min(4.0 - k).clamp(0.0, 1.0)
    };
    [f(5.0), f(3.0), f(1.0)]
}

/// Lighting of one scene in high-fidelity mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    /// Unit vector from the surface towards the sun, env frame.
    pub sun_dir: [f32; 3],
    /// Sun colour times strength (linear RGB).
    pub sun: [f32; 3],
    /// Ambient light (linear RGB).
    pub ambient: [f32; 3],
    /// Exposure multiplier applied before the camera curve.
    pub exposure: f32,
}

/// The random appearance of one scene: its lighting and material indices into the bank.
#[derive(Clone, Debug, PartialEq)]
pub struct Appearance {
    /// The sun, ambient light and exposure.
    pub lighting: Lighting,
    /// Bank index of the floor's material.
    pub floor_material: u32,
    /// Bank index of the wall ring's material.
    pub wall_material: u32,
    /// One material per platform, in `Scene::platforms` order.
    pub platform_materials: Vec<u32>,
}

impl Appearance {
    /// Draws the appearance of a scene with `platforms` platforms from `seed`.
    pub fn from_seed(seed: u64, platforms: usize, bank_size: u32) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let elevation = rng.random_range(20f32.to_radians()..88f32.to_radians());
        let azimuth = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        let strength = rng.random_range(0.5..1.4f32);
        let warmth = rng.random_range(-0.15..0.15f32);
        let ambient = rng.random_range(0.12..0.5f32);
        let sky_tint = rng.random_range(-0.08..0.08f32);
        let lighting = Lighting {
            sun_dir: [
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            ],
            sun: [
                strength * (1.0 + warmth),
                strength,
                strength * (1.0 - warmth),
            ],
            ambient: [
                ambient * (1.0 - sky_tint),
                ambient,
                ambient * (1.0 + sky_tint),
            ],
            exposure: rng.random_range(0.8..1.25f32),
        };
        let n = bank_size.max(1);
        Self {
            lighting,
            floor_material: rng.random_range(0..n),
            wall_material: rng.random_range(0..n),
            platform_materials: (0..platforms).map(|_| rng.random_range(0..n)).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bank_is_fixed_and_varied() {
        let a = material_bank(DEFAULT_MATERIALS);
        assert_eq!(a, material_bank(DEFAULT_MATERIALS));
        assert_eq!(a.len(), 500);
        for p in PATTERNS {
            assert!(a.iter().any(|m| m.kind[0] == p as u32));
        }
        for m in &a {
            assert!(
                m.base[..3]
                    .iter()
                    .chain(&m.alt[..3])
                    .all(|c| (0.0..=1.0).contains(c))
            );
        }
        let distinct: std::collections::HashSet<_> =
            a.iter().map(|m| m.base[0].to_bits()).collect();
        assert!(distinct.len() > 450);
    }

    #[test]
    fn appearance_is_seeded() {
        let a = Appearance::from_seed(7, 5, 500);
        assert_eq!(a, Appearance::from_seed(7, 5, 500));
        assert_ne!(a, Appearance::from_seed(8, 5, 500));
        let d = a.lighting.sun_dir;
        assert!(
            ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - 1.0).abs() < 1e-5 && d[2] > 0.3
        );
    }
}
