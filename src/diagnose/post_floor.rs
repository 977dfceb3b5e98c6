//! What the stages without trained weights do to a perfect network: `hnet-plan`'s
//! post-processing (`model/plan/post.rs`) started from the true disparity of both views, scored
//! as validation scores (depth capped at 80 m). Matching image windows moves even true
//! disparities to where the windows agree best, so this is what a network that read the truth
//! exactly would score with the full inference: the floor a better network approaches (a wrong
//! start can land nearer by chance, pixel by pixel). The network's own full inference is beside it.
use crate::config::ModelConfig;
use crate::data::{StereoDataset, StereoPair};
use crate::eval::metrics::{valid_pairs, DepthMetrics};
use crate::image_io::to_vec_f32;
use crate::inference::LoadedModel;
use crate::model::plan::padding::SidePadding;
use crate::model::plan::post::post_process;
use crate::train::validate::{validate_with, MAX_DEPTH, MIN_DEPTH};
use anyhow::{bail, Result};
use serde::Serialize;
use tch::{Device, Tensor};

/// The floor and the network's full inference, averaged over pairs as validation averages.
#[derive(Debug, Clone, Serialize)]
pub struct PostFloor {
    pub pairs: usize,
    /// The post-processing started from the true disparity.
    pub from_truth: DepthMetrics,
    /// The network's own full inference.
    pub full_inference: DepthMetrics,
}

/// [`PostFloor`] on every pair of `data` with both views' depth, at the model's input size; `None`
/// when the model's stages have no post-processing (another variant, or `--network-only`).
pub fn post_floor(model: &LoadedModel, data: &dyn StereoDataset) -> Result<Option<PostFloor>> {
    let device = model.vs.device();
    let Some((pairs, from_truth)) = truth_floor(&model.net.cfg, data, device)? else { return Ok(None) };
    let size = (model.meta.height, model.meta.width);
    let full_inference = validate_with(&model.net, &model.net.cfg, device, data, size)?;
    Ok(Some(PostFloor { pairs, from_truth, full_inference }))
}

/// The mean metrics of `cfg`'s post-processing started from the true disparity of every pair of
/// `data` with both views' depth (pairs at the size the stages are set for), and how many pairs
/// that was; `None` when `cfg` has no post-processing.
pub fn truth_floor(
    cfg: &ModelConfig,
    data: &dyn StereoDataset,
    device: Device,
) -> Result<Option<(usize, DepthMetrics)>> {
    if !cfg.plan.as_ref().is_some_and(|p| p.has_post_processing()) {
        return Ok(None);
    }
    let mut per_image = Vec::new();
    for i in 0..data.len() {
        if let Some(m) = truth_post_processed(&data.get(i)?, cfg, device)? {
            per_image.push(m);
        }
    }
    match DepthMetrics::mean(&per_image) {
        Some(m) => Ok(Some((per_image.len(), m))),
        None => bail!("`{}` has no pairs with both views' ground-truth depth", data.describe()),
    }
}

/// The metrics of `cfg`'s post-processing run on `pair`'s true disparities (fx·B / depth; unknown
/// depth as disparity 0, infinitely far); `None` when the pair lacks a view's depth or `cfg` has
/// no plan. The pair must be at the size the stages are set for (the model's input size).
pub fn truth_post_processed(pair: &StereoPair, cfg: &ModelConfig, device: Device) -> Result<Option<DepthMetrics>> {
    let (Some(plan), Some(gt_left), Some(gt_right)) = (&cfg.plan, &pair.depth_left, &pair.depth_right) else {
        return Ok(None);
    };
    let fb = pair.fx * pair.baseline;
    let disparity = |depth: &Tensor| pair.disparity_px(depth).unsqueeze(0);
    let w = pair.left.size()[2];
    let sides = SidePadding { pad: cfg.side_padding, image_w: w };
    let images = sides.apply(&Tensor::stack(&[&pair.left, &pair.right], 0).to_device(device));
    let truth = sides.apply(&Tensor::stack(&[disparity(gt_left), disparity(gt_right)], 0).to_device(device));
    let out = tch::no_grad(|| sides.crop(post_process(&images, &truth, plan, cfg.disparity_band, &sides, 1.0)));
    let depth = out.get(0).get(0).clamp_min(1e-6).reciprocal() * fb;
    let (g, p) = valid_pairs(&to_vec_f32(gt_left)?, &to_vec_f32(&depth)?, MIN_DEPTH, MAX_DEPTH);
    Ok(DepthMetrics::compute(&g, &p))
}

impl PostFloor {
    /// The lines `hnet diagnose` prints.
    pub fn report(&self) -> String {
        format!(
            "post-processing from the true disparity ({} pairs): abs_rel {:.4}, δ<1.25 {:.3}, what a network that read the truth exactly scores with the full inference; this network's full inference: abs_rel {:.4}, δ<1.25 {:.3}\n",
            self.pairs, self.from_truth.abs_rel, self.from_truth.a1, self.full_inference.abs_rel, self.full_inference.a1
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Variant;
    use tch::Kind;

    /// Random texture seen by a rig whose right view sees every pixel `shift` px further left, and
    /// ground truth that says the disparity is `truth` px everywhere (fx·B = 100).
    fn pair(shift: i64, truth: f64) -> StereoPair {
        tch::manual_seed(3);
        let (h, w) = (32, 96);
        let wide = Tensor::rand([3, h, w + shift], (Kind::Float, Device::Cpu));
        let depth = Tensor::full([h, w], 100.0 / truth, (Kind::Float, Device::Cpu));
        StereoPair {
            left: wide.narrow(2, 0, w),
            right: wide.narrow(2, shift, w),
            depth_left: Some(depth.shallow_clone()),
            depth_right: Some(depth),
            fx: 100.0,
            baseline: 1.0,
            name: "textured".into(),
        }
    }

    #[test]
    fn the_truth_stays_where_the_windows_agree_with_it_and_moves_where_they_do_not() {
        let cfg = ModelConfig::preset(Variant::HnetPlan);
        // Every window matches best at the true 5 px: the stages keep it (the left strip whose
        // match falls outside the right image is filled with the same 5 px).
        let kept = truth_post_processed(&pair(5, 5.0), &cfg, Device::Cpu).unwrap().unwrap();
        assert!(kept.abs_rel < 0.01, "abs_rel {} from a truth the images confirm", kept.abs_rel);
        // The images say 6 px where the ground truth says 5: the image-window stages move the
        // disparity towards 6 px (16.7 m where the truth is 20 m, abs_rel 0.17 at 6 px), so the
        // score is theirs.
        let moved = truth_post_processed(&pair(6, 5.0), &cfg, Device::Cpu).unwrap().unwrap();
        assert!(moved.abs_rel > 0.1, "abs_rel {} where the windows match 1 px away", moved.abs_rel);
        // Without a plan there is nothing to post-process.
        let paper = ModelConfig::preset(Variant::Hnet);
        assert!(truth_post_processed(&pair(5, 5.0), &paper, Device::Cpu).unwrap().is_none());
    }
}
