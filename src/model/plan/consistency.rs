//! Beyond the paper (`hnet-plan`, `model.lr_check`): the left-right consistency check, as
//! semi-global matching treats occlusions and mismatches (Hirschmüller 2008, §2.5–2.6). A left
//! pixel's disparity d is kept when the right view's disparity at its match x − d agrees within a
//! threshold; otherwise (a pixel the right camera does not see, the halo that a near object's
//! disparity spreads onto the background beside it, a wrong match) it takes the smaller of the
//! nearest kept disparities to its left and right on the row: the background's, since whatever one
//! camera cannot see lies behind its neighbours. The right view is checked the same way.
use crate::warp::{reconstruct, Target};
use tch::{Kind, Tensor};

/// `disp_px [2B, 1, H, W]` in pixels of this grid (left views first); pixels that fail the check
/// by more than `threshold` pixels, or whose match lies outside the other image, are filled.
pub fn fill_inconsistent(disp_px: &Tensor, threshold: f64) -> Tensor {
    // The fill takes the smaller of both neighbours on the row, which a mirror does not change, so
    // both views fill alike.
    fill_row_gaps(disp_px, &consistent(disp_px, threshold))
}

/// Which pixels of `disp_px [2B, 1, H, W]` (pixels, left views first) pass the check: their
/// match lies inside the other view and reads a disparity within `threshold` of their own.
pub fn consistent(disp_px: &Tensor, threshold: f64) -> Tensor {
    left_right_gap(disp_px).abs().le(threshold).logical_and(&outside_other_view(disp_px).logical_not())
}

/// Each pixel's gap d − d_other(match) to the other view's disparity at its match (x − d in a
/// left view, x + d in a right one), in pixels of `disp_px [2B, 1, H, W]` (left views first):
/// near zero where the views agree, positive where a pixel reads nearer than what its match sees
/// (a halo, or a pixel the other camera does not see behind a nearer surface).
pub fn left_right_gap(disp_px: &Tensor) -> Tensor {
    let b = disp_px.size()[0] / 2;
    let (left, right) = (disp_px.narrow(0, 0, b), disp_px.narrow(0, b, b));
    // Mirrored, a right view is a left view of the mirrored scene (its pixels at x match x + d).
    let mirrored = |t: &Tensor| t.flip([3]);
    let gap_of_left_view = |own: &Tensor, other: &Tensor| own - reconstruct(other, own, Target::Left);
    let l = gap_of_left_view(&left, &right);
    let r = mirrored(&gap_of_left_view(&mirrored(&right), &mirrored(&left)));
    Tensor::cat(&[l, r], 0)
}

/// Which pixels of `disp_px [2B, 1, H, W]` (pixels, left views first) have their match outside
/// the other view (x − d < 0 in a left view, x + d > W − 1 in a right one): the side strips one
/// camera does not see, which the check can never keep.
pub fn outside_other_view(disp_px: &Tensor) -> Tensor {
    let (b, w) = (disp_px.size()[0] / 2, disp_px.size()[3]);
    let x = Tensor::arange(w, (Kind::Float, disp_px.device())).view([1, 1, 1, w]);
    let left = (&x - disp_px.narrow(0, 0, b)).lt(0.0);
    let right = (x + disp_px.narrow(0, b, b)).gt((w - 1) as f64);
    Tensor::cat(&[left, right], 0)
}

/// Each pixel not `kept` takes the smaller of the nearest kept values to its left and right on
/// its row (the one that exists, at a row's ends); rows with nothing kept stay as they are.
fn fill_row_gaps(disp: &Tensor, kept: &Tensor) -> Tensor {
    // The nearest kept value at or before each column: a running maximum of kept column indices.
    let nearest_before = |d: &Tensor, k: &Tensor| {
        let w = d.size()[3];
        let x = Tensor::arange(w, (Kind::Int64, d.device())).view([1, 1, 1, w]).expand_as(d);
        let index = x.where_self(k, &x.full_like(-1)).cummax(3).0;
        d.gather(3, &index.clamp_min(0), false).where_self(&index.ge(0), &d.full_like(f64::INFINITY))
    };
    let before = nearest_before(disp, kept);
    let after = nearest_before(&disp.flip([3]), &kept.flip([3])).flip([3]);
    let fill = before.minimum(&after);
    let fill = fill.where_self(&fill.isfinite(), disp);
    disp.where_self(kept, &fill)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn a_halo_and_the_unseen_edge_take_the_background_while_consistent_pixels_stay() {
        // One row, 24 px: background at 2 px, a near box at 6 px over left x 12..18. In the right
        // view the box sits 6 px further left (x 6..12), and the background it hides in the left
        // view (right x 12..15, pixels only the right camera sees) reads 2 px.
        let w = 24;
        let row = |f: &dyn Fn(i64) -> f64| {
            Tensor::from_slice(&(0..w).map(f).collect::<Vec<f64>>()).to_kind(Kind::Float).view([1, 1, 1, w])
        };
        let true_left = row(&|x| if (12..18).contains(&x) { 6.0 } else { 2.0 });
        let true_right = row(&|x| if (6..12).contains(&x) { 6.0 } else { 2.0 });
        // The network's right map spreads the box 2 px onto the background it hides on the left
        // (x 12, 13), so the right view has to be filled too.
        let right = row(&|x| if (6..14).contains(&x) { 6.0 } else { 2.0 });
        // The network's left map: the box's disparity spread 3 px onto the background (x 9..12),
        // and the left edge (x 0, 1), whose matches lie outside the right image, read too far.
        let left = row(&|x| match x {
            0 => 0.0,
            1 => 0.5,
            9..=17 => 6.0,
            _ => 2.0,
        });
        let filled = fill_inconsistent(&Tensor::cat(&[left, right], 0), 1.0);
        let err = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
        // Left view: the halo and the edge are fixed, nothing else moves.
        assert!(err(&filled.get(0), &true_left.get(0)) < 1e-6, "left view after the check: {:?}", filled.get(0));
        // Right view: its halo (x 12, 13) lands on the left view's background at x 18, 19 and is
        // filled with the background's 2 px; nothing else moves.
        assert!(err(&filled.get(1), &true_right.get(0)) < 1e-6, "right view after the check: {:?}", filled.get(1));
    }

    #[test]
    fn rows_where_nothing_is_kept_stay_as_they_were() {
        // Disparities that point outside the other image everywhere: no pixel can be kept.
        let w = 8;
        let d = Tensor::full([2, 1, 1, w], 20.0, (Kind::Float, Device::Cpu));
        let filled = fill_inconsistent(&d, 1.0);
        assert!(filled.allclose(&d, 1e-6, 1e-6, false), "{:?}", filled);
    }
}
