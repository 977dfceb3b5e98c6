//! Beyond the paper: an occlusion-aware photometric loss (Wang et al. 2018, "Occlusion aware
//! unsupervised learning of optical flow", their range map). A target pixel that no pixel of the
//! other view lands on, by the other view's own disparity, is hidden from that view: there its
//! true disparity reconstructs it from the occluder, so Eq. 7 would push it towards a wrong
//! match. Those pixels are left out of the photometric error and only Eq. 8's smoothness shapes
//! them, which carries the background's disparity up to the image edge of the occluder.
use crate::warp::Target;
use tch::{Kind, Tensor};

/// Range-map value below which a target pixel counts as hidden from the other view.
const MIN_RANGE: f64 = 0.5;

/// How much of the other view lands on each target pixel: every pixel x of the other view, at
/// `other_px [B, 1, H, W]` pixels of disparity, lands at x ∓ d in the `target` view and spreads a
/// weight of 1 over its two nearest columns (a linear splat). Landings outside the image are lost.
pub fn range_map(other_px: &Tensor, target: Target) -> Tensor {
    let w = other_px.size()[3];
    let x = Tensor::arange(w, (Kind::Float, other_px.device())).view([1, 1, 1, w]);
    // The target samples its source at x + s·d, so a source pixel at x lands at x − s·d.
    let landing = x - other_px.detach() * target.shift_sign();
    let left_column = landing.floor();
    let frac = &landing - &left_column;
    let mut range = other_px.zeros_like();
    for (column, weight) in [(left_column.shallow_clone(), 1.0 - &frac), (left_column + 1.0, frac)] {
        let inside = column.ge(0.0).logical_and(&column.le((w - 1) as f64)).to_kind(Kind::Float);
        let index = column.clamp(0.0, (w - 1) as f64).to_kind(Kind::Int64);
        range = range.scatter_add(3, &index, &(weight * inside));
    }
    range
}

/// 1 where the `target` view's pixel is seen by the other view (its range map reaches
/// [`MIN_RANGE`]), else 0; `other_px` is the other view's disparity in pixels.
pub fn seen_by_other_view(other_px: &Tensor, target: Target) -> Tensor {
    range_map(other_px, target).ge(MIN_RANGE).to_kind(Kind::Float)
}

/// The floor that Eq. 7's per-pixel error is clipped to (`stereo_loss`'s auto-masking minimum):
/// zero where the pixel is hidden, so it adds nothing and gets no gradient, and no limit elsewhere.
pub fn hidden_floor(seen: &Tensor) -> Tensor {
    seen * 1e6
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    const W: i64 = 24;

    fn row(px: &[f64]) -> Tensor {
        Tensor::from_slice(px).to_kind(Kind::Float).view([1, 1, 1, px.len() as i64])
    }

    /// A box at 6 px (columns 10–15 of the left view) in front of a background at 2 px.
    fn box_scene() -> (Tensor, Tensor) {
        let left: Vec<f64> = (0..W).map(|x| if (10..16).contains(&x) { 6.0 } else { 2.0 }).collect();
        // The box sits at columns 4–9 of the right view; the background elsewhere.
        let right: Vec<f64> = (0..W).map(|x| if (4..10).contains(&x) { 6.0 } else { 2.0 }).collect();
        (row(&left), row(&right))
    }

    #[test]
    fn a_constant_disparity_covers_every_pixel_once() {
        let px = Tensor::full([1, 1, 2, W], 3.4, (Kind::Float, Device::Cpu));
        let range = range_map(&px, Target::Left);
        // The right view lands at x + 3.4 in the left one: columns 4 … W−1 get exactly 1, and the
        // strip on the left that the right camera does not see gets nothing beyond column 3.
        let values = Vec::<f64>::try_from(range.view([-1])).unwrap();
        for (i, v) in values.iter().enumerate() {
            let x = i as i64 % W;
            let want = match x {
                0..=2 => 0.0,
                3 => 0.6,
                _ => 1.0,
            };
            assert!((v - want).abs() < 1e-5, "column {x}: range {v}, want {want}");
        }
    }

    #[test]
    fn the_strip_beside_a_box_is_hidden_from_the_other_view() {
        let (left, right) = box_scene();
        // Left view: the background just left of the box (columns 6–9 at 2 px would match right
        // columns 4–7, which the box covers) is hidden, and so are columns 0–1 (outside the right
        // image). Everything else is seen.
        let seen_left = Vec::<f64>::try_from(seen_by_other_view(&right, Target::Left).view([-1])).unwrap();
        let hidden: Vec<usize> = (0..W as usize).filter(|&x| seen_left[x] == 0.0).collect();
        assert_eq!(hidden, vec![0, 1, 6, 7, 8, 9]);
        // Right view: the background just right of the box (right columns 10–13 match left 12–15,
        // the box) is hidden, and the last two columns (outside the left image).
        let seen_right = Vec::<f64>::try_from(seen_by_other_view(&left, Target::Right).view([-1])).unwrap();
        let hidden: Vec<usize> = (0..W as usize).filter(|&x| seen_right[x] == 0.0).collect();
        assert_eq!(hidden, vec![10, 11, 12, 13, 22, 23]);
    }

    #[test]
    fn the_mask_takes_no_gradient() {
        let (_, right) = box_scene();
        let right = right.set_requires_grad(true);
        assert!(!seen_by_other_view(&right, Target::Left).requires_grad());
    }
}
