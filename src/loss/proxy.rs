//! Proxy supervision from confident matches (beyond the paper; Tonioni et al. 2017, Aleotti et al.
//! 2020): `hnet-plan`'s full pipeline (its plan's read-out refined on image windows, propagated,
//! median-filtered) is the teacher, and where its disparity passes its own left-right check the
//! network's own outputs (`--network-only`: the stages with trained weights) are pulled towards it
//! by an L1 loss in pixels, as proxy-supervised stereo networks are trained. The photometric loss of Eq. 9 still applies everywhere, so the
//! network learns quickly what the matcher is sure of and, where the matcher fails (occlusions,
//! low texture), what view synthesis says. No depth label is used.
use crate::model::depth::disp_to_pixels;
use crate::model::plan::consistency::{consistent, outside_other_view};
use crate::model::plan::fine::WINDOW;
use crate::model::plan::refine::feature_cosine;
use crate::model::plan::window::horizontal_texture;
use crate::warp::Target;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// Whose disparities teach (`train.proxy_teacher`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProxyTeacher {
    /// The network's own output, post-processed as at inference (`hnet-plan`).
    #[default]
    Own,
    /// A frozen `hnet-plan` at its initialisation, post-processed (`train/matcher.rs`): a matcher
    /// without trained weights, as Tonioni et al. (2017) teach with a classical one. It gives
    /// networks without post-processing stages, such as the paper's `hnet`, confident matches.
    Matcher,
}

/// How strongly, and from which matches, the network learns from the teacher.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProxyConfig {
    /// Weight of the proxy term beside Eq. 9's total.
    pub weight: f64,
    /// Left-right check threshold (image pixels) a teacher pixel must pass to be used.
    pub check_px: f64,
    /// The teacher fills the pixels that fail the check and teaches all of them (`train.proxy_fill`).
    pub fill: bool,
    /// Only the full-resolution output is pulled (`train.proxy_full_only`).
    pub full_only: bool,
    /// The side strips one camera does not see are taught too (`train.proxy_unseen_sides`).
    pub unseen_sides: bool,
    /// Whose disparities teach (`train.proxy_teacher`).
    pub teacher: ProxyTeacher,
    /// Pixels whose window has less horizontal texture than this are not taught
    /// (`train.proxy_min_texture`; 0 = all are).
    pub min_texture: f64,
    /// Taught pixels of a repeated pattern leave the photometric term (`train.proxy_decides_repeated`).
    pub decides_repeated: bool,
}

/// The teacher's disparities and which of their pixels are confident.
pub struct Proxy {
    /// Network disparity `[2B, 1, H, W]` (left views first).
    pub disp: Tensor,
    /// 1 where the teacher passed its left-right check, else 0 (float, same shape).
    pub mask: Tensor,
    /// Network disparity → pixels: the width the disparities are in units of.
    width: i64,
}

impl Proxy {
    /// From the teacher's full-resolution disparity `disp [2B, 1, H, W]` (network units of an
    /// image `disparity_width` pixels wide), checked left against right.
    pub fn new(disp: &Tensor, disparity_width: i64, check_px: f64) -> Self {
        let px = disp_to_pixels(disp, disparity_width);
        Proxy { disp: disp.detach(), mask: consistent(&px, check_px).to_kind(Kind::Float), width: disparity_width }
    }

    /// From a teacher whose left-right check has already filled the pixels it failed: every pixel
    /// is taught.
    pub fn everywhere(disp: &Tensor, disparity_width: i64) -> Self {
        Proxy { disp: disp.detach(), mask: disp.ones_like(), width: disparity_width }
    }

    /// Also teaches the pixels whose match lies outside the other view: the side strips one camera
    /// does not see, where the teacher reads its border fill and view synthesis has nothing to
    /// say. The pixels inside the image that fail the check stay untaught.
    pub fn teaching_unseen_sides(mut self) -> Self {
        let outside = outside_other_view(&disp_to_pixels(&self.disp, self.width));
        self.mask = self.mask.maximum(&outside.to_kind(Kind::Float));
        self
    }

    /// Leaves untaught the pixels whose [`WINDOW`]×[`WINDOW`] window of `images [2B, 3, H, W]`
    /// (left views first, the teacher's size, in [0, 1]) has less horizontal texture than
    /// `min_texture` ([`horizontal_texture`]). There the teacher's match is a guess that passes its
    /// left-right check as easily as a true one: far ground streaked along the rows, or a wall of
    /// one colour.
    pub fn without_flat_windows(mut self, images: &Tensor, min_texture: f64) -> Self {
        let textured = horizontal_texture(images, WINDOW).ge(min_texture).to_kind(Kind::Float);
        self.mask *= textured;
        self
    }

    /// Fraction of pixels the teacher is sure of.
    pub fn coverage(&self) -> f64 {
        self.mask.mean(Kind::Float).double_value(&[])
    }

    /// Mean over `outputs` (each the (left, right) disparities of one output, any size, upsampled
    /// to the teacher's) of the masked mean |d − d_teacher| in pixels.
    pub fn loss(&self, outputs: &[(Tensor, Tensor)]) -> Tensor {
        let (h, w) = (self.disp.size()[2], self.disp.size()[3]);
        let pixels = self.mask.sum(Kind::Float).clamp_min(1.0);
        let mut total = Tensor::zeros([], (Kind::Float, self.disp.device()));
        for (l, r) in outputs {
            let d = Tensor::cat(&[l, r], 0).upsample_bilinear2d([h, w], false, None, None);
            total += (disp_to_pixels(&(d - &self.disp).abs(), self.width) * &self.mask).sum(Kind::Float) / &pixels;
        }
        total / outputs.len().max(1) as f64
    }
}

impl Proxy {
    /// MC-CNN's training of matching features (Žbontar & LeCun 2016) with the teacher's confident
    /// matches for labels: on each confident pixel, the cosine of its feature vector with the
    /// other view's at the teacher's match, averaged over the window propagation compares
    /// ([`WINDOW`]), must beat the cosine at each of [`NEGATIVE_OFFSETS`] from it by
    /// [`FEATURE_MARGIN`] (a hinge). Propagation compares candidates from anywhere in
    /// the band, which a loss on the last ±2 px step alone never teaches the features to tell
    /// apart. `feats [2B, C, H, W]` at the teacher's size.
    pub fn feature_margin(&self, feats: &Tensor) -> Tensor {
        let px = disp_to_pixels(&self.disp, self.width);
        let b = px.size()[0] / 2;
        let (left, right) = (px.narrow(0, 0, b), px.narrow(0, b, b));
        let cosine = feature_cosine(feats, WINDOW);
        let cosine_at = |offset: f64| {
            Tensor::cat(
                &[cosine(true, &(&left + offset), Target::Left), cosine(false, &(&right + offset), Target::Right)],
                0,
            )
        };
        let positive = cosine_at(0.0);
        let hinge = NEGATIVE_OFFSETS
            .iter()
            .map(|&o| (cosine_at(o) - &positive + FEATURE_MARGIN).relu())
            .fold(Tensor::zeros_like(&positive), |a, h| a + h);
        let pixels = self.mask.sum(Kind::Float).clamp_min(1.0);
        (hinge * &self.mask).sum(Kind::Float) / pixels / NEGATIVE_OFFSETS.len() as f64
    }
}

/// Wrong disparities, in pixels from the teacher's, that the features must score below it.
pub const NEGATIVE_OFFSETS: [f64; 6] = [-16.0, -6.0, -3.0, 3.0, 6.0, 16.0];
/// How much more the true match's cosine must be than a wrong one's.
pub const FEATURE_MARGIN: f64 = 0.2;

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    const H: i64 = 2;
    const W: i64 = 16;

    /// Left and right views `[2, 1, H, W]` (network units) of a constant 4 px shift, except the
    /// right view's column 8, which reads 9 px.
    fn shift_with_an_outlier() -> Tensor {
        let px = Tensor::full([2, 1, H, W], 4.0, (Kind::Float, Device::Cpu));
        let _ = px.narrow(0, 1, 1).narrow(3, 8, 1).fill_(9.0);
        px * crate::model::depth::pixels_to_disp(1.0, W)
    }

    #[test]
    fn only_confident_pixels_pull_and_a_perfect_student_costs_nothing() {
        // The views agree but at the right view's outlier: the left pixels that land there fail
        // the check.
        let teacher = Proxy::new(&shift_with_an_outlier(), W, 1.0);
        let mask = teacher.mask.get(0).get(0);
        assert_eq!(mask.get(0).int64_value(&[12]), 0, "left x 12 lands on the right view's outlier at 8");
        assert_eq!(mask.get(0).int64_value(&[6]), 1);
        assert_eq!(mask.get(0).int64_value(&[2]), 0, "left x 2 - 4 px falls outside the right image");
        let same = (teacher.disp.narrow(0, 0, 1), teacher.disp.narrow(0, 1, 1));
        assert!(teacher.loss(&[(same.0.shallow_clone(), same.1.shallow_clone())]).double_value(&[]) < 1e-6);
        // A student 1.5× off everywhere (6 px for 4 px) costs 2 px on the confident pixels,
        // whatever the others read.
        let off = (&same.0 * 1.5, &same.1 * 1.5);
        assert!((teacher.loss(&[off]).double_value(&[]) - 2.0).abs() < 1e-4);
    }

    #[test]
    fn teaching_the_unseen_sides_adds_their_strips_and_nothing_inside() {
        let checked = Proxy::new(&shift_with_an_outlier(), W, 1.0);
        let teacher = Proxy::new(&shift_with_an_outlier(), W, 1.0).teaching_unseen_sides();
        let (left, right) = (teacher.mask.get(0).get(0).get(0), teacher.mask.get(1).get(0).get(0));
        // 4 px: left columns 0..4 match left of the right image, right columns 12..16 right of
        // the left one (the right view's 9 px column 8 lands at 17, outside too).
        for x in 0..4 {
            assert_eq!(left.int64_value(&[x]), 1, "left x {x}");
            assert_eq!(right.int64_value(&[W - 1 - x]), 1, "right x {}", W - 1 - x);
        }
        assert_eq!(right.int64_value(&[8]), 1, "the outlier's match is outside the left image");
        assert_eq!(left.int64_value(&[12]), 0, "left x 12 fails the check inside the image and stays untaught");
        // Nothing the check kept is lost, and only the strips are added.
        assert!(teacher.mask.ge_tensor(&checked.mask).all().int64_value(&[]) == 1);
        let added = (&teacher.mask - &checked.mask).sum(Kind::Float).double_value(&[]);
        let outside = outside_other_view(&disp_to_pixels(&teacher.disp, W)).to_kind(Kind::Float);
        assert_eq!(added, (&outside - &outside * &checked.mask).sum(Kind::Float).double_value(&[]));
        assert!(added >= (2 * 4 * H) as f64, "{added}");
    }

    #[test]
    fn flat_windows_stay_untaught_and_textured_ones_keep_their_check() {
        // Random grey in columns 0..8 of both views, one grey from 8 on, as far ground streaked
        // along the rows is: the teacher's confident pixels there are dropped, the others kept.
        tch::manual_seed(3);
        let o = (Kind::Float, Device::Cpu);
        let textured = Tensor::rand([2, 1, H, W / 2], o).expand([2, 3, H, W / 2], false);
        let images = Tensor::cat(&[textured, Tensor::full([2, 3, H, W / 2], 0.5, o)], 3);
        let checked = Proxy::new(&shift_with_an_outlier(), W, 1.0);
        let teacher = Proxy::new(&shift_with_an_outlier(), W, 1.0).without_flat_windows(&images, 0.01);
        let texture = horizontal_texture(&images, WINDOW);
        for view in 0..2 {
            for x in 0..W {
                let (kept, before) =
                    (teacher.mask.int64_value(&[view, 0, 0, x]), checked.mask.int64_value(&[view, 0, 0, x]));
                // A window reaching 3 columns past the edge of the texture sees only one grey.
                if x >= W / 2 + 3 {
                    assert_eq!(kept, 0, "view {view} x {x} is flat");
                } else if texture.double_value(&[view, 0, 0, x]) >= 0.01 {
                    assert_eq!(kept, before, "view {view} x {x} is textured and keeps its check");
                }
            }
        }
        assert!(teacher.coverage() < checked.coverage() && teacher.coverage() > 0.0);
    }

    #[test]
    fn a_filled_teacher_teaches_every_pixel() {
        // The teacher of the test above, its inconsistent pixels taken as filled: a student 1.5×
        // off everywhere costs 2 px on every pixel, those the check would fail included, and the
        // coverage is whole.
        let teacher = Proxy::everywhere(&shift_with_an_outlier(), W);
        assert_eq!(teacher.coverage(), 1.0);
        let student = (teacher.disp.narrow(0, 0, 1) * 1.5, teacher.disp.narrow(0, 1, 1) * 1.5);
        // Mean of 0.5 · d over all pixels: 2 px, but 4.5 px at the right view's 9 px column.
        let expected = (2.0 * (2 * H * W - H) as f64 + 4.5 * H as f64) / (2 * H * W) as f64;
        assert!((teacher.loss(&[student]).double_value(&[]) - expected).abs() < 1e-4);
    }

    #[test]
    fn features_that_tell_the_match_from_wrong_ones_cost_nothing_and_constant_ones_cost_the_margin() {
        // A constant 4 px shift: right(x) = left(x + 4), in 64 random channels.
        tch::manual_seed(12);
        let (h, w) = (2, 48);
        let o = (Kind::Float, Device::Cpu);
        let wide = Tensor::randn([1, 64, h, w + 4], o);
        let feats = Tensor::cat(&[wide.narrow(3, 0, w), wide.narrow(3, 4, w)], 0);
        let unit = crate::model::depth::pixels_to_disp(1.0, w);
        let teacher = Proxy::new(&Tensor::full([2, 1, h, w], 4.0 * unit, o), w, 1.0);
        let distinct = teacher.feature_margin(&feats).double_value(&[]);
        // Next to the sides a wrong offset can sample the same border column as the match.
        assert!(distinct < 0.02, "distinct features cost {distinct}");
        let constant = teacher.feature_margin(&Tensor::ones([2, 64, h, w], o)).double_value(&[]);
        assert!((constant - FEATURE_MARGIN).abs() < 1e-5, "constant features cost {constant}");
        // Unrelated views cost something, and the gradient reaches the features.
        let unrelated = Tensor::randn([2, 64, h, w], o).set_requires_grad(true);
        let loss = teacher.feature_margin(&unrelated);
        loss.backward();
        assert!(loss.double_value(&[]) > 0.05);
        assert!(unrelated.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "no gradient to the features");
    }
}
