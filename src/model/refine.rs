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
}
