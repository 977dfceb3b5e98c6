//! `hnet-plan`'s post-processing: the stages without trained weights that may follow the network
//! at inference (docs/hnet-plan.md), as semi-global matching follows a learned cost.
use super::band::band_pixels;
use super::consistency::fill_inconsistent;
use super::median::median_filter;
use super::occlusion::fill_border_occlusions;
use super::padding::SidePadding;
use super::refine::{propagate_on_images, refine_on_images};
use super::window::horizontal_texture;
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
        let network = px.shallow_clone();
        px = time("propagation", || {
            propagate_on_images(x, &px, patch, &stages.propagation_jumps, stages.propagation_rounds)
        });
        px = time("refinement", || clean(refine_on_images(x, &px, radius, patch)));
        if stages.window_min_texture > 0.0 {
            // Windows without horizontal texture match every shift alike: the network's stands.
            let flat = horizontal_texture(x, patch).lt(stages.window_min_texture);
            px = network.where_self(&flat, &px);
        }
    }
    if stages.lr_check > 0.0 {
        px = time("left-right check", || {
            clean(sides.on_real_columns(&px, |real| fill_inconsistent(real, stages.lr_check)))
        });
    }
    px * unit
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::{ModelConfig, Variant};
    use tch::{Device, Kind};

    #[test]
    fn windows_without_horizontal_texture_keep_the_network_s_disparity() {
        // A scene 3 px away: random texture in its first 27 columns, then faint noise, below the
        // threshold but enough for image windows to match it by chance. The network reads 1 px.
        tch::manual_seed(5);
        let (h, w, o) = (8, 48, (Kind::Float, Device::Cpu));
        let textured = Tensor::rand([1, 1, h, 27], o);
        let flat = Tensor::rand([1, 1, h, w + 3 - 27], o) * 0.08 + 0.5;
        let wide = Tensor::cat(&[textured, flat], 3).expand([1, 3, h, w + 3], false);
        let x = Tensor::cat(&[wide.narrow(3, 0, w), wide.narrow(3, 3, w)], 0);
        let network = Tensor::ones([2, 1, h, w], o);
        let preset = ModelConfig::preset(Variant::HnetPlan).plan.expect("hnet-plan has a plan");
        let ungated = PlanConfig { lr_check: 0.0, median_filter: 0, border_fill: false, ..preset };
        let gated = PlanConfig { window_min_texture: 0.03, ..ungated.clone() };
        let sides = SidePadding { pad: 0, image_w: w };
        let run = |stages: &PlanConfig| post_process(&x, &network, stages, 0.2, &sides, 1.0);
        let (free, kept) = (run(&ungated), run(&gated));
        // The flat part starts at column 27 of the left view and 24 of the right; a 5-pixel window
        // of central differences is flat from 3 columns on.
        let flat_columns = |view: i64| kept.get(view).narrow(2, if view == 0 { 30 } else { 27 }, 10);
        for view in 0..2 {
            assert!(flat_columns(view).eq(1.0).all().int64_value(&[]) == 1, "view {view}: the flat windows moved");
            let textured = |d: &Tensor| d.get(view).narrow(2, 4, 16);
            assert!(textured(&kept).equal(&textured(&free)), "view {view}: the gate changed textured pixels");
            assert!((textured(&kept) - 3.0).abs().max().double_value(&[]) < 0.5, "view {view}: no match found");
        }
        let moved = (free.get(0).narrow(2, 30, 10) - 1.0).abs().max().double_value(&[]);
        assert!(moved > 0.5, "without the gate the chance matches move the faint noise's pixels ({moved})");
    }
}
