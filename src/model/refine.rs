//! Beyond the paper (`hnet-plan`): refinement of the plan's coarse read-out on a finer grid. For
//! each pixel, the other view's features are sampled at the coarse match shifted by δ = −R … R
//! pixels (bilinear, along the epipolar line), compared with the pixel's own features (cosine), and
//! the disparity moves by the softmax-weighted mean δ: a local cost volume around the estimate, as
//! coarse-to-fine stereo networks refine, which gives sub-pixel steps the 1/4 plan cannot.
use crate::warp::{reconstruct, Target};
use tch::{Kind, Tensor};

/// Sharpness of the softmax over δ applied to cosine similarities in [−1, 1].
pub const SIMILARITY_SCALE: f64 = 10.0;

/// `feats [2B, C, h, w]` (left views first), `disp_px [2B, 1, h, w]` in pixels of this grid;
/// returns the refined disparity in the same units.
pub fn refine(feats: &Tensor, disp_px: &Tensor, radius: i64) -> Tensor {
    let b = feats.size()[0] / 2;
    let unit = |t: &Tensor| t / t.square().sum_dim_intlist(1i64, true, Kind::Float).clamp_min(1e-12).sqrt();
    let f = unit(feats);
    let (fl, fr) = (f.narrow(0, 0, b), f.narrow(0, b, b));
    let (dl, dr) = (disp_px.narrow(0, 0, b), disp_px.narrow(0, b, b));
    let shifts: Vec<f64> = (-radius..=radius).map(|d| d as f64).collect();
    // Left pixels match right ones at x − d; right pixels match left ones at x + d.
    let scores = |own: &Tensor, other: &Tensor, d: &Tensor, target: Target| {
        let s: Vec<Tensor> = shifts.iter().map(|&delta| (own * reconstruct(other, &(d + delta), target)).sum_dim_intlist(1i64, true, Kind::Float)).collect();
        (Tensor::cat(&s, 1) * SIMILARITY_SCALE).softmax(1, Kind::Float)
    };
    let offsets = Tensor::from_slice(&shifts).to_kind(Kind::Float).to_device(feats.device()).view([1, -1, 1, 1]);
    let step = |w: Tensor| (w * &offsets).sum_dim_intlist(1i64, true, Kind::Float);
    let left = &dl + step(scores(&fl, &fr, &dl, Target::Left));
    let right = &dr + step(scores(&fr, &fl, &dr, Target::Right));
    Tensor::cat(&[left, right], 0).clamp_min(0.0)
}

/// Features for refining at full resolution from the images `[2B, 3, H, W]` themselves: each
/// pixel's 3×3 patch with every channel's patch mean removed (27 channels), so that the cosine of
/// [`refine`] is the patches' zero-mean normalised cross-correlation.
pub fn image_patches(images: &Tensor) -> Tensor {
    let (n, c, h, w) = images.size4().expect("[2B, 3, H, W] images");
    let padded = images.pad([1, 1, 1, 1], "replicate", None);
    let patches = padded.im2col([3, 3], [1, 1], [0, 0], [1, 1]).view([n, c, 9, h, w]);
    let centred = &patches - patches.mean_dim(2i64, true, Kind::Float);
    centred.view([n, c * 9, h, w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn refinement_moves_a_coarse_estimate_to_the_true_shift() {
        tch::manual_seed(1);
        let d = 6;
        let wide = Tensor::randn([1, 16, 4, 48 + d], (Kind::Float, Device::Cpu));
        let feats = Tensor::cat(&[wide.narrow(3, 0, 48), wide.narrow(3, d, 48)], 0); // left x ↔ right x − 6
        let coarse = Tensor::full([2, 1, 4, 48], 4.0, (Kind::Float, Device::Cpu)); // 2 px off
        let fine = refine(&feats, &coarse, 3);
        let left = fine.get(0).narrow(2, 8, 40);
        let right = fine.get(1).narrow(2, 0, 40);
        for t in [left, right] {
            let err = (t - d as f64).abs().mean(Kind::Float).double_value(&[]);
            assert!(err < 0.3, "mean error {err} px after refinement (2 px before)");
        }
    }

    #[test]
    fn image_patches_refine_a_shift_on_the_image_grid_whatever_the_brightness() {
        tch::manual_seed(3);
        let d = 5;
        let wide = Tensor::rand([1, 3, 8, 64 + d], (Kind::Float, Device::Cpu));
        // The right view is darker and offset: ZNCC of zero-mean patches ignores both.
        let pair = Tensor::cat(&[wide.narrow(3, 0, 64), wide.narrow(3, d, 64) * 0.5 + 0.2], 0); // left x ↔ right x − 5
        let patches = image_patches(&pair);
        assert_eq!(patches.size(), vec![2, 27, 8, 64]);
        let mean = patches.view([2, 3, 9, 8, 64]).mean_dim(2i64, false, Kind::Float).abs().max().double_value(&[]);
        assert!(mean < 1e-5, "patches are not zero-mean: {mean}");
        let mut disp = Tensor::full([2, 1, 8, 64], 3.5, (Kind::Float, Device::Cpu));
        for _ in 0..3 {
            disp = refine(&patches, &disp, 2);
        }
        let err = (disp.get(0).narrow(2, 10, 50) - d as f64).abs().mean(Kind::Float).double_value(&[]);
        assert!(err < 0.3, "mean error {err} px after refining on image patches (1.5 px before)");
    }
}
