//! Evaluation: the 7 standard depth metrics and the community's protocols.
use anyhow::Result;
use tch::Tensor;

pub mod cityscapes;
pub mod disparity;
pub mod disparity_gt;
pub mod kitti;
pub mod metrics;
pub mod post_process;
pub mod protocol;

/// Anything that turns a rectified pair into the network's disparity (1/D in the 0.1-baseline
/// convention of [`crate::model::depth`]). A trained H-Net implements it; tests use stand-ins.
pub trait DisparityPredictor {
    /// `left`, `right`: `[3, H, W]` in [0, 1], any size. Returns the left view's disparity `[h, w]`
    /// at whatever size the predictor works at; the evaluation resizes it (bilinear) to the ground
    /// truth's.
    fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor>;
}
