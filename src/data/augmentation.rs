//! Training-time augmentation: a horizontal flip that swaps the views (a flipped right image is a
//! valid left image), colour jitter of the network input only (the loss compares the
//! un-jittered images, as monodepth2 does), and a horizontal shift of the right view, which moves
//! every true disparity by the same number of pixels. Randomness comes from the step's own [`Rng`].
use crate::rng::Rng;
use tch::{Kind, Tensor};

#[derive(Clone, Copy, Debug)]
pub struct Augmentation {
    pub flip_prob: f64,
    /// Brightness, contrast and saturation factors are drawn from [1 − j, 1 + j].
    pub color_jitter: f64,
    /// The right view is shifted left by a whole number of pixels drawn from 0..=this, so every
    /// true disparity grows by it; 0 = off.
    pub right_shift_px: i64,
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
        // Draws in the order flip, jitter, shift, each only when on, so a run without a shift sees
        // the augmentations it saw before the shift existed.
        let jitter = (self.color_jitter > 0.0).then(|| {
            let j = self.color_jitter;
            (rng.range(1.0 - j, 1.0 + j), rng.range(1.0 - j, 1.0 + j), rng.range(1.0 - j, 1.0 + j))
        });
        let right = if self.right_shift_px > 0 {
            shift_left(&right, rng.below(self.right_shift_px as usize + 1) as i64)
        } else {
            right
        };
        match jitter {
            // The same jitter for both views keeps them photometrically consistent.
            Some((b, c, s)) => {
                Batch { left_in: color_jitter(&left, b, c, s), right_in: color_jitter(&right, b, c, s), left, right }
            }
            None => Batch { left_in: left.shallow_clone(), right_in: right.shallow_clone(), left, right },
        }
    }
}

/// `x` `[C, H, W]` moved `k` pixels to the left, its last column repeated into the `k` it leaves:
/// `out(x) = in(x + k)`. A right view so shifted matches its left view at disparity d + k, since
/// a left pixel at x that saw the right view at x − d sees it at x − d − k (a rectified rig whose
/// right principal point moved by k). A negative `k` moves it right, the first column repeated,
/// and every disparity falls by |k|.
pub fn shift_left(x: &Tensor, k: i64) -> Tensor {
    let w = x.size()[2];
    match k {
        0 => x.shallow_clone(),
        k if k > 0 => {
            let kept = x.narrow(2, k, w - k);
            let edge = x.narrow(2, w - 1, 1).expand([-1, -1, k], false);
            Tensor::cat(&[kept, edge], 2)
        }
        k => {
            let kept = x.narrow(2, 0, w + k);
            let edge = x.narrow(2, 0, 1).expand([-1, -1, -k], false);
            Tensor::cat(&[edge, kept], 2)
        }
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
        let aug = Augmentation { flip_prob: 1.0, color_jitter: 0.3, right_shift_px: 0 };
        let out = aug.apply(&l, &r, &mut Rng::new(1));
        assert!(out.left.equal(&r.flip([2])) && out.right.equal(&l.flip([2])));
        assert!(!out.left_in.equal(&out.left), "input is jittered");
        let none =
            Augmentation { flip_prob: 0.0, color_jitter: 0.0, right_shift_px: 0 }.apply(&l, &r, &mut Rng::new(1));
        assert!(none.left.equal(&l) && none.left_in.equal(&l));
        let same = color_jitter(&l, 1.0, 1.0, 1.0);
        assert!((same - &l).abs().max().double_value(&[]) < 1e-6);
    }

    #[test]
    fn a_shifted_right_view_matches_at_the_disparity_plus_the_shift() {
        // A pair at disparity d = 3 px everywhere: left(x) = scene(x), right(x) = scene(x + 3), so
        // left(x) = right(x − 3).
        let scene = Tensor::rand([3, 5, 40], (Kind::Float, Device::Cpu));
        let (d, w) = (3, 32);
        let left = scene.narrow(2, 0, w);
        let right = scene.narrow(2, d, w);
        for k in [0, 1, 5] {
            let shifted = shift_left(&right, k);
            assert_eq!(shifted.size(), right.size());
            // left(x) = shifted(x − d − k) wherever that column is inside the shifted view's real part.
            let seen = w - d - k;
            assert!(left.narrow(2, d + k, seen).equal(&shifted.narrow(2, 0, seen)), "k = {k}");
            // The columns the shift leaves repeat the view's last one.
            let tail = shifted.narrow(2, w - k, k);
            assert!(tail.equal(&right.narrow(2, w - 1, 1).expand([-1, -1, k], false)), "k = {k}");
        }
    }

    #[test]
    fn a_right_view_shifted_back_matches_at_the_disparity_minus_the_shift() {
        // d = 6 px everywhere; moved 4 px right, the right view matches at 2 px.
        let scene = Tensor::rand([3, 5, 40], (Kind::Float, Device::Cpu));
        let (d, k, w) = (6, 4, 32);
        let (left, right) = (scene.narrow(2, 0, w), scene.narrow(2, d, w));
        let shifted = shift_left(&right, -k);
        assert_eq!(shifted.size(), right.size());
        // left(x) = shifted(x − (d − k)) wherever x − (d − k) is past the k repeated columns.
        let seen = w - d;
        assert!(left.narrow(2, d, seen).equal(&shifted.narrow(2, k, seen)));
        assert!(shifted.narrow(2, 0, k).equal(&right.narrow(2, 0, 1).expand([-1, -1, k], false)));
        assert!(shift_left(&shifted, k).narrow(2, 0, w - k).equal(&right.narrow(2, 0, w - k)), "k and −k undo");
    }

    #[test]
    fn the_shift_moves_both_right_images_alike_and_spans_its_range() {
        let l = Tensor::rand([3, 4, 16], (Kind::Float, Device::Cpu));
        let r = Tensor::rand([3, 4, 16], (Kind::Float, Device::Cpu));
        let aug = Augmentation { flip_prob: 0.0, color_jitter: 0.0, right_shift_px: 3 };
        let mut seen = [false; 4];
        let mut rng = Rng::new(7);
        for _ in 0..64 {
            let out = aug.apply(&l, &r, &mut rng);
            assert!(out.left.equal(&l), "the left view never moves");
            assert!(out.right_in.equal(&out.right), "the input and the loss see one shift");
            let k = (0..4).find(|&k| out.right.equal(&shift_left(&r, k))).expect("a shift within 0..=3");
            seen[k as usize] = true;
        }
        assert_eq!(seen, [true; 4], "every shift in 0..=3 is drawn");
    }

    #[test]
    fn shifting_moves_content_left_and_repeats_the_edge() {
        let img = Tensor::arange(6, (Kind::Float, Device::Cpu)).view([1, 1, 6]).expand([3, 1, 6], false).contiguous();
        let s = shift_left(&img, 2);
        assert_eq!(Vec::<f32>::try_from(&s.get(0).view([-1])).unwrap(), vec![2.0, 3.0, 4.0, 5.0, 5.0, 5.0]);
    }
}
