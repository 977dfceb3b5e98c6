//! RAFT-Stereo's correlation lookup (Lipson et al. 2021), along the rows of a rectified pair:
//! each pixel's learned feature dotted with the other view's at its match moved by −R … R steps,
//! on a pyramid whose level l steps by 2^l pixels over the other view box-filtered across
//! 2^l + 1 columns. That is the all-pairs 1-D correlation volume pooled along the disparity,
//! looked up around the estimate without building the volume.
use super::super::layers::split_views;
use crate::warp::{reconstruct, Target};
use tch::Tensor;

/// Steps −R … R looked up on each level.
pub const RADIUS: i64 = 4;
/// Pyramid levels: level 1 reaches ±2R pixels of the lookup's grid.
pub const LEVELS: i64 = 2;
/// Planes of a lookup: (2R + 1) per level.
pub const PLANES: i64 = LEVELS * (2 * RADIUS + 1);

/// The other view's features on pyramid level `level`: box-filtered across 2^l + 1 columns
/// (level 0: as they are).
fn level_features(feats: &Tensor, level: i64) -> Tensor {
    match level {
        0 => feats.shallow_clone(),
        l => feats.avg_pool2d([1, (1 << l) + 1], [1, 1], [0, 1 << (l - 1)], false, false, None::<i64>),
    }
}

/// `feats [2B, C, h, w]` and `disp_px [2B, 1, h, w]` (pixels of this grid, left views first) →
/// `[2B, PLANES, h, w]`: on level l, step k, ⟨f(x), f'(x ∓ (d + k·2^l))⟩ / √C with f' the other
/// view on that level (the left view looks left, the right view right). Differentiable in the
/// features and the disparity; RAFT-Stereo passes the disparity detached.
pub fn lookup(feats: &Tensor, disp_px: &Tensor) -> Tensor {
    let scale = 1.0 / (feats.size()[1] as f64).sqrt();
    let (fl, fr) = split_views(feats);
    let (dl, dr) = split_views(disp_px);
    let view = |f: &Tensor, other: &Tensor, d: &Tensor, target: Target| {
        let mut planes = Vec::with_capacity(PLANES as usize);
        for level in 0..LEVELS {
            let other = level_features(other, level);
            for k in -RADIUS..=RADIUS {
                let matched = reconstruct(&other, &(d + (k << level) as f64), target);
                planes.push((f * matched).sum_dim_intlist(1, true, None) * scale);
            }
        }
        Tensor::cat(&planes, 1)
    };
    Tensor::cat(&[view(&fl, &fr, &dl, Target::Left), view(&fr, &fl, &dr, Target::Right)], 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn lookup_matches_a_hand_computed_dot_product_on_both_levels() {
        tch::manual_seed(11);
        let o = (Kind::Float, Device::Cpu);
        let (c, h, w) = (3, 2, 20);
        let feats = Tensor::rand([2, c, h, w], o);
        let disp = Tensor::full([2, 1, h, w], 2.0, o);
        let corr = lookup(&feats, &disp);
        assert_eq!(corr.size(), [2, PLANES, h, w]);
        let f = |view: i64, ch: i64, y: i64, x: i64| feats.double_value(&[view, ch, y, x]);
        let s = 1.0 / (c as f64).sqrt();
        // Left pixel (row 1, column 12), level 0, step k = 1: the right view at 12 − (2 + 1) = 9.
        let hand: f64 = (0..c).map(|ch| f(0, ch, 1, 12) * f(1, ch, 1, 9)).sum::<f64>() * s;
        assert!((corr.double_value(&[0, RADIUS + 1, 1, 12]) - hand).abs() < 1e-5);
        // Right pixel (row 0, column 5), level 1, step k = −1: the left view at 5 + (2 − 2) = 5,
        // box-filtered over columns 4 … 6.
        let boxed = |ch: i64| (4..=6).map(|x| f(0, ch, 0, x)).sum::<f64>() / 3.0;
        let hand: f64 = (0..c).map(|ch| f(1, ch, 0, 5) * boxed(ch)).sum::<f64>() * s;
        let plane = (2 * RADIUS + 1) + RADIUS - 1;
        assert!((corr.double_value(&[1, plane, 0, 5]) - hand).abs() < 1e-5);
    }

    #[test]
    fn the_lookup_peaks_at_the_true_shift() {
        // Right view = left shifted by 5 px; from an estimate of 3 px the peak is at k = +2.
        tch::manual_seed(12);
        let o = (Kind::Float, Device::Cpu);
        let wide = Tensor::randn([1, 64, 6, 48 + 5], o);
        let feats = Tensor::cat(&[wide.narrow(3, 0, 48), wide.narrow(3, 5, 48)], 0);
        let corr = lookup(&feats, &Tensor::full([2, 1, 6, 48], 3.0, o));
        let best = corr.narrow(1, 0, 2 * RADIUS + 1).narrow(3, 10, 28).argmax(1, false);
        let share = best.eq(RADIUS + 2).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        assert!(share > 0.99, "only {share:.3} of the pixels peak at k = +2");
    }

    #[test]
    fn the_features_get_a_gradient_from_both_views() {
        let o = (Kind::Float, Device::Cpu);
        let feats = Tensor::rand([2, 4, 3, 16], o).set_requires_grad(true);
        lookup(&feats, &Tensor::full([2, 1, 3, 16], 1.5, o)).sum(Kind::Float).backward();
        let g = feats.grad();
        for view in 0..2 {
            assert!(g.get(view).abs().sum(Kind::Float).double_value(&[]) > 0.0, "view {view} gets no gradient");
        }
    }
}
