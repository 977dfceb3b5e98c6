//! Validation on pairs with ground-truth depth: the 7 standard metrics (depth capped at 80 m),
//! and the best constant prediction (every pixel at the median ground-truth depth) for scale.
use crate::data::StereoDataset;
use crate::eval::metrics::{valid_pairs, DepthMetrics};
use crate::image_io::{resize_bilinear, to_vec_f32};
use crate::model::depth::disp_to_metric_depth;
use crate::model::HNet;
use anyhow::{bail, Result};
use tch::{Device, Tensor};

pub use crate::eval::protocol::{MAX_DEPTH, MIN_DEPTH};

/// Metric depth of the left view `[H, W]` for a pair `[3, H, W]`: the images are resized to the
/// network's input `size` (h, w), and the disparity back to H×W before conversion.
pub fn predict_metric_depth(net: &HNet, device: Device, left: &Tensor, right: &Tensor, fx: f64, baseline: f64, size: (i64, i64)) -> Tensor {
    let w = left.size()[2];
    let (d, _) = net.predict_pair_at(left, right, size, device);
    disp_to_metric_depth(&d, w, fx, baseline, 0.0)
}

/// Mean per-image metrics of `net` (input size `size`) on every pair of `data` that has `depth_left`.
pub fn validate(net: &HNet, device: Device, data: &dyn StereoDataset, size: (i64, i64)) -> Result<DepthMetrics> {
    let mut per_image = Vec::new();
    for i in 0..data.len() {
        let pair = data.get(i)?;
        let Some(gt) = &pair.depth_left else { continue };
        let depth = predict_metric_depth(net, device, &pair.left, &pair.right, pair.fx, pair.baseline, size);
        let (gh, gw) = gt.size2()?;
        let depth = resize_bilinear(&depth, gh, gw);
        let (g, p) = valid_pairs(&to_vec_f32(gt)?, &to_vec_f32(&depth)?, MIN_DEPTH, MAX_DEPTH);
        if let Some(m) = DepthMetrics::compute(&g, &p) {
            per_image.push(m);
        }
    }
    match DepthMetrics::mean(&per_image) {
        Some(m) => Ok(m),
        None => bail!("validation set `{}` has no pixels with ground-truth depth", data.describe()),
    }
}

/// Metrics of predicting the median ground-truth depth of the whole set at every pixel.
pub fn constant_median_baseline(data: &dyn StereoDataset) -> Result<DepthMetrics> {
    let mut gts = Vec::new();
    for i in 0..data.len() {
        if let Some(gt) = data.get(i)?.depth_left {
            let v = to_vec_f32(&gt)?;
            let (g, _) = valid_pairs(&v, &v, MIN_DEPTH, MAX_DEPTH);
            gts.push(g);
        }
    }
    let mut all: Vec<f32> = gts.iter().flatten().copied().collect();
    if all.is_empty() {
        bail!("no ground-truth depth in `{}`", data.describe());
    }
    all.sort_by(f32::total_cmp);
    let median = all[all.len() / 2];
    let per_image: Vec<DepthMetrics> =
        gts.iter().filter_map(|g| DepthMetrics::compute(g, &vec![median; g.len()])).collect();
    DepthMetrics::mean(&per_image).ok_or_else(|| anyhow::anyhow!("no ground truth"))
}
