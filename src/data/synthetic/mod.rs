//! The built-in synthetic stereo world: procedurally rendered rectified pairs with KITTI-like
//! geometry (KITTI intrinsics scaled to the render size, 0.54 m baseline, camera 1.65 m above the
//! road) and exact metric depth for both views, so training and evaluation run without downloads.
//! Pair `i` is a pure function of (seed, i, size): it is drawn from `Rng::for_item(seed, i)`.
use anyhow::{bail, Result};
use tch::Tensor;

use super::{StereoDataset, StereoPair};
use crate::rng::Rng;

pub mod render;
pub mod scene;
pub mod texture;
mod writer;

pub use writer::write_dataset;

/// Stereo baseline of the KITTI rig in metres; the right camera sits at +0.54 m along x.
pub const BASELINE: f64 = crate::model::depth::KITTI_BASELINE;
/// Standard deviation of the per-view gaussian pixel noise (images in [0, 1]).
pub const NOISE_SIGMA: f64 = 0.01;
/// Largest relative exposure change of one view (gain drawn uniformly in 1 +- this).
pub const MAX_GAIN_CHANGE: f64 = 0.05;
/// Smallest image side the renderer accepts.
pub const MIN_SIDE: i64 = 32;

/// What to render: image size, random seed, number of pairs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SyntheticConfig {
    pub width: i64,
    pub height: i64,
    pub seed: u64,
    pub count: usize,
}

impl SyntheticConfig {
    /// Rejects sizes and counts the world cannot render, naming the offending setting.
    pub fn validate(&self) -> Result<()> {
        if self.count == 0 {
            bail!("synthetic count must be at least 1 (got 0)");
        }
        if self.width < MIN_SIDE || self.height < MIN_SIDE {
            bail!("synthetic width and height must be at least {MIN_SIDE} pixels (got {}x{})", self.width, self.height);
        }
        if self.width > 8192 || self.height > 8192 {
            bail!("synthetic width and height must be at most 8192 pixels (got {}x{})", self.width, self.height);
        }
        Ok(())
    }
}

/// Pinhole intrinsics in pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// KITTI's left colour camera (1242x375 calibration) scaled to `width` x `height`.
pub fn kitti_intrinsics(width: i64, height: i64) -> Intrinsics {
    let (sx, sy) = (width as f64 / 1242.0, height as f64 / 375.0);
    Intrinsics { fx: 721.5377 * sx, fy: 721.5377 * sy, cx: 609.5593 * sx, cy: 172.854 * sy }
}

/// A rendered pair as plain vectors: images `[3, H, W]` in [0, 1], depths `[H, W]` in metres.
pub struct RawPair {
    pub left: Vec<f32>,
    pub right: Vec<f32>,
    pub depth_left: Vec<f32>,
    pub depth_right: Vec<f32>,
    pub intrinsics: Intrinsics,
}

/// Exposure change and sensor noise of one view, drawn from `rng` (Box-Muller, both outputs used).
fn apply_photometric(rgb: &mut [f32], rng: &mut Rng) {
    let gain = rng.range(1.0 - MAX_GAIN_CHANGE, 1.0 + MAX_GAIN_CHANGE);
    for pair in rgb.chunks_mut(2) {
        let radius = NOISE_SIGMA * (-2.0 * rng.uniform().max(1e-12).ln()).sqrt();
        let (sin, cos) = (std::f64::consts::TAU * rng.uniform()).sin_cos();
        for (x, n) in pair.iter_mut().zip([radius * cos, radius * sin]) {
            *x = ((*x as f64) * gain + n).clamp(0.0, 1.0) as f32;
        }
    }
}

/// Renders pair `index` of the world `cfg` (the size must be valid, see [`SyntheticConfig::validate`]).
pub fn render_raw(cfg: &SyntheticConfig, index: usize) -> RawPair {
    render_raw_with_baseline(cfg, index, BASELINE)
}

/// [`render_raw`] with the right camera at `baseline` metres instead of the KITTI rig's: the same
/// scene and noise, every disparity scaled by `baseline / BASELINE`.
pub fn render_raw_with_baseline(cfg: &SyntheticConfig, index: usize, baseline: f64) -> RawPair {
    let mut rng = Rng::for_item(cfg.seed, index as u64);
    let scene = scene::random_scene(&mut rng);
    let k = kitti_intrinsics(cfg.width, cfg.height);
    let (w, h) = (cfg.width.max(1) as usize, cfg.height.max(1) as usize);
    let mut left = render::render_view(&scene, &k, 0.0, w, h);
    let mut right = render::render_view(&scene, &k, baseline, w, h);
    apply_photometric(&mut left.rgb, &mut rng);
    apply_photometric(&mut right.rgb, &mut rng);
    RawPair { left: left.rgb, right: right.rgb, depth_left: left.depth, depth_right: right.depth, intrinsics: k }
}

/// Renders pair `index` as tensors, with fx (pixels) and the 0.54 m baseline filled in.
pub fn render_pair(cfg: &SyntheticConfig, index: usize) -> StereoPair {
    render_pair_with_baseline(cfg, index, BASELINE)
}

/// [`render_pair`] of a rig whose right camera sits at `baseline` metres.
pub fn render_pair_with_baseline(cfg: &SyntheticConfig, index: usize, baseline: f64) -> StereoPair {
    let raw = render_raw_with_baseline(cfg, index, baseline);
    let (h, w) = (cfg.height, cfg.width);
    StereoPair {
        left: Tensor::from_slice(&raw.left).view([3, h, w]),
        right: Tensor::from_slice(&raw.right).view([3, h, w]),
        depth_left: Some(Tensor::from_slice(&raw.depth_left).view([h, w])),
        depth_right: Some(Tensor::from_slice(&raw.depth_right).view([h, w])),
        fx: raw.intrinsics.fx,
        baseline,
        name: format!("synthetic-seed{}-{index:06}", cfg.seed),
    }
}

/// Seed offset of the stream that draws each pair's baseline, apart from the scene's own stream so
/// the scenes stay those of the fixed rig.
const BASELINE_SEED_OFFSET: u64 = 0x0ba5_e11e;

/// The synthetic world as a [`StereoDataset`]; pairs are rendered on demand (a few ms each).
pub struct SyntheticWorld {
    cfg: SyntheticConfig,
    /// Each pair's baseline is drawn from [this × 0.54 m, 0.54 m]; 1 = the KITTI rig for all.
    baseline_scale_min: f64,
}

impl SyntheticWorld {
    /// A world of `cfg.count` pairs; call [`SyntheticConfig::validate`] first for user input.
    pub fn new(cfg: SyntheticConfig) -> Self {
        Self { cfg, baseline_scale_min: 1.0 }
    }

    /// A world of many rigs: pair `i` is seen by a rig whose baseline is drawn (as a pure function
    /// of the seed and `i`) from [`min` × 0.54 m, 0.54 m], so its disparities shrink by that factor
    /// while the scene, and so each image row's content, stays the same. `min` in (0, 1].
    pub fn with_baseline_scale_min(mut self, min: f64) -> Self {
        self.baseline_scale_min = min;
        self
    }

    /// The baseline in metres of pair `index`.
    pub fn baseline(&self, index: usize) -> f64 {
        if self.baseline_scale_min >= 1.0 {
            return BASELINE;
        }
        let mut rng = Rng::for_item(self.cfg.seed.wrapping_add(BASELINE_SEED_OFFSET), index as u64);
        BASELINE * rng.range(self.baseline_scale_min, 1.0)
    }

    pub fn config(&self) -> &SyntheticConfig {
        &self.cfg
    }

    /// Renders every pair up front (for small evaluation sets reused many times).
    pub fn preload(&self) -> Vec<StereoPair> {
        (0..self.cfg.count).map(|i| render_pair(&self.cfg, i)).collect()
    }
}

impl StereoDataset for SyntheticWorld {
    fn len(&self) -> usize {
        self.cfg.count
    }

    fn get(&self, index: usize) -> Result<StereoPair> {
        self.cfg.validate()?;
        if index >= self.cfg.count {
            bail!("synthetic pair {index} out of range (the world has {} pairs)", self.cfg.count);
        }
        Ok(render_pair_with_baseline(&self.cfg, index, self.baseline(index)))
    }

    fn describe(&self) -> String {
        let rigs = if self.baseline_scale_min < 1.0 {
            format!(", baselines {:.2}–{:.2} m", self.baseline_scale_min * BASELINE, BASELINE)
        } else {
            String::new()
        };
        format!(
            "synthetic world, {} pairs, seed {}, {}x{}{rigs}",
            self.cfg.count, self.cfg.seed, self.cfg.width, self.cfg.height
        )
    }
}

#[cfg(test)]
mod tests;
