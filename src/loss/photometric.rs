//! Photometric error of Eq. 7: γ/2·(1 − SSIM) + (1 − γ)·|I − I*|, per pixel. SSIM as in
//! monodepth2: 3×3 average pooling over a reflection-padded image, C1 = 0.01², C2 = 0.03².
use tch::{Kind, Tensor};

const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;

fn pool3(x: &Tensor) -> Tensor {
    x.reflection_pad2d([1, 1, 1, 1]).avg_pool2d([3, 3], [1, 1], [0, 0], false, true, None::<i64>)
}

/// SSIM per pixel and channel, `[B, C, H, W]`.
pub fn ssim(x: &Tensor, y: &Tensor) -> Tensor {
    let mu_x = pool3(x);
    let mu_y = pool3(y);
    let sigma_x = pool3(&(x * x)) - &mu_x * &mu_x;
    let sigma_y = pool3(&(y * y)) - &mu_y * &mu_y;
    let sigma_xy = pool3(&(x * y)) - &mu_x * &mu_y;
    let num = (&mu_x * &mu_y * 2.0 + C1) * (sigma_xy * 2.0 + C2);
    let den = (&mu_x * &mu_x + &mu_y * &mu_y + C1) * (sigma_x + sigma_y + C2);
    num / den
}

/// Eq. 7's per-pixel error `[B, 1, H, W]` (mean over channels), γ = `ssim_weight`.
pub fn photometric_error(target: &Tensor, reconstructed: &Tensor, ssim_weight: f64) -> Tensor {
    let l1 = (target - reconstructed).abs().mean_dim(1i64, true, Kind::Float);
    let dssim = ((ssim(target, reconstructed).neg() + 1.0) / 2.0).clamp(0.0, 1.0).mean_dim(1i64, true, Kind::Float);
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
        assert!(photometric_error(&x, &x, 0.85).abs().max().double_value(&[]) < 1e-6);
        let y = (&x + 0.1).clamp(0.0, 1.0);
        let e = photometric_error(&x, &y, 0.0).mean(Kind::Float).double_value(&[]);
        let l1 = (&x - &y).abs().mean(Kind::Float).double_value(&[]);
        assert!((e - l1).abs() < 1e-6, "γ = 0 is pure L1");
    }
}
