//! Photometric error of Eq. 7: γ/2·(1 − SSIM) + (1 − γ)·|I − I*|, per pixel. SSIM as in
//! monodepth2: 3×3 average pooling over a reflection-padded image, C1 = 0.01², C2 = 0.03².
use tch::{Kind, Tensor};

pub(super) const C1: f64 = 0.01 * 0.01;
pub(super) const C2: f64 = 0.03 * 0.03;

fn pool3(x: &Tensor) -> Tensor {
    x.reflection_pad2d([1, 1, 1, 1]).avg_pool2d([3, 3], [1, 1], [0, 0], false, true, None::<i64>)
}

/// One image's side of SSIM: the image, its 3×3 mean μ, μ² and its 3×3 variance σ². Computed
/// once per target view and shared by every reconstruction compared with it (each scale of Eq. 9).
pub struct SsimTarget {
    x: Tensor,
    mu: Tensor,
    mu_sq: Tensor,
    sigma: Tensor,
}

impl SsimTarget {
    pub fn new(x: &Tensor) -> Self {
        let c = x.size()[1];
        let pooled = pool3(&Tensor::cat(&[x.shallow_clone(), x * x], 1));
        let mu = pooled.narrow(1, 0, c);
        let mu_sq = &mu * &mu;
        let sigma = pooled.narrow(1, c, c) - &mu_sq;
        SsimTarget { x: x.shallow_clone(), mu, mu_sq, sigma }
    }
}

/// SSIM per pixel and channel, `[B, C, H, W]`, of the target `t` against `y`; the three means
/// that involve `y` are pooled in one pass.
pub fn ssim_against(t: &SsimTarget, y: &Tensor) -> Tensor {
    let c = y.size()[1];
    let pooled = pool3(&Tensor::cat(&[y.shallow_clone(), y * y, &t.x * y], 1));
    let (mu_y, mean_yy, mean_xy) = (pooled.narrow(1, 0, c), pooled.narrow(1, c, c), pooled.narrow(1, 2 * c, c));
    let mu_x = &t.mu;
    let mu_y_sq = &mu_y * &mu_y;
    let sigma_y = mean_yy - &mu_y_sq;
    let sigma_xy = mean_xy - mu_x * &mu_y;
    let num = (mu_x * &mu_y * 2.0 + C1) * (sigma_xy * 2.0 + C2);
    let den = (&t.mu_sq + mu_y_sq + C1) * (&t.sigma + sigma_y + C2);
    num / den
}

/// SSIM per pixel and channel, `[B, C, H, W]`.
pub fn ssim(x: &Tensor, y: &Tensor) -> Tensor {
    ssim_against(&SsimTarget::new(x), y)
}

/// Eq. 7's per-pixel error `[B, 1, H, W]` (mean over channels) of a reconstruction of the
/// target, γ = `ssim_weight`.
pub fn photometric_error(target: &SsimTarget, reconstructed: &Tensor, ssim_weight: f64) -> Tensor {
    let l1 = (&target.x - reconstructed).abs().mean_dim(1i64, true, Kind::Float);
    let dssim =
        ((ssim_against(target, reconstructed).neg() + 1.0) / 2.0).clamp(0.0, 1.0).mean_dim(1i64, true, Kind::Float);
    dssim * ssim_weight + l1 * (1.0 - ssim_weight)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn ssim_matches_hand_computation() {
        // 3×3 images: with reflection padding the centre pixel's window is the whole image.
        let x = Tensor::from_slice(&[0.1f32, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]).view([1, 1, 3, 3]);
        let y = Tensor::from_slice(&[0.9f32, 0.1, 0.4, 0.3, 0.5, 0.2, 0.6, 0.8, 0.7]).view([1, 1, 3, 3]);
        let xs: Vec<f64> = (1..=9).map(|i| i as f64 / 10.0).collect();
        let ys = [0.9, 0.1, 0.4, 0.3, 0.5, 0.2, 0.6, 0.8, 0.7];
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (mx, my) = (mean(&xs), mean(&ys));
        let sx = mean(&xs.iter().map(|a| a * a).collect::<Vec<_>>()) - mx * mx;
        let sy = mean(&ys.iter().map(|a| a * a).collect::<Vec<_>>()) - my * my;
        let sxy = mean(&xs.iter().zip(&ys).map(|(a, b)| a * b).collect::<Vec<_>>()) - mx * my;
        let expect = (2.0 * mx * my + C1) * (2.0 * sxy + C2) / ((mx * mx + my * my + C1) * (sx + sy + C2));
        let got = ssim(&x, &y).double_value(&[0, 0, 1, 1]);
        assert!((got - expect).abs() < 1e-5, "{got} vs {expect}");
        assert!((ssim(&x, &x).double_value(&[0, 0, 1, 1]) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn perfect_reconstruction_has_zero_error() {
        tch::manual_seed(2);
        let x = Tensor::rand([2, 3, 8, 9], (Kind::Float, Device::Cpu));
        let t = SsimTarget::new(&x);
        assert!(photometric_error(&t, &x, 0.85).abs().max().double_value(&[]) < 1e-6);
        let y = (&x + 0.1).clamp(0.0, 1.0);
        let e = photometric_error(&t, &y, 0.0).mean(Kind::Float).double_value(&[]);
        let l1 = (&x - &y).abs().mean(Kind::Float).double_value(&[]);
        assert!((e - l1).abs() < 1e-6, "γ = 0 is pure L1");
    }
}
