//! Training-time augmentation: a horizontal flip that swaps the views (a flipped right image is a
//! valid left image), and colour jitter of the network input only (the loss compares the
//! un-jittered images, as monodepth2 does). Randomness comes from the step's own [`Rng`].
use crate::rng::Rng;
use tch::{Kind, Tensor};

#[derive(Clone, Copy, Debug)]
pub struct Augmentation {
    pub flip_prob: f64,
    /// Brightness, contrast and saturation factors are drawn from [1 − j, 1 + j].
    pub color_jitter: f64,
}

/// Training pairs: the images the loss compares (`left`, `right`) and the network's inputs
/// (`left_in`, `right_in`), which colour augmentation alone changes (§4.1); each `[3, H, W]` for
/// one sample or `[B, 3, H, W]` for a batch.
pub struct Batch {
    pub left: Tensor,
    pub right: Tensor,
    pub left_in: Tensor,
    pub right_in: Tensor,
}

impl Batch {
    /// Inputs that are the images the loss compares (no colour augmentation).
    pub fn plain(left: &Tensor, right: &Tensor) -> Self {
        Batch {
            left: left.shallow_clone(),
            right: right.shallow_clone(),
            left_in: left.shallow_clone(),
            right_in: right.shallow_clone(),
        }
    }
}

impl Augmentation {
    pub fn apply(&self, left: &Tensor, right: &Tensor, rng: &mut Rng) -> Batch {
        let (left, right) = if rng.chance(self.flip_prob) {
            (right.flip([2]), left.flip([2]))
        } else {
            (left.shallow_clone(), right.shallow_clone())
        };
        if self.color_jitter <= 0.0 {
            return Batch { left_in: left.shallow_clone(), right_in: right.shallow_clone(), left, right };
        }
        let j = self.color_jitter;
        let (b, c, s) = (rng.range(1.0 - j, 1.0 + j), rng.range(1.0 - j, 1.0 + j), rng.range(1.0 - j, 1.0 + j));
        // The same jitter for both views keeps them photometrically consistent.
        let jitter = |x: &Tensor| color_jitter(x, b, c, s);
        Batch { left_in: jitter(&left), right_in: jitter(&right), left, right }
    }
}

/// Brightness × b, contrast about the mean grey level × c, saturation about the grey image × s.
pub fn color_jitter(x: &Tensor, brightness: f64, contrast: f64, saturation: f64) -> Tensor {
    let x = (x * brightness).clamp(0.0, 1.0);
    let grey = |t: &Tensor| {
        let w = Tensor::from_slice(&[0.299f32, 0.587, 0.114]).view([3, 1, 1]).to_device(t.device());
        (t * w).sum_dim_intlist(0i64, true, Kind::Float)
    };
    let mean = grey(&x).mean(Kind::Float);
    let x = ((&x - &mean) * contrast + &mean).clamp(0.0, 1.0);
    let g = grey(&x);
    ((&x - &g) * saturation + g).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn flip_swaps_views_and_jitter_spares_targets() {
        let l = Tensor::rand([3, 4, 6], (Kind::Float, Device::Cpu));
        let r = Tensor::rand([3, 4, 6], (Kind::Float, Device::Cpu));
        let aug = Augmentation { flip_prob: 1.0, color_jitter: 0.3 };
        let out = aug.apply(&l, &r, &mut Rng::new(1));
        assert!(out.left.equal(&r.flip([2])) && out.right.equal(&l.flip([2])));
        assert!(!out.left_in.equal(&out.left), "input is jittered");
        let none = Augmentation { flip_prob: 0.0, color_jitter: 0.0 }.apply(&l, &r, &mut Rng::new(1));
        assert!(none.left.equal(&l) && none.left_in.equal(&l));
        let same = color_jitter(&l, 1.0, 1.0, 1.0);
        assert!((same - &l).abs().max().double_value(&[]) < 1e-6);
    }
}
