//! Beyond the paper (`hnet-plan`): the border strips that the other camera does not see. A left
//! pixel at x whose true disparity exceeds x matches a right pixel outside the image, so a
//! band-limited plan can only offer it disparities up to x: a near object or the road at the left
//! edge reads as far away. Such pixels take the disparity of their neighbour on the inner side
//! while that neighbour's match would also fall outside, as SGBM fills its invalid pixels from
//! their neighbours (and symmetrically for the right view at its right edge).
use tch::Tensor;

/// `disp_px [2B, 1, h, w]` in pixels of this grid (left views first); `d_max` is the band's
/// largest disparity on this grid (only the `d_max` columns next to the edge can be filled).
pub fn fill_border_occlusions(disp_px: &Tensor, d_max: i64) -> Tensor {
    let b = disp_px.size()[0] / 2;
    let left = fill_left_edge(&disp_px.narrow(0, 0, b), d_max);
    let right = fill_left_edge(&disp_px.narrow(0, b, b).flip([3]), d_max).flip([3]);
    Tensor::cat(&[left, right], 0)
}

/// Left views: from column `d_max` towards the edge, column x takes its filled right neighbour's
/// disparity when that disparity exceeds x (its match x − d would lie left of column 0).
/// The right view is this with the image mirrored (its pixels at x match x + d).
fn fill_left_edge(disp: &Tensor, d_max: i64) -> Tensor {
    let w = disp.size()[3];
    let last = d_max.min(w - 1);
    // Only the columns 0..=last can change; the rest pass through as one piece.
    let mut cols: Vec<Tensor> = (0..=last).map(|x| disp.narrow(3, x, 1)).collect();
    for x in (0..last).rev() {
        let inner = cols[x as usize + 1].shallow_clone();
        let outside = inner.gt(x as f64);
        cols[x as usize] = inner.where_self(&outside, &cols[x as usize]);
    }
    cols.push(disp.narrow(3, last + 1, w - last - 1));
    Tensor::cat(&cols, 3)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn edge_pixels_without_a_match_take_the_inner_disparity() {
        let w = 12;
        // Left view: a near surface at 5 px, read as d = x at the edge (the band's limit).
        // Right view: the same at its right edge; a second row is far (1 px) and must not change.
        let x = Tensor::arange(w, (Kind::Float, Device::Cpu));
        let near_left = x.clamp_max(5.0);
        let near_right = (-&x + (w - 1) as f64).clamp_max(5.0);
        let far = Tensor::ones([w], (Kind::Float, Device::Cpu));
        let left = Tensor::stack(&[near_left, far.shallow_clone()], 0).view([1, 1, 2, w]);
        let right = Tensor::stack(&[near_right, far.shallow_clone()], 0).view([1, 1, 2, w]);
        let filled = fill_border_occlusions(&Tensor::cat(&[left, right], 0), 6);
        let five = Tensor::full([w], 5.0, (Kind::Float, Device::Cpu));
        for view in 0..2 {
            assert!(
                filled.get(view).get(0).get(0).allclose(&five, 1e-6, 1e-6, false),
                "view {view}: {:?}",
                filled.get(view).get(0).get(0)
            );
            assert!(
                filled.get(view).get(0).get(1).allclose(&far, 1e-6, 1e-6, false),
                "view {view}: the far row changed"
            );
        }
    }
}
