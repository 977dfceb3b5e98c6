//! Datasets of rectified stereo pairs. Every source (the synthetic world, KITTI raw, Cityscapes,
//! a folder of pairs) yields [`StereoPair`]s through the [`StereoDataset`] trait, so training and
//! evaluation plug any of them in the same way (`--data synthetic | kitti:ROOT | cityscapes:ROOT | pairs:DIR`).
use anyhow::Result;
use tch::Tensor;

pub mod augmentation;
pub mod cache;
pub mod calib;
pub mod cityscapes;
pub mod kitti;
pub mod pairs;
pub mod spec;
pub mod synthetic;

/// One rectified stereo pair at its stored resolution.
pub struct StereoPair {
    /// Left image `[3, H, W]`, float in [0, 1].
    pub left: Tensor,
    /// Right image `[3, H, W]`, float in [0, 1].
    pub right: Tensor,
    /// Ground-truth metric depth of the left view `[H, W]`, 0 where unknown.
    pub depth_left: Option<Tensor>,
    /// Ground-truth metric depth of the right view `[H, W]`, 0 where unknown.
    pub depth_right: Option<Tensor>,
    /// Horizontal focal length in pixels at this resolution.
    pub fx: f64,
    /// Stereo baseline in metres.
    pub baseline: f64,
    /// A name for messages and output files (e.g. the frame path).
    pub name: String,
}

impl StereoPair {
    /// The true disparity in pixels of `depth` `[H, W]`, one of this pair's depth maps: fx·B / depth,
    /// 0 (infinitely far) where the depth is unknown.
    pub fn disparity_px(&self, depth: &Tensor) -> Tensor {
        (depth.clamp_min(1e-3).reciprocal() * (self.fx * self.baseline)).where_self(&depth.gt(0.0), &depth.zeros_like())
    }
}

/// A finite, indexable collection of stereo pairs.
pub trait StereoDataset: Send + Sync {
    fn len(&self) -> usize;
    fn get(&self, index: usize) -> Result<StereoPair>;
    /// One line for logs, e.g. "synthetic world, 512 pairs, seed 0".
    fn describe(&self) -> String;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Distinct stereo pairs, which is what one training epoch passes over. KITTI's split lists
    /// name most frames twice (an `l` and an `r` line for the same pair); they count once here.
    fn pairs_per_epoch(&self) -> usize {
        self.len()
    }
}

/// Error (or, with `skip`, the indices to skip) for evaluation frames with missing files:
/// `missing[i]` lists frame i's; the error gives the count and the first five paths. `what`
/// names the frames ("test frames", "Cityscapes frames").
pub fn check_missing(what: &str, missing: &[Vec<std::path::PathBuf>], skip: bool) -> Result<Vec<usize>> {
    let bad: Vec<usize> = (0..missing.len()).filter(|&i| !missing[i].is_empty()).collect();
    if bad.is_empty() || skip {
        return Ok(bad);
    }
    let first: Vec<String> =
        bad.iter().flat_map(|&i| missing[i].iter()).take(5).map(|p| format!("  {}", p.display())).collect();
    anyhow::bail!(
        "{} of {} {what} have missing files (pass --skip-missing to evaluate the rest); first missing:\n{}",
        bad.len(),
        missing.len(),
        first.join("\n")
    )
}
