//! Window statistics the matching stages share: unit feature vectors, window means, and how much
//! horizontal texture a window has to match on.
use tch::{Kind, Tensor};

/// Each pixel's feature vector `[N, C, H, W]` scaled to unit length.
pub fn unit_vectors(feats: &Tensor) -> Tensor {
    feats / feats.square().sum_dim_intlist(1i64, true, Kind::Float).clamp_min(1e-12).sqrt()
}

/// The mean of `t [N, C, H, W]` over each `window`×`window` neighbourhood (those cut by the
/// border average what they hold); 1 = `t` itself.
pub fn box_mean(t: Tensor, window: i64) -> Tensor {
    match window {
        1 => t,
        k => t.avg_pool2d([k, k], [1, 1], [k / 2, k / 2], false, false, None::<i64>),
    }
}

/// The root mean square, over each `window`×`window` neighbourhood, of the horizontal central
/// difference of the grey image (the channels' mean) of `images [N, C, H, W]` in [0, 1]:
/// `[N, 1, H, W]`. A window without horizontal change matches every shift along the epipolar line
/// alike (the aperture problem), however it changes vertically: a classical confidence measure of
/// the matches found there (Hu & Mordohai 2012).
pub fn horizontal_texture(images: &Tensor, window: i64) -> Tensor {
    let grey = images.mean_dim(1i64, true, Kind::Float);
    let w = grey.size()[3];
    // The border columns repeat themselves, so their difference is one-sided.
    let before = Tensor::cat(&[grey.narrow(3, 0, 1), grey.narrow(3, 0, w - 1)], 3);
    let after = Tensor::cat(&[grey.narrow(3, 1, w - 1), grey.narrow(3, w - 1, 1)], 3);
    let dx = (after - before) / 2.0;
    box_mean(dx.square(), window).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn box_mean_is_the_mean_of_what_each_window_holds_by_hand() {
        let o = (Kind::Float, Device::Cpu);
        let t = Tensor::arange(20, o).view([1, 1, 4, 5]).square();
        let mean = box_mean(t.shallow_clone(), 3);
        let at = |y: i64, x: i64| t.double_value(&[0, 0, y, x]);
        for (y, x) in [(0, 0), (1, 2), (3, 4), (2, 0)] {
            let cells: Vec<f64> = (y - 1..=y + 1)
                .flat_map(|j| (x - 1..=x + 1).map(move |i| (j, i)))
                .filter(|&(j, i)| (0..4).contains(&j) && (0..5).contains(&i))
                .map(|(j, i)| at(j, i))
                .collect();
            let by_hand = cells.iter().sum::<f64>() / cells.len() as f64;
            let got = mean.double_value(&[0, 0, y, x]);
            assert!((got - by_hand).abs() < 1e-4, "({y}, {x}): {got} vs {by_hand}");
        }
    }

    #[test]
    fn horizontal_texture_sees_columns_change_and_not_rows() {
        let o = (Kind::Float, Device::Cpu);
        // Stripes across the rows (each row one grey) and down the columns (each column one grey).
        let ramp = Tensor::arange(8, o) * 0.1;
        let across_rows = ramp.view([1, 1, 8, 1]).expand([1, 3, 8, 8], false).contiguous();
        let down_columns = ramp.view([1, 1, 1, 8]).expand([1, 3, 8, 8], false).contiguous();
        let rows = horizontal_texture(&across_rows, 3);
        assert_eq!(rows.size(), [1, 1, 8, 8]);
        assert!(rows.abs().max().double_value(&[]) < 1e-7, "rows of one grey have no horizontal texture");
        // Inside the image the central difference of a 0.1 ramp is 0.1 everywhere; at the border
        // column it is 0.05, so a 3×3 window there holds 0.05, 0.1 (and the cut-off pad).
        let cols = horizontal_texture(&down_columns, 3);
        assert!((cols.double_value(&[0, 0, 4, 4]) - 0.1).abs() < 1e-6);
        let border = ((0.05f64.powi(2) + 0.1f64.powi(2)) / 2.0).sqrt();
        assert!((cols.double_value(&[0, 0, 4, 0]) - border).abs() < 1e-6, "{}", cols.double_value(&[0, 0, 4, 0]));
    }
}
