//! Beyond the paper: the left-right disparity consistency loss of Godard et al. 2017 (their
//! L_lr): each view's disparity should equal the other view's disparity at its match,
//! d_l(x) = d_r(x − d_l(x)) and d_r(x) = d_l(x + d_r(x)). It couples the two views' outputs,
//! which Eq. 9 trains separately, and is zero for any pair of maps that agree. Pixels whose match
//! lies outside the other image (the side strips one camera does not see) have nothing to agree
//! with and are left out.
//!
//! The equality is wrong where the other camera does not see the pixel: there the other view sees
//! a nearer surface, d_other(match) > d. The `visibility` form asks only for what holds at every
//! pixel, d ≤ d_other(match) (a point nearer than what the other camera sees at its match would
//! hide it), so the true maps cost nothing and a halo of the occluder's disparity does. Its
//! gradient moves the pixel alone, not the other view's map at its match: that map is seen by the
//! camera whose pixel it is, and the photometric term holds it there, where a halo's pixels are
//! hidden and the photometric term misleads them.
use super::image_pixels;
use crate::model::plan::consistency::outside_other_view;
use crate::warp::{reconstruct, Target};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// What the left-right term asks of a pixel's disparity d and the other view's at its match
/// (`train.lr_consistency_form`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LrConsistencyForm {
    /// Godard et al.'s |d − d_other(match)|: the views agree.
    #[default]
    Equal,
    /// max(0, d − d_other(match)): no pixel is nearer than what the other camera sees there,
    /// which pixels hidden from the other camera satisfy too; d_other gets no gradient.
    Visibility,
}

/// Mean over `disps` (the (left, right) network disparities of each output, any size) of the
/// mean gap between d and d_other(match) in pixels of an `h`×`w` image, as `form` measures it,
/// over both views' pixels whose match is inside the other image; network disparities are in
/// units of a `disparity_width` image.
pub fn lr_consistency(
    disps: &[(Tensor, Tensor)],
    h: i64,
    w: i64,
    disparity_width: i64,
    form: LrConsistencyForm,
) -> Tensor {
    let mut total = Tensor::zeros([], (Kind::Float, disps[0].0.device()));
    for (dl, dr) in disps {
        let [pl, pr] = [dl, dr].map(|d| image_pixels(d, h, w, disparity_width));
        let seen = outside_other_view(&Tensor::cat(&[&pl, &pr], 0)).logical_not().to_kind(Kind::Float);
        let gap = |other_l: &Tensor, other_r: &Tensor| {
            Tensor::cat(
                &[&pl - reconstruct(other_r, &pl, Target::Left), &pr - reconstruct(other_l, &pr, Target::Right)],
                0,
            )
        };
        let cost = match form {
            LrConsistencyForm::Equal => gap(&pl, &pr).abs(),
            LrConsistencyForm::Visibility => gap(&pl.detach(), &pr.detach()).relu(),
        };
        total += (cost * &seen).sum(Kind::Float) / seen.sum(Kind::Float).clamp_min(1.0);
    }
    total / disps.len() as f64
}

#[cfg(test)]
mod tests {
    use super::LrConsistencyForm::{Equal, Visibility};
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
        let truth = consistency(&left, &right, Equal);
        let by_hand = (8.0 * 4.0) / (2 * (W - 2)) as f64;
        assert!((truth - by_hand).abs() < 1e-4, "{truth} vs {by_hand}");
        // Constant maps: 2 px against 3 px. Every seen pixel of each view is 1 px off.
        let (two, three) = (row(|_| 2.0), row(|_| 3.0));
        let off = consistency(&two, &three, Equal);
        assert!((off - 1.0).abs() < 1e-5, "{off}");
        let same = consistency(&two, &two, Equal);
        assert!(same.abs() < 1e-6, "{same}");
    }

    /// The term of one output's (left, right) maps, in pixels.
    fn consistency(left: &Tensor, right: &Tensor, form: LrConsistencyForm) -> f64 {
        lr_consistency(&[(left.shallow_clone(), right.shallow_clone())], 1, W, W, form).double_value(&[])
    }

    #[test]
    fn the_visibility_form_lets_hidden_pixels_be_and_costs_a_halo_by_hand() {
        // The scene of the test above: the true maps cost nothing, hidden pixels included.
        let left = row(|x| if (12..18).contains(&x) { 6.0 } else { 2.0 });
        let right = row(|x| if (6..12).contains(&x) { 6.0 } else { 2.0 });
        let truth = consistency(&left, &right, Visibility);
        assert!(truth.abs() < 1e-6, "{truth}");
        // A halo: the left view reads the box's 6 px over the 4 hidden pixels x 8..12. Their
        // matches x 2..6 in the right view read the background's 2 px, each 4 px nearer than
        // it. The right view's pixels are unchanged and still cost nothing.
        let halo = row(|x| if (8..18).contains(&x) { 6.0 } else { 2.0 });
        let got = consistency(&halo, &right, Visibility);
        let by_hand = (4.0 * 4.0) / (2 * (W - 2)) as f64;
        assert!((got - by_hand).abs() < 1e-4, "{got} vs {by_hand}");
        // Constant maps, left 2 px and right 3 px: only the right view's pixels are nearer than
        // what the other camera sees at their match, each by 1 px; W − 3 of them are seen, and
        // W − 2 of the left view's.
        let off = consistency(&row(|_| 2.0), &row(|_| 3.0), Visibility);
        let by_hand = (W - 3) as f64 / (2 * W - 5) as f64;
        assert!((off - by_hand).abs() < 1e-5, "{off} vs {by_hand}");
    }

    #[test]
    fn the_gradient_reaches_both_views() {
        let left = row(|_| 2.0).set_requires_grad(true);
        let right = row(|x| 3.0 + 0.1 * x as f64).set_requires_grad(true);
        let coarse = left.avg_pool2d([1, 2], [1, 2], [0, 0], false, true, None);
        let outputs = [(left.shallow_clone(), right.shallow_clone()), (coarse, right.shallow_clone())];
        lr_consistency(&outputs, 1, W, W, Equal).backward();
        for (name, t) in [("left", &left), ("right", &right)] {
            assert!(t.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "no gradient to the {name} view");
        }
    }

    #[test]
    fn the_visibility_form_moves_the_nearer_pixel_alone() {
        // Left 2 px, right 3 px + a slope: only the right view's pixels read nearer than the
        // left view at their match. They move back; the left view, the reference, does not.
        let left = row(|_| 2.0).set_requires_grad(true);
        let right = row(|x| 3.0 + 0.1 * x as f64).set_requires_grad(true);
        lr_consistency(&[(left.shallow_clone(), right.shallow_clone())], 1, W, W, Visibility).backward();
        let grad = |t: &Tensor| t.grad().abs().sum(Kind::Float).double_value(&[]);
        assert!(grad(&right) > 0.0, "the nearer view gets no gradient");
        assert_eq!(grad(&left), 0.0, "the reference view moved");
        assert!(
            right.grad().max().double_value(&[]) > 0.0,
            "a nearer pixel should move back (its gradient is positive)"
        );
    }
}
