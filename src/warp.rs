//! View synthesis (§3.4): reconstructs one view of a rectified pair by bilinear sampling of the
//! other along the epipolar line (the same row), driven by a per-pixel disparity in pixels
//! (a spatial-transformer sampler, Jaderberg et al. 2015), with border padding.
use tch::{Kind, Tensor};

/// Which view is reconstructed: the left from the right image (`x_r = x_l − d`) or the right from
/// the left image (`x_l = x_r + d`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    Left,
    Right,
}

impl Target {
    /// Where a target pixel samples the source, in units of its disparity: the left view sees
    /// the right one at x − d, the right view the left one at x + d.
    pub fn shift_sign(self) -> f64 {
        match self {
            Target::Left => -1.0,
            Target::Right => 1.0,
        }
    }
}

/// Samples `source [B, C, H, W]` at `(x ∓ disp_px, y)` for every target pixel; `disp_px [B, 1, H, W]`.
/// Differentiable with respect to both the image and the disparity.
pub fn reconstruct(source: &Tensor, disp_px: &Tensor, target: Target) -> Tensor {
    let (b, _, h, w) = source.size4().expect("[B, C, H, W] image");
    let opts = (Kind::Float, source.device());
    // Pixel centres in normalised coordinates (align_corners = false).
    let xs = (Tensor::arange(w, opts) + 0.5) * (2.0 / w as f64) - 1.0;
    let ys = (Tensor::arange(h, opts) + 0.5) * (2.0 / h as f64) - 1.0;
    let base_x = xs.view([1, 1, w]).expand([b, h, w], false);
    let base_y = ys.view([1, h, 1]).expand([b, h, w], false);
    let shift = disp_px.to_kind(Kind::Float).squeeze_dim(1) * (target.shift_sign() * 2.0 / w as f64);
    let grid = Tensor::stack(&[base_x + shift, base_y], 3);
    // interpolation 0 = bilinear, padding 1 = border
    source.grid_sampler_2d(&grid, 0, 1, false)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn ramp_image(h: i64, w: i64) -> Tensor {
        tch::manual_seed(0);
        Tensor::rand([1, 3, h, w], (Kind::Float, Device::Cpu))
    }

    #[test]
    fn constant_integer_disparity_is_an_exact_shift() {
        let img = ramp_image(5, 12);
        let d = Tensor::full([1, 1, 5, 12], 3.0, (Kind::Float, Device::Cpu));
        let left = reconstruct(&img, &d, Target::Left);
        // left(x) = right(x − 3) for x ≥ 3; border padding repeats column 0 before that.
        let expect = img.narrow(3, 0, 9);
        assert!((left.narrow(3, 3, 9) - &expect).abs().max().double_value(&[]) < 1e-5);
        let col0 = img.narrow(3, 0, 1).expand([1, 3, 5, 3], false);
        assert!((left.narrow(3, 0, 3) - col0).abs().max().double_value(&[]) < 1e-5);
        let right = reconstruct(&img, &d, Target::Right);
        assert!((right.narrow(3, 0, 9) - img.narrow(3, 3, 9)).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn fractional_per_pixel_disparity_interpolates_linearly() {
        let img = ramp_image(2, 8);
        // Row 0 shifted by 1.25 px, row 1 by 2.5 px.
        let d = Tensor::from_slice(&[1.25f32, 2.5]).view([1, 1, 2, 1]).expand([1, 1, 2, 8], false).contiguous();
        let out = reconstruct(&img, &d, Target::Left);
        for (row, shift) in [(0i64, 1.25f64), (1, 2.5)] {
            let x = 6i64;
            let src = x as f64 - shift;
            let (x0, f) = (src.floor() as i64, src - src.floor());
            for c in 0..3 {
                let a = img.double_value(&[0, c, row, x0]);
                let b = img.double_value(&[0, c, row, x0 + 1]);
                let got = out.double_value(&[0, c, row, x]);
                assert!((got - (a * (1.0 - f) + b * f)).abs() < 1e-5, "row {row} c {c}");
            }
        }
    }

    #[test]
    fn the_disparity_gradient_is_the_image_slope_at_the_sample() {
        // Each output pixel depends on its own disparity only, and linearly between two columns,
        // so a central difference of ±0.1 px around 2.3 px is the exact derivative: for the left
        // view, −(I[x₀+1] − I[x₀]) summed over channels, with x₀ = ⌊x − d⌋.
        let img = ramp_image(4, 10);
        for target in [Target::Left, Target::Right] {
            let d = Tensor::full([1, 1, 4, 10], 2.3, (Kind::Float, Device::Cpu)).set_requires_grad(true);
            reconstruct(&img, &d, target).sum(Kind::Float).backward();
            let per_pixel =
                |t: &Tensor| reconstruct(&img, t, target).sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
            let numeric = tch::no_grad(|| (per_pixel(&(&d + 0.1)) - per_pixel(&(&d - 0.1))) / 0.2);
            // Columns whose samples stay inside the image (border padding is flat outside).
            let inside = match target {
                Target::Left => (3, 7),
                Target::Right => (0, 7),
            };
            let (g, n) = (d.grad().narrow(3, inside.0, inside.1), numeric.narrow(3, inside.0, inside.1));
            assert!(n.abs().min().double_value(&[]) > 1e-3, "a flat spot would make the check vacuous");
            assert!(
                (&g - &n).abs().max().double_value(&[]) < 1e-3,
                "{target:?}: autograd {g} vs central difference {n}"
            );
        }
    }
}
