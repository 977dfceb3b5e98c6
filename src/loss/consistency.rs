//! Beyond the paper: the left-right disparity consistency loss of Godard et al. 2017 (their
//! L_lr): each view's disparity should equal the other view's disparity at its match,
//! d_l(x) = d_r(x − d_l(x)) and d_r(x) = d_l(x + d_r(x)). It couples the two views' outputs,
//! which Eq. 9 trains separately, and is zero for any pair of maps that agree. Pixels whose match
//! lies outside the other image (the side strips one camera does not see) have nothing to agree
//! with and are left out.
use super::image_pixels;
use crate::model::plan::consistency::outside_other_view;
use crate::warp::{reconstruct, Target};
use tch::{Kind, Tensor};

/// Mean over `disps` (the (left, right) network disparities of each output, any size) of the
/// mean |d − d_other(match)| in pixels of an `h`×`w` image, over both views' pixels whose match
/// is inside the other image; network disparities are in units of a `disparity_width` image.
pub fn lr_consistency(disps: &[(Tensor, Tensor)], h: i64, w: i64, disparity_width: i64) -> Tensor {
    let mut total = Tensor::zeros([], (Kind::Float, disps[0].0.device()));
    for (dl, dr) in disps {
        let [pl, pr] = [dl, dr].map(|d| image_pixels(d, h, w, disparity_width));
        let seen = outside_other_view(&Tensor::cat(&[&pl, &pr], 0)).logical_not().to_kind(Kind::Float);
        let gap =
            Tensor::cat(&[&pl - reconstruct(&pr, &pl, Target::Left), &pr - reconstruct(&pl, &pr, Target::Right)], 0);
        total += (gap.abs() * &seen).sum(Kind::Float) / seen.sum(Kind::Float).clamp_min(1.0);
    }
    total / disps.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::depth::pixels_to_disp;

    const W: i64 = 24;

    /// One row of `W` network disparities whose pixel values are `f(x)`.
    fn row(f: impl Fn(i64) -> f64) -> Tensor {
        let px: Vec<f64> = (0..W).map(f).collect();
        Tensor::from_slice(&px).to_kind(Kind::Float).view([1, 1, 1, W]) * pixels_to_disp(1.0, W)
    }

    #[test]
    fn maps_that_agree_cost_nothing_and_a_disagreement_costs_its_size_by_hand() {
        // A near box (6 px) over left x 12..18 on a 2 px background: the right view sees it at
        // x 6..12. The true maps agree except where the box hides the background from the other
        // camera: left x 8..12 match the box at right x 6..10, right x 12..16 the box at left
        // x 14..18, each 4 px off; 2 columns per view match outside the other image.
        let left = row(|x| if (12..18).contains(&x) { 6.0 } else { 2.0 });
        let right = row(|x| if (6..12).contains(&x) { 6.0 } else { 2.0 });
        let truth = lr_consistency(&[(left.shallow_clone(), right.shallow_clone())], 1, W, W).double_value(&[]);
        let by_hand = (8.0 * 4.0) / (2 * (W - 2)) as f64;
        assert!((truth - by_hand).abs() < 1e-4, "{truth} vs {by_hand}");
        // Constant maps: 2 px against 3 px. Every seen pixel of each view is 1 px off.
        let (two, three) = (row(|_| 2.0), row(|_| 3.0));
        let off = lr_consistency(&[(two.shallow_clone(), three.shallow_clone())], 1, W, W).double_value(&[]);
        assert!((off - 1.0).abs() < 1e-5, "{off}");
        let same = lr_consistency(&[(two.shallow_clone(), two)], 1, W, W).double_value(&[]);
        assert!(same.abs() < 1e-6, "{same}");
    }

    #[test]
    fn the_gradient_reaches_both_views() {
        let left = row(|_| 2.0).set_requires_grad(true);
        let right = row(|x| 3.0 + 0.1 * x as f64).set_requires_grad(true);
        let coarse = (left.avg_pool2d([1, 2], [1, 2], [0, 0], false, true, None), right.shallow_clone());
        let loss = lr_consistency(&[(left.shallow_clone(), right.shallow_clone()), coarse], 1, W, W);
        loss.backward();
        for (name, t) in [("left", &left), ("right", &right)] {
            assert!(t.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "no gradient to the {name} view");
        }
    }
}
