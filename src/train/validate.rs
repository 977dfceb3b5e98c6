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

/// One validation pass: the full inference, and the network alone where the network has stages
/// without trained weights after it.
#[derive(Clone, Copy, Debug)]
pub struct Validation {
    pub full: DepthMetrics,
    pub network_only: Option<DepthMetrics>,
}

/// Metric depth of the left view `[H, W]` for a pair `[3, H, W]` through the stages of `stages`
/// (the network's config or [`crate::config::ModelConfig::network_only`]): the images are resized to the
/// network's input `size` (h, w), and the disparity back to H×W before conversion.
#[allow(clippy::too_many_arguments)]
pub fn predict_metric_depth(
    net: &HNet,
    stages: &crate::config::ModelConfig,
    device: Device,
    left: &Tensor,
    right: &Tensor,
    fx: f64,
    baseline: f64,
    size: (i64, i64),
) -> Tensor {
    let (h, w) = (left.size()[1], left.size()[2]);
    let (d, _) = net.predict_pair_with(stages, left, right, size, device);
    let d = resize_bilinear(&d, h, w);
    disp_to_metric_depth(&d, w, fx, baseline, 0.0)
}

/// Mean per-image metrics of `net` (input size `size`) on every pair of `data` that has `depth_left`.
pub fn validate(net: &HNet, device: Device, data: &dyn StereoDataset, size: (i64, i64)) -> Result<DepthMetrics> {
    validate_with(net, &net.cfg, device, data, size)
}

/// [`validate`] with the stages of `stages`.
pub fn validate_with(
    net: &HNet,
    stages: &crate::config::ModelConfig,
    device: Device,
    data: &dyn StereoDataset,
    size: (i64, i64),
) -> Result<DepthMetrics> {
    let mut per_image = Vec::new();
    for i in 0..data.len() {
        let pair = data.get(i)?;
        let Some(gt) = &pair.depth_left else { continue };
        let depth = predict_metric_depth(net, stages, device, &pair.left, &pair.right, pair.fx, pair.baseline, size);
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
    let all: Vec<f32> = gts.iter().flatten().copied().collect();
    if all.is_empty() {
        bail!("no ground-truth depth in `{}`", data.describe());
    }
    let median = crate::eval::protocol::median(&all) as f32;
    let per_image: Vec<DepthMetrics> =
        gts.iter().filter_map(|g| DepthMetrics::compute(g, &vec![median; g.len()])).collect();
    DepthMetrics::mean(&per_image).ok_or_else(|| anyhow::anyhow!("no ground truth"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ModelConfig, Variant};
    use crate::data::StereoPair;
    use tch::{nn, Kind};

    /// Pairs with patterned images and the ground-truth depths given (`[H, W]` as values).
    struct InMemory(Vec<(Vec<f32>, i64, i64)>);
    impl StereoDataset for InMemory {
        fn len(&self) -> usize {
            self.0.len()
        }
        fn get(&self, i: usize) -> Result<StereoPair> {
            let (gt, h, w) = &self.0[i];
            let img = |k: f64| {
                ((Tensor::arange(3 * 64 * 96, (Kind::Float, Device::Cpu)) * (0.37 + 0.01 * (i as f64 + k))).sin() + 1.0)
                    .view([3, 64, 96])
                    / 2.0
            };
            let depth = Tensor::from_slice(gt).view([*h, *w]);
            Ok(StereoPair {
                left: img(0.0),
                right: img(0.5),
                depth_left: Some(depth),
                depth_right: None,
                fx: 55.7,
                baseline: 0.54,
                name: format!("{i}"),
            })
        }
        fn describe(&self) -> String {
            "in memory".into()
        }
    }

    #[test]
    fn the_constant_baseline_predicts_the_median_of_all_ground_truth() {
        // 1,000 pixels at 10 m and 5,000 at 20 m (and unknown zeros): the median is 20 m, so the
        // first image's abs_rel is |20 − 10| / 10 = 1 and the second's 0; their mean 0.5.
        let at = |v: f32, n: usize| vec![v; n];
        let near = [at(10.0, 1000), at(0.0, 144)].concat();
        let far = [at(20.0, 5000), at(0.0, 148)].concat();
        let data = InMemory(vec![(near, 8, 143), (far, 18, 286)]);
        let m = constant_median_baseline(&data).unwrap();
        assert!((m.abs_rel - 0.5).abs() < 1e-6, "abs_rel {}", m.abs_rel);
        assert!((m.a1 - 0.5).abs() < 1e-6, "δ<1.25 {}", m.a1);
    }

    #[test]
    fn validation_is_the_mean_over_images_of_each_images_abs_rel() {
        // Ground truth = the network's own prediction × 1.25 on the left half and × 0.8 on the
        // right, 0 (unknown) on a top band: every valid pixel has |p − g| / g of 0.2 or 0.25.
        tch::manual_seed(3);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = HNet::new(&vs.root(), &ModelConfig::preset(Variant::Backbone));
        let size = (64, 96);
        let unknown = InMemory(vec![(vec![0.0; 64 * 96], 64, 96); 2]);
        let mut pairs = Vec::new();
        let mut by_hand = 0.0;
        for i in 0..2 {
            let p = unknown.get(i).unwrap();
            let pred = predict_metric_depth(&net, &net.cfg, Device::Cpu, &p.left, &p.right, p.fx, p.baseline, size)
                .clamp(MIN_DEPTH as f64, MAX_DEPTH as f64);
            // Different splits and bands per image, so a mean over all pixels would differ.
            let (split, band) = [(40, 8), (70, 30)][i];
            let gt = Tensor::cat(&[pred.narrow(1, 0, split) * 1.25, pred.narrow(1, split, 96 - split) * 0.8], 1);
            let _ = gt.narrow(0, 0, band).fill_(0.0);
            let valid = gt.gt(MIN_DEPTH as f64).logical_and(&gt.lt(MAX_DEPTH as f64));
            let rel = (&pred - &gt).abs() / gt.clamp_min(1e-6);
            by_hand += rel.masked_select(&valid).mean(Kind::Double).double_value(&[]) / 2.0;
            pairs.push((crate::image_io::to_vec_f32(&gt).unwrap(), 64, 96));
        }
        let m = validate(&net, Device::Cpu, &InMemory(pairs), size).unwrap();
        assert!(by_hand > 0.2 && by_hand < 0.25);
        assert!((m.abs_rel - by_hand).abs() < 1e-4, "validate {} vs by hand {by_hand}", m.abs_rel);
    }
}
