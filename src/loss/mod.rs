//! The self-supervised loss of §3.4 (Eq. 7–9): for each of m scales and both views, the
//! disparity is upsampled to the input resolution, the view is reconstructed from the other
//! one (Eq. 7's photometric error) and an edge-aware smoothness term (Eq. 8) is added; the
//! total is averaged over scales and views (Eq. 9).
pub mod photometric;
pub mod smoothness;

use crate::model::depth::disp_to_pixels;
use crate::warp::{reconstruct, Target};
use photometric::photometric_error;
use smoothness::edge_aware_smoothness;
use tch::{Kind, Tensor};

#[derive(Clone, Copy, Debug)]
pub struct LossConfig {
    /// γ of Eq. 7.
    pub ssim_weight: f64,
    /// λ of Eq. 9.
    pub smoothness: f64,
    /// m of Eq. 9.
    pub scales: usize,
    /// monodepth2's per-pixel minimum with the unwarped source (auto-masking); off in the paper.
    pub automask: bool,
    /// Width whose 0.058·width converts network disparity to pixels; None = the images' width.
    /// Crops of a larger image set it to the full image's width so disparity keeps one meaning.
    pub disparity_width: Option<i64>,
}

/// The total loss and its two parts (already averaged as in Eq. 9).
pub struct LossTerms {
    pub total: Tensor,
    pub photometric: f64,
    pub smoothness: f64,
}

/// Eq. 9. `disps[s]` holds the (left, right) network disparities `[B, 1, h_s, w_s]` at scale s;
/// `left`, `right` are the un-jittered input images `[B, 3, H, W]`.
pub fn stereo_loss(cfg: &LossConfig, disps: &[(Tensor, Tensor)], left: &Tensor, right: &Tensor) -> LossTerms {
    let (h, w) = (left.size()[2], left.size()[3]);
    let mut photo = Tensor::zeros([], (Kind::Float, left.device()));
    let mut smooth = Tensor::zeros([], (Kind::Float, left.device()));
    for (s, (dl, dr)) in disps.iter().take(cfg.scales).enumerate() {
        for (disp, target, source, which) in [(dl, left, right, Target::Left), (dr, right, left, Target::Right)] {
            let full = if s == 0 { disp.shallow_clone() } else { disp.upsample_bilinear2d([h, w], false, None, None) };
            let recon = reconstruct(source, &disp_to_pixels(&full, cfg.disparity_width.unwrap_or(w)), which);
            let mut err = photometric_error(target, &recon, cfg.ssim_weight);
            if cfg.automask {
                // Pixels the unwarped source already explains (static scene, no parallax) are masked
                // by taking the minimum with the identity error, plus a tiny tie-breaking noise.
                let identity = photometric_error(target, source, cfg.ssim_weight);
                let identity = &identity + Tensor::randn_like(&identity) * 1e-5;
                err = err.minimum(&identity);
            }
            photo += err.mean(Kind::Float);
            // Smoothness at the head's own resolution, against the image resized to it, scaled by
            // 1/2^s as monodepth2 does so coarse scales do not dominate.
            let (hs, ws) = (disp.size()[2], disp.size()[3]);
            let img_s = if s == 0 { target.shallow_clone() } else { target.upsample_bilinear2d([hs, ws], false, None, None) };
            smooth += edge_aware_smoothness(disp, &img_s) / 2f64.powi(s as i32);
        }
    }
    let n = (2 * cfg.scales.min(disps.len())) as f64;
    let photo = photo / n;
    let smooth = smooth / n;
    let total = &photo + &smooth * cfg.smoothness;
    LossTerms { photometric: photo.double_value(&[]), smoothness: smooth.double_value(&[]), total }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn cfg() -> LossConfig {
        LossConfig { ssim_weight: 0.85, smoothness: 1e-3, scales: 4, automask: false, disparity_width: None }
    }

    /// A textured pair with a constant true pixel disparity `d` (right = left shifted by d).
    fn pair(d: i64) -> (Tensor, Tensor) {
        tch::manual_seed(4);
        let wide = Tensor::rand([1, 3, 16, 48 + d], (Kind::Float, Device::Cpu));
        (wide.narrow(3, 0, 48), wide.narrow(3, d, 48))
    }

    fn constant_disps(pixels: f64, w: i64) -> Vec<(Tensor, Tensor)> {
        let d = pixels / disp_to_pixels(&Tensor::from(1.0f32), w).double_value(&[]);
        (0..4)
            .map(|s| {
                let t = Tensor::full([1, 1, 16 >> s, 48 >> s], d, (Kind::Float, Device::Cpu));
                (t.shallow_clone(), t)
            })
            .collect()
    }

    #[test]
    fn true_disparity_beats_wrong_ones() {
        let (l, r) = pair(4);
        let at = |px| stereo_loss(&cfg(), &constant_disps(px, 48), &l, &r).photometric;
        let right = at(4.0);
        assert!(right < 0.5 * at(1.0) && right < 0.5 * at(8.0), "{right} {} {}", at(1.0), at(8.0));
    }

    #[test]
    fn zero_for_a_perfect_reconstruction() {
        tch::manual_seed(4);
        let img = Tensor::rand([1, 3, 16, 48], (Kind::Float, Device::Cpu));
        let terms = stereo_loss(&cfg(), &constant_disps(0.0, 48), &img, &img);
        assert!(terms.total.double_value(&[]).abs() < 1e-6);
        assert_eq!(terms.smoothness, 0.0);
    }
}
