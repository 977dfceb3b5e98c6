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
    /// The proxy teacher's disparities of these pairs `[2B, 1, H, W]` (left views first), when
    /// the loader already has them; otherwise the training step asks the teacher.
    pub teacher: Option<Tensor>,
    /// Where these pairs' images repeat within the band `[2B, 1, H, W]` (`loss/repeated.rs`), when
    /// the loader already has it; otherwise the training step finds it, if it needs it.
    pub repeated: Option<Tensor>,
}

/// What [`Augmentation::apply`] did to one pair's geometry; colour jitter moves no disparity.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Applied {
    pub flipped: bool,
    /// Pixels the right view was moved left by ([`shift_left`]).
    pub shift: i64,
}

impl Applied {
    /// The disparities `[2, 1, H, W]` (left view, right view; network units, `unit` per pixel) of
    /// the original pair, carried over to the augmented one. A flip swaps the views and mirrors
    /// them. A shift of k adds k px to every left disparity; the right view's pixel x now shows
    /// what x + k showed, so its map moves left by k and also gains k px.
    pub fn disparities(&self, disp: &Tensor, unit: f64) -> Tensor {
        let disp = match self.flipped {
            true => Tensor::stack(&[disp.get(1).flip([2]), disp.get(0).flip([2])], 0),
            false => disp.shallow_clone(),
        };
        match self.shift {
            0 => disp,
            k => Tensor::stack(&[disp.get(0), shift_left(&disp.get(1), k)], 0) + k as f64 * unit,
        }
    }
}

impl Batch {
    /// Inputs that are the images the loss compares (no colour augmentation).
    pub fn plain(left: &Tensor, right: &Tensor) -> Self {
        Batch {
            left: left.shallow_clone(),
            right: right.shallow_clone(),
            left_in: left.shallow_clone(),
            right_in: right.shallow_clone(),
            teacher: None,
            repeated: None,
        }
    }
}

impl Augmentation {
    pub fn apply(&self, left: &Tensor, right: &Tensor, rng: &mut Rng) -> Batch {
        self.apply_recorded(left, right, rng).0
    }

    /// [`Self::apply`], and what it did to the pair's geometry.
    pub fn apply_recorded(&self, left: &Tensor, right: &Tensor, rng: &mut Rng) -> (Batch, Applied) {
        let flipped = rng.chance(self.flip_prob);
        let (left, right) =
            if flipped { (right.flip([2]), left.flip([2])) } else { (left.shallow_clone(), right.shallow_clone()) };
        // Draws in the order flip, jitter, shift, each only when on, so a run without a shift sees
        // the augmentations it saw before the shift existed.
        let jitter = (self.color_jitter > 0.0).then(|| {
            let j = self.color_jitter;
            (rng.range(1.0 - j, 1.0 + j), rng.range(1.0 - j, 1.0 + j), rng.range(1.0 - j, 1.0 + j))
        });
        let shift = match self.right_shift_px {
            0 => 0,
            n => rng.below(n as usize + 1) as i64,
        };
        let right = shift_left(&right, shift);
        let (left_in, right_in) = match jitter {
            // The same jitter for both views keeps them photometrically consistent.
            Some((b, c, s)) => (color_jitter(&left, b, c, s), color_jitter(&right, b, c, s)),
            None => (left.shallow_clone(), right.shallow_clone()),
        };
        (Batch { left, right, left_in, right_in, teacher: None, repeated: None }, Applied { flipped, shift })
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
    fn applied_carries_disparities_through_the_flip_and_the_shift() {
        // Left view's map 0..6 along a row, right view's 10..16; network units of 0.5 per pixel.
        let row = |a: f32| Tensor::arange(6, (Kind::Float, Device::Cpu)).view([1, 1, 6]) + a as f64;
        let disp = Tensor::stack(&[row(0.0), row(10.0)], 0);
        let values = |t: &Tensor, v: i64| Vec::<f32>::try_from(&t.get(v).view([-1])).unwrap();
        let same = Applied { flipped: false, shift: 0 }.disparities(&disp, 0.5);
        assert!(same.equal(&disp));
        let flipped = Applied { flipped: true, shift: 0 }.disparities(&disp, 0.5);
        assert_eq!(values(&flipped, 0), vec![15.0, 14.0, 13.0, 12.0, 11.0, 10.0], "the mirrored right map leads");
        assert_eq!(values(&flipped, 1), vec![5.0, 4.0, 3.0, 2.0, 1.0, 0.0]);
        // A shift of 2 px adds 2 × 0.5 everywhere; the right map also moves left by 2 (edge repeated).
        let shifted = Applied { flipped: false, shift: 2 }.disparities(&disp, 0.5);
        assert_eq!(values(&shifted, 0), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(values(&shifted, 1), vec![13.0, 14.0, 15.0, 16.0, 16.0, 16.0]);
        let both = Applied { flipped: true, shift: 2 }.disparities(&disp, 0.5);
        assert_eq!(values(&both, 0), vec![16.0, 15.0, 14.0, 13.0, 12.0, 11.0]);
        assert_eq!(values(&both, 1), vec![4.0, 3.0, 2.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn apply_recorded_says_what_it_did() {
        let l = Tensor::rand([3, 4, 16], (Kind::Float, Device::Cpu));
        let r = Tensor::rand([3, 4, 16], (Kind::Float, Device::Cpu));
        let aug = Augmentation { flip_prob: 0.5, color_jitter: 0.2, right_shift_px: 3 };
        let (mut flips, mut rng) = (0, Rng::new(3));
        for _ in 0..32 {
            let (out, applied) = aug.apply_recorded(&l, &r, &mut rng);
            let (sl, sr) =
                if applied.flipped { (r.flip([2]), l.flip([2])) } else { (l.shallow_clone(), r.shallow_clone()) };
            assert!(out.left.equal(&sl) && out.right.equal(&shift_left(&sr, applied.shift)), "{applied:?}");
            flips += applied.flipped as usize;
        }
        assert!((1..32).contains(&flips), "both outcomes of the flip are drawn ({flips} of 32)");
    }

    #[test]
    fn shifting_moves_content_left_and_repeats_the_edge() {
        let img = Tensor::arange(6, (Kind::Float, Device::Cpu)).view([1, 1, 6]).expand([3, 1, 6], false).contiguous();
        let s = shift_left(&img, 2);
        assert_eq!(Vec::<f32>::try_from(&s.get(0).view([-1])).unwrap(), vec![2.0, 3.0, 4.0, 5.0, 5.0, 5.0]);
    }
}
