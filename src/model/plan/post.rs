//! `hnet-plan`'s post-processing: the stages without trained weights that may follow the network
//! at inference (docs/hnet-plan.md), as semi-global matching follows a learned cost.
use super::band::band_pixels;
use super::consistency::fill_inconsistent;
use super::median::median_filter;
use super::occlusion::fill_border_occlusions;
use super::padding::SidePadding;
use super::refine::{propagate_on_images, refine_on_images};
use crate::model::config::PlanConfig;
use crate::profile::time;
use tch::Tensor;

/// Post-processing of the full-resolution disparity `disp [2B, 1, H, W]` (network units of `unit`
/// per pixel, padded grid) by the stages without trained weights, as semi-global matching follows a
/// learned cost: edge pixels without a match filled from inside and a median; propagation of
/// good matches and a step on the images' own windows (ZNCC); the left-right check; each
/// followed by the fill and the median (`model/plan/occlusion.rs`, `median.rs`, `refine.rs`,
/// `consistency.rs`).
pub fn post_process(
    x: &Tensor,
    disp: &Tensor,
    stages: &PlanConfig,
    disparity_band: f64,
    sides: &SidePadding,
    unit: f64,
) -> Tensor {
    let fill = |px: Tensor| match (stages.border_fill, band_pixels(disparity_band, sides.real_columns(px.size()[3]).1))
    {
        (true, Some(d_max)) => sides.on_real_columns(&px, |real| fill_border_occlusions(real, d_max)),
        _ => px,
    };
    let clean = |px: Tensor| match stages.median_filter {
        0 => fill(px),
        k => sides.on_real_columns(&fill(px), |real| median_filter(real, k)),
    };
    let mut px = time("post-processing", || clean(disp / unit));
    let (radius, patch) = (stages.refine_radius, stages.refine_image_patch);
    if patch > 0 {
        px = time("propagation", || {
            propagate_on_images(x, &px, patch, &stages.propagation_jumps, stages.propagation_rounds)
        });
        px = time("refinement", || clean(refine_on_images(x, &px, radius, patch)));
    }
    if stages.lr_check > 0.0 {
        px = time("left-right check", || {
            clean(sides.on_real_columns(&px, |real| fill_inconsistent(real, stages.lr_check)))
        });
    }
    px * unit
}
