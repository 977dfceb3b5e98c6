//! Conversions between the network's sigmoid output, its depth and disparity, and pixels (§3.1).
//!
//! Convention (monodepth2's stereo convention): the network's depth `D = 1/(aΩ+b)` is for a
//! virtual baseline of [`STEREO_T`] = 0.1 and a normalised focal length [`FOCAL_NORM`] = 0.58
//! (KITTI's fx / width). So its "disparity" `d = 1/D` is `d = aΩ+b`, one pixel disparity is
//! `FOCAL_NORM · STEREO_T · width · d`, and for a rig with focal `fx` px and baseline `B` m the
//! metric depth is `fx · B / (pixel disparity)`; for KITTI that is `5.4 / d`.
use tch::Tensor;

/// Virtual stereo baseline of the network's depth units.
pub const STEREO_T: f64 = 0.1;
/// Normalised focal length (fx / width) the network's depth units assume (KITTI's average).
pub const FOCAL_NORM: f64 = 0.58;
/// KITTI's stereo baseline in metres: the default for a rig without a calibration, and the
/// synthetic world's.
pub const KITTI_BASELINE: f64 = 0.54;

/// `D = 1/(aΩ+b)` with a, b chosen so D spans [min_depth, max_depth]; returns the disparity aΩ+b.
pub fn sigmoid_to_disp(sigmoid: &Tensor, min_depth: f64, max_depth: f64) -> Tensor {
    let min_disp = 1.0 / max_depth;
    let max_disp = 1.0 / min_depth;
    sigmoid * (max_disp - min_disp) + min_disp
}

/// Network disparity (1/D) → horizontal shift in pixels for an image `width` pixels wide.
pub fn disp_to_pixels(disp: &Tensor, width: i64) -> Tensor {
    disp * (FOCAL_NORM * STEREO_T * width as f64)
}

/// Horizontal shift in pixels of an image `width` pixels wide → network disparity (the inverse).
pub fn pixels_to_disp(pixels: f64, width: i64) -> f64 {
    pixels / (FOCAL_NORM * STEREO_T * width as f64)
}

/// Network disparity → metric depth for a rig with focal `fx_px` (at `width`), `baseline` metres
/// and Middlebury's `doffs` (the principal points' x offset in pixels, 0 for most rigs):
/// fx·B/(d + doffs) with d in pixels.
pub fn disp_to_metric_depth(disp: &Tensor, width: i64, fx_px: f64, baseline: f64, doffs: f64) -> Tensor {
    ((disp_to_pixels(disp, width) + doffs).clamp_min(1e-6)).reciprocal() * (fx_px * baseline)
}

/// Network disparity units on the padded input: d = 1/D of an image `disparity_width` wide.
pub(crate) struct Units {
    pub padded_w: i64,
    pub disparity_width: i64,
}

impl Units {
    /// Network disparity per pixel of a grid `fw` pixels wide over the padded input.
    pub fn per_pixel(&self, fw: i64) -> f64 {
        pixels_to_disp(self.padded_w as f64 / fw as f64, self.disparity_width)
    }

    /// Network disparity per pixel of the full-resolution padded grid.
    pub fn full_res(&self) -> f64 {
        self.per_pixel(self.padded_w)
    }
}

/// A disparity in pixels of one grid, upsampled to `fh`×`fw` (and rescaled to its pixels).
pub(crate) fn upsample_px(px: &Tensor, fh: i64, fw: i64) -> Tensor {
    px.upsample_bilinear2d([fh, fw], false, None, None) * (fw as f64 / px.size()[3] as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_convention_gives_5_4_over_disp() {
        let d = Tensor::from_slice(&[0.1f32, 1.0, 5.0]);
        let width = 1242;
        let depth = disp_to_metric_depth(&d, width, FOCAL_NORM * width as f64, KITTI_BASELINE, 0.0);
        let expect = Tensor::from_slice(&[54.0f32, 5.4, 1.08]);
        assert!((depth - expect).abs().max().double_value(&[]) < 1e-4);
        let s = Tensor::from_slice(&[0.0f32, 1.0]);
        let disp = sigmoid_to_disp(&s, 0.1, 100.0);
        assert!((disp.double_value(&[0]) - 0.01).abs() < 1e-7);
        assert!((disp.double_value(&[1]) - 10.0).abs() < 1e-5);
    }
}
