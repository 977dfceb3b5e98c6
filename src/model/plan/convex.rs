//! RAFT's convex upsampling (Teed & Deng 2020): each fine pixel of a coarse cell takes a convex
//! combination, by learned softmax weights, of the disparity at the cell's 3×3 coarse
//! neighbourhood (edges replicated), so that disparity edges stay sharp where bilinear
//! upsampling would blend the two sides.
use tch::{Kind, Tensor};

/// Neighbours of a coarse cell: its 3×3 neighbourhood.
pub const NEIGHBOURS: i64 = 9;

/// Channels of the mask for upsampling by `factor`: 9 weights for each of factor² fine pixels.
pub fn mask_channels(factor: i64) -> i64 {
    NEIGHBOURS * factor * factor
}

/// `disp_px [N, 1, h, w]` in pixels of its grid and `mask [N, 9·f², h, w]` (logits) →
/// `[N, 1, f·h, f·w]` in pixels of the fine grid.
pub fn convex_upsample(disp_px: &Tensor, mask: &Tensor, factor: i64) -> Tensor {
    let (n, _, h, w) = disp_px.size4().expect("[N, 1, h, w] disparity");
    let weights = mask.view([n, NEIGHBOURS, factor, factor, h, w]).softmax(1, Kind::Float);
    let padded = (disp_px * factor as f64).pad([1, 1, 1, 1], "replicate", None);
    let neighbours = padded.im2col([3, 3], [1, 1], [0, 0], [1, 1]).view([n, NEIGHBOURS, 1, 1, h, w]);
    // [N, f, f, h, w] → [N, h, f, w, f]: fine row = coarse row · f + sub-row.
    let fine = (weights * neighbours).sum_dim_intlist(1, false, None);
    fine.permute([0, 3, 1, 4, 2]).reshape([n, 1, h * factor, w * factor])
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn one_hot_mask(neighbour: i64, factor: i64, h: i64, w: i64) -> Tensor {
        let o = (Kind::Float, Device::Cpu);
        let mask = Tensor::zeros([1, NEIGHBOURS, factor, factor, h, w], o);
        let _ = mask.narrow(1, neighbour, 1).fill_(50.0);
        mask.view([1, mask_channels(factor), h, w])
    }

    #[test]
    fn a_one_hot_mask_copies_the_chosen_neighbour_scaled_to_fine_pixels() {
        let o = (Kind::Float, Device::Cpu);
        let disp = Tensor::arange(12, o).view([1, 1, 3, 4]);
        // Neighbour 4 is the cell itself: nearest upsampling, ×2.
        let up = convex_upsample(&disp, &one_hot_mask(4, 2, 3, 4), 2);
        assert_eq!(up.size(), [1, 1, 6, 8]);
        assert!((up.double_value(&[0, 0, 3, 5]) - 2.0 * 6.0).abs() < 1e-4, "cell (1, 2) holds 6");
        // Neighbour 5 is the cell to the right (the last column repeats itself).
        let up = convex_upsample(&disp, &one_hot_mask(5, 2, 3, 4), 2);
        assert!((up.double_value(&[0, 0, 2, 2]) - 2.0 * 6.0).abs() < 1e-4, "right of cell (1, 1) holds 6");
        assert!((up.double_value(&[0, 0, 2, 7]) - 2.0 * 7.0).abs() < 1e-4, "the last column repeats");
    }

    #[test]
    fn a_uniform_mask_gives_the_3x3_mean_by_hand() {
        tch::manual_seed(2);
        let o = (Kind::Float, Device::Cpu);
        let disp = Tensor::rand([1, 1, 4, 5], o);
        let up = convex_upsample(&disp, &Tensor::zeros([1, mask_channels(4), 4, 5], o), 4);
        let d = |y: i64, x: i64| disp.double_value(&[0, 0, y.clamp(0, 3), x.clamp(0, 4)]);
        for (y, x) in [(1, 2), (0, 0), (3, 4)] {
            let mean =
                (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (dy, dx))).map(|(dy, dx)| d(y + dy, x + dx)).sum::<f64>()
                    / 9.0;
            let fine = up.double_value(&[0, 0, 4 * y + 1, 4 * x + 3]);
            assert!((fine - 4.0 * mean).abs() < 1e-5, "cell ({y}, {x}): {fine} vs {}", 4.0 * mean);
        }
    }

    #[test]
    fn the_mask_and_the_disparity_get_gradients() {
        let o = (Kind::Float, Device::Cpu);
        let disp = Tensor::rand([2, 1, 3, 3], o).set_requires_grad(true);
        let mask = Tensor::randn([2, mask_channels(2), 3, 3], o).set_requires_grad(true);
        (convex_upsample(&disp, &mask, 2) * Tensor::rand([2, 1, 6, 6], o)).sum(Kind::Float).backward();
        assert!(disp.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
        assert!(mask.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
    }
}
