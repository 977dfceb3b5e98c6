//! Beyond the paper (`hnet-plan`, `model.median_filter`): a k×k median of the read-out on every
//! grid it is refined on. A per-pixel read-out leaves isolated wrong matches (speckles and small
//! blobs), and a refinement step of ±R pixels cannot move them back; classical stereo filters its
//! disparity maps the same way (Hirschmüller 2008, §2.6; OpenCV's SGBM). Pixels closer than k/2 to
//! the border keep their value: there a window would be one-sided, and on the slanted ground at
//! the bottom of a road scene a one-sided median reads too far.
use tch::Tensor;

/// The `k`×`k` median (k odd) of `disp [N, 1, H, W]` at every pixel whose window lies inside the
/// map; the others, and maps smaller than one window, pass through.
pub fn median_filter(disp: &Tensor, k: i64) -> Tensor {
    let (n, _, h, w) = disp.size4().expect("[N, 1, H, W] disparity");
    let r = k / 2;
    if k < 3 || h < k || w < k {
        return disp.shallow_clone();
    }
    // [N, 1, H − 2r, W − 2r, k, k] windows → one median per interior pixel.
    let windows = disp.unfold(2, k, 1).unfold(3, k, 1).reshape([n, 1, h - 2 * r, w - 2 * r, k * k]);
    let inner = windows.median_dim(4, false).0;
    let middle = disp.narrow(2, r, h - 2 * r);
    let rows = Tensor::cat(&[middle.narrow(3, 0, r), inner, middle.narrow(3, w - r, r)], 3);
    Tensor::cat(&[disp.narrow(2, 0, r), rows, disp.narrow(2, h - r, r)], 2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speckles_disappear_while_edges_and_borders_stay() {
        // A vertical step edge (2 px | 9 px), a wrong pixel on the border row (which the filter
        // must leave alone: its window would be one-sided), and two wrong pixels inside.
        let (h, w) = (8, 12);
        let mut v = vec![2.0f32; h * w];
        for y in 0..h {
            for x in 6..w {
                v[y * w + x] = 9.0;
            }
        }
        v[(h - 1) * w + 3] = 30.0;
        let expected = Tensor::from_slice(&v).view([1, 1, h as i64, w as i64]);
        v[3 * w + 2] = 30.0;
        v[5 * w + 9] = 0.0;
        let noisy = Tensor::from_slice(&v).view([1, 1, h as i64, w as i64]);
        let out = median_filter(&noisy, 3);
        assert_eq!(out.size(), vec![1, 1, h as i64, w as i64]);
        let diff = (out - expected).abs().max().double_value(&[]);
        assert!(diff < 1e-6, "speckles left, the edge moved or the border changed: max change {diff}");
    }

    #[test]
    fn maps_smaller_than_a_window_pass_through() {
        let t = Tensor::from_slice(&[1.0f32, 5.0, 2.0, 7.0]).view([1, 1, 2, 2]);
        assert!(median_filter(&t, 3).equal(&t));
    }
}
