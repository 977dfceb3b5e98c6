//! Beyond the paper: the ternary census loss of unsupervised optical flow (Zabih & Woodfill 1994;
//! soft form of Meister et al. 2018, UnFlow). Each pixel is described by the signs of its 7×7
//! neighbours' differences from it, t = δ / √(0.81 + δ²) on a 0–255 grey scale, and a view is
//! compared with its reconstruction by a soft Hamming distance Σ (Δt)² / (0.1 + (Δt)²). Its
//! window is wider than SSIM's 3×3 and brightness or contrast barely move it, so shifts on which
//! weak texture leaves Eq. 7 nearly flat may still score apart.
use super::image_pixels;
use crate::warp::{reconstruct, Target};
use tch::{Kind, Tensor};

/// Half the census window's side (7×7).
const RADIUS: i64 = 3;

/// The soft census signature `[B, 49, H, W]` of images `[B, C, H, W]` in [0, 1]; pixels within
/// `RADIUS` of the border compare with the replicated edge.
fn signature(images: &Tensor) -> Tensor {
    let grey = images.mean_dim(1i64, true, Kind::Float) * 255.0;
    let (h, w) = (grey.size()[2], grey.size()[3]);
    let padded = grey.replication_pad2d([RADIUS, RADIUS, RADIUS, RADIUS]);
    let side = 2 * RADIUS + 1;
    let shifted: Vec<Tensor> = (0..side * side).map(|k| padded.narrow(2, k / side, h).narrow(3, k % side, w)).collect();
    let diff = Tensor::cat(&shifted, 1) - &grey;
    &diff / (diff.square() + 0.81).sqrt()
}

/// Per-pixel soft Hamming distance `[B, 1, H, W]` between two signatures, in [0, 1) (the mean
/// over the window's offsets).
fn distance(a: &Tensor, b: &Tensor) -> Tensor {
    let sq = (a - b).square();
    (&sq / (&sq + 0.1)).mean_dim(1i64, true, Kind::Float)
}

/// The census loss of full-resolution (left, right) network disparities `disps`: each view is
/// reconstructed from the other one as in Eq. 7, and the mean soft Hamming distance over both
/// views' pixels at least `RADIUS` from the border is returned. `left`, `right` `[B, 3, H, W]`;
/// network disparities are in units of a `disparity_width` image.
pub fn census_loss(disps: &(Tensor, Tensor), left: &Tensor, right: &Tensor, disparity_width: i64) -> Tensor {
    let (h, w) = (left.size()[2], left.size()[3]);
    let (dl, dr) = disps;
    let mut total = Tensor::zeros([], (Kind::Float, left.device()));
    for (disp, target, source, which) in [(dl, left, right, Target::Left), (dr, right, left, Target::Right)] {
        let px = image_pixels(disp, h, w, disparity_width);
        let want = tch::no_grad(|| signature(target));
        let got = signature(&reconstruct(source, &px, which));
        let d = distance(&want, &got).narrow(2, RADIUS, h - 2 * RADIUS).narrow(3, RADIUS, w - 2 * RADIUS);
        total += d.mean(Kind::Float);
    }
    total / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::depth::pixels_to_disp;
    use tch::Device;

    /// A textured pair with a constant true disparity of `d` px (left x matches right x − d).
    fn pair(d: i64) -> (Tensor, Tensor) {
        tch::manual_seed(7);
        let wide = Tensor::rand([1, 3, 20, 56 + d], (Kind::Float, Device::Cpu));
        (wide.narrow(3, 0, 56), wide.narrow(3, d, 56))
    }

    /// Both views' network disparities, a constant `px` pixels.
    fn constant(px: f64) -> (Tensor, Tensor) {
        let t = Tensor::full([1, 1, 20, 56], pixels_to_disp(px, 56), (Kind::Float, Device::Cpu));
        (t.shallow_clone(), t)
    }

    #[test]
    fn signature_matches_hand_computation() {
        // One grey row 0, 10, 40 on the 0–255 scale: the middle pixel's right neighbour differs
        // from it by δ = 30.
        let img = Tensor::from_slice(&[0.0f32, 10.0 / 255.0, 40.0 / 255.0]).view([1, 1, 1, 3]).repeat([1, 3, 1, 1]);
        let s = signature(&img);
        // Offset (0, +1) is index RADIUS·7 + RADIUS + 1 = 25; at the centre pixel δ = 30.
        let got = s.double_value(&[0, 25, 0, 1]);
        let want = 30.0 / (900.0f64 + 0.81).sqrt();
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        // The window's centre compares a pixel with itself.
        assert_eq!(s.narrow(1, 24, 1).abs().max().double_value(&[]), 0.0);
    }

    #[test]
    fn insensitive_to_brightness_and_contrast() {
        let (l, r) = pair(9);
        let mean = |a: &Tensor, b: &Tensor| distance(&signature(a), &signature(b)).mean(Kind::Float).double_value(&[]);
        let (changed, other) = (mean(&l, &(&l * 0.6 + 0.3)), mean(&l, &r));
        assert!(changed < 0.05 * other, "brightness and contrast {changed}, another image {other}");
    }

    #[test]
    fn true_disparity_scores_best() {
        let (l, r) = pair(5);
        let at = |px: f64| census_loss(&constant(px), &l, &r, 56).double_value(&[]);
        let truth = at(5.0);
        for wrong in [2.0, 4.0, 6.0, 9.0] {
            assert!(at(wrong) > 2.0 * truth + 0.05, "{wrong} px: {} vs truth {truth}", at(wrong));
        }
    }

    #[test]
    fn gradient_reaches_the_disparity() {
        let (l, r) = pair(5);
        let d =
            Tensor::full([1, 1, 20, 56], pixels_to_disp(4.0, 56), (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let loss = census_loss(&(d.shallow_clone(), d.shallow_clone()), &l, &r, 56);
        loss.backward();
        let g = d.grad();
        // Too small a disparity: the loss falls as it grows, so the mean gradient is negative.
        assert!(g.mean(Kind::Float).double_value(&[]) < 0.0, "{}", g.mean(Kind::Float).double_value(&[]));
    }
}
