//! monodepth2's post-processing (Godard et al., CVPR 2017, §4), for a stereo network: the pair is
//! predicted a second time mirrored, where the mirrored right image is the left view of the
//! mirrored scene, so the second pass's right-view disparity, mirrored back, is another estimate
//! of the left view's. Near the image sides each estimate has the artefacts of the side where its
//! input lacked context; the blend takes the other one there and their mean elsewhere.
use anyhow::Result;
use tch::{Kind, Tensor};

/// The post-processed left-view disparity of a pair `[3, H, W]`, from `predict_pair(left, right)
/// → (left view's, right view's disparity)`, run on the pair and on its mirror image.
pub fn post_processed_left(
    left: &Tensor,
    right: &Tensor,
    predict_pair: impl Fn(&Tensor, &Tensor) -> Result<(Tensor, Tensor)>,
) -> Result<Tensor> {
    let (d, _) = predict_pair(left, right)?;
    let (_, mirrored) = predict_pair(&right.flip([2]), &left.flip([2]))?;
    let w = mirrored.dim() as i64 - 1;
    Ok(blend_with_mirrored(&d, &mirrored.flip([w])))
}

/// Blends the left view's disparity `d [H, W]` with `d_mirrored [H, W]` (the second estimate,
/// already mirrored back): `d_mirrored` in the first 5 % of the columns, `d` in the last 5 %, a
/// linear ramp over the next 5 % on each side, and the mean of both in between.
pub fn blend_with_mirrored(d: &Tensor, d_mirrored: &Tensor) -> Tensor {
    let w = d.size()[d.dim() - 1];
    let x = Tensor::linspace(0.0, 1.0, w, (Kind::Float, d.device()));
    let left_ramp = (((x - 0.05) * 20.0).clamp(0.0, 1.0) * -1.0) + 1.0; // 1 at the left side → 0
    let right_ramp = left_ramp.flip([0]);
    let mean = (d + d_mirrored) * 0.5;
    &right_ramp * d + &left_ramp * d_mirrored + (-(&left_ramp) - &right_ramp + 1.0) * mean
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn the_second_estimate_is_the_mirrored_pairs_right_view_mirrored_back() {
        // A stand-in network that reads each view's disparity off its image's first channel: the
        // left view's is a lopsided ramp, the right view's another map. Post-processing must
        // then give the ramp back everywhere; taking the mirrored pair's left-view output, or
        // not mirroring it back, would not.
        let (h, w) = (3, 40);
        let ramp = Tensor::arange(w, (Kind::Float, Device::Cpu))
            .square()
            .view([1, 1, w])
            .expand([3, h, w], false)
            .contiguous();
        let other = Tensor::full([3, h, w], 7.0, (Kind::Float, Device::Cpu));
        let read = |l: &Tensor, r: &Tensor| Ok((l.get(0), r.get(0)));
        let d = post_processed_left(&ramp, &other, read).unwrap();
        let err = (d - ramp.get(0)).abs().max().double_value(&[]);
        assert!(err < 1e-4, "post-processing moved the left view's disparity by up to {err}");
    }

    #[test]
    fn each_side_takes_the_estimate_that_saw_it_and_the_middle_their_mean() {
        let (h, w) = (2, 101);
        let d = Tensor::full([h, w], 2.0, (Kind::Float, Device::Cpu));
        let mirrored = Tensor::full([h, w], 4.0, (Kind::Float, Device::Cpu));
        let b = blend_with_mirrored(&d, &mirrored);
        let at = |x: i64| b.double_value(&[1, x]);
        // Columns at x/100 of the width: ≤ 5 % the mirrored estimate, ≥ 95 % the direct one.
        assert!((at(0) - 4.0).abs() < 1e-6 && (at(5) - 4.0).abs() < 1e-6, "left side {} {}", at(0), at(5));
        assert!((at(100) - 2.0).abs() < 1e-6 && (at(95) - 2.0).abs() < 1e-6, "right side {} {}", at(100), at(95));
        // From 10 % on, the mean; at 7 %, 0.6 of the mirrored estimate and 0.4 of the mean.
        assert!((at(50) - 3.0).abs() < 1e-6 && (at(10) - 3.0).abs() < 1e-6, "middle {} {}", at(50), at(10));
        assert!((at(7) - 3.6).abs() < 1e-4, "on the ramp {}", at(7));
    }
}
