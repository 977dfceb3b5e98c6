//! Pixels of a repeated pattern (stripes, tiles, checkerboards): where a window matches its own
//! row again at another shift inside the disparity band, Eq. 7's photometric error has a second
//! minimum as deep as the true one, and view synthesis cannot tell the two apart. Training can
//! leave such pixels out of the photometric term (`train.proxy_decides_repeated`) and let the
//! proxy's confident matches teach them. The test is the one `scripts/accuracy.py --breakdown`
//! counts with.
use crate::model::plan::window::horizontal_texture;
use tch::{Kind, Tensor};

/// Side of the window whose self-similarity is measured.
pub const WINDOW: i64 = 9;
/// ZNCC at which a shifted window counts as the same pattern again.
pub const PEAK: f64 = 0.9;
/// ZNCC the self-similarity must fall to first, at a smaller shift: smooth shading matches itself
/// at every small shift, and is not a repeated pattern.
pub const DIP: f64 = 0.3;
/// 5×5 horizontal texture below which a window is flat (`window::horizontal_texture`; images in
/// [0, 1]): a flat window has no pattern to repeat.
pub const FLAT: f64 = 0.006;
/// Shifts compared in one pass.
const SHIFTS_AT_ONCE: i64 = 16;

/// `[N, 1, H, W]` true where the grey image of `images [N, C, H, W]` (in [0, 1]) is textured and
/// its [`WINDOW`]² window matches the same row shifted towards the other view's match by some
/// shift of up to `band_px` pixels (ZNCC ≥ [`PEAK`]), after the ZNCC fell to [`DIP`] or less at a
/// smaller shift. `left_view`: the match lies left (x − d), as for a left view; else right.
pub fn repeated_pattern(images: &Tensor, band_px: i64, left_view: bool) -> Tensor {
    let grey = images.mean_dim(1i64, true, Kind::Float);
    let w = grey.size()[3];
    let band = band_px.clamp(1, w - 1);
    // The row extended by `band` copies of its border column on the side of the match: the row
    // shifted by s is a part of it, and so are its window means.
    let ext = match left_view {
        true => Tensor::cat(&[grey.narrow(3, 0, 1).expand([-1, -1, -1, band], false), grey.shallow_clone()], 3),
        false => Tensor::cat(&[grey.shallow_clone(), grey.narrow(3, w - 1, 1).expand([-1, -1, -1, band], false)], 3),
    };
    let (mean_ext, square_ext) = (window_mean(&ext), window_mean(&ext.square()));
    // Every shift of a row at once, `[N, band + 1, H, W]`, index s = the shift by s.
    let shifts = |t: &Tensor| {
        let all = t.unfold(3, w, 1).squeeze_dim(1).permute([0, 2, 1, 3]);
        match left_view {
            true => all.flip([1]),
            false => all,
        }
    };
    let (ext, mean_ext, square_ext) = (shifts(&ext), shifts(&mean_ext), shifts(&square_ext));
    let (mean_a, var_a) = (mean_ext.narrow(1, 0, 1), square_ext.narrow(1, 0, 1) - mean_ext.narrow(1, 0, 1).square());
    let mut lowest = grey.ones_like();
    let mut second_peak = grey.zeros_like().to_kind(Kind::Bool);
    // In chunks of shifts, which bounds the memory the products take.
    for first in (1..=band).step_by(SHIFTS_AT_ONCE as usize) {
        let n = SHIFTS_AT_ONCE.min(band + 1 - first);
        let mean_b = mean_ext.narrow(1, first, n);
        let cov = window_mean(&(&grey * ext.narrow(1, first, n))) - &mean_a * &mean_b;
        let var_b = square_ext.narrow(1, first, n) - mean_b.square();
        let zncc = cov / (&var_a * var_b).clamp_min(1e-8).sqrt();
        // The lowest ZNCC at a smaller shift than each one's.
        let before = Tensor::cat(&[lowest.shallow_clone(), zncc.narrow(1, 0, n - 1)], 1).cummin(1).0;
        let peak = before.le(DIP).logical_and(&zncc.ge(PEAK)).any_dim(1, true);
        second_peak = second_peak.logical_or(&peak);
        lowest = lowest.minimum(&zncc.amin(1, true));
    }
    // Windows cut by the image's border are not tested: there the window means of the extended
    // row and of the product cover different columns.
    let r = WINDOW / 2;
    let _ = second_peak.narrow(3, 0, r).fill_(0);
    let _ = second_peak.narrow(3, w - r, r).fill_(0);
    horizontal_texture(images, 5).ge(FLAT).logical_and(&second_peak)
}

/// The mean over each [`WINDOW`]² window, as two 1-D means (a row's, then a column's): the same
/// as one 2-D mean, windows cut by the border included, at a fraction of the cost.
fn window_mean(t: &Tensor) -> Tensor {
    let (k, r) = (WINDOW, WINDOW / 2);
    t.avg_pool2d([1, k], [1, 1], [0, r], false, false, None::<i64>).avg_pool2d(
        [k, 1],
        [1, 1],
        [r, 0],
        false,
        false,
        None::<i64>,
    )
}

/// [`repeated_pattern`] of a pair batch laid out as the loss's views, `[2B, 1, H, W]` (left
/// views first), for a band of `band` × the width.
pub fn repeated_in_pairs(left: &Tensor, right: &Tensor, band: f64) -> Tensor {
    let band_px = crate::model::plan::band::band_pixels(band, left.size()[3]).unwrap_or(left.size()[3] - 1);
    Tensor::cat(&[repeated_pattern(left, band_px, true), repeated_pattern(right, band_px, false)], 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    const H: i64 = 24;
    const W: i64 = 96;

    fn marked(images: &Tensor, left_view: bool) -> f64 {
        repeated_pattern(images, 24, left_view).to_kind(Kind::Float).mean(Kind::Float).double_value(&[])
    }

    #[test]
    fn stripes_are_repeated_and_noise_and_shading_are_not() {
        // Vertical stripes of period 8 px: the row matches itself again 8 px on, in either direction.
        let x = Tensor::arange(W, (Kind::Float, Device::Cpu));
        let stripes =
            ((x * (2.0 * std::f64::consts::PI / 8.0)).sin() * 0.4 + 0.5).view([1, 1, 1, W]).expand([1, 3, H, W], false);
        assert!(marked(&stripes, true) > 0.8 && marked(&stripes, false) > 0.8);
        // Random texture never matches itself again; a horizontal ramp is too flat to count.
        tch::manual_seed(3);
        let noise = Tensor::rand([1, 3, H, W], (Kind::Float, Device::Cpu));
        assert!(marked(&noise, true) < 0.02, "{}", marked(&noise, true));
        let ramp =
            (Tensor::arange(W, (Kind::Float, Device::Cpu)) / W as f64).view([1, 1, 1, W]).expand([1, 3, H, W], false);
        assert_eq!(marked(&ramp, true), 0.0);
    }

    #[test]
    fn only_a_repeat_inside_the_band_counts() {
        // Period 16 px: a band of 12 px never reaches the repeat, one of 20 px does.
        let x = Tensor::arange(W, (Kind::Float, Device::Cpu));
        let stripes = ((x * (2.0 * std::f64::consts::PI / 16.0)).sin() * 0.4 + 0.5)
            .view([1, 1, 1, W])
            .expand([1, 3, H, W], false);
        let share =
            |band| repeated_pattern(&stripes, band, true).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        assert_eq!(share(12), 0.0);
        assert!(share(20) > 0.5, "{}", share(20));
    }
}
