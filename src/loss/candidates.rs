//! Beyond the paper (`hnet-plan` with `model.fine_features`): the learned full-resolution features
//! taught to choose among propagation's candidates without labels. Propagation keeps, per pixel,
//! the candidate disparity (its own, or a neighbour's `jump` pixels away; and the last step's
//! shifts of ±R px) whose features match best: an argmax, which has no gradient. Here a softmax of
//! the same window-averaged cosines weighs each candidate's photometric error (Eq. 7, averaged
//! over the same window), and the loss is that expected error less the best candidate's: the
//! features learn to rank candidates as the images' own reconstruction does, a matching cost
//! learned as MC-CNN's (Žbontar & LeCun 2016), but self-supervised.
use super::photometric::{photometric_error, SsimTarget};
use crate::model::plan::fine::WINDOW;
use crate::model::plan::refine::{feature_cosine, neighbour_candidates, step_shifts, SIMILARITY_SCALE};
use crate::model::plan::window::box_mean;
use crate::warp::{reconstruct, Target};
use tch::{Kind, Tensor};

/// The candidate-choice loss of `feats [2B, C, H, W]` for `images [2B, 3, H, W]` and the
/// disparities `disp_px [2B, 1, H, W]` (pixels; left views first) whose candidates propagation
/// compares: one set per jump of `jumps` and one of the step's shifts −`radius` … `radius`.
/// The photometric errors are Eq. 7's with γ = `ssim_weight`. Only the features get a gradient.
pub fn candidate_choice(
    feats: &Tensor,
    images: &Tensor,
    disp_px: &Tensor,
    jumps: &[i64],
    radius: i64,
    ssim_weight: f64,
) -> Tensor {
    let b = images.size()[0] / 2;
    let (left, right) = (images.narrow(0, 0, b), images.narrow(0, b, b));
    let targets = (SsimTarget::new(&left), SsimTarget::new(&right));
    let cosine = feature_cosine(feats, WINDOW);
    let disp = disp_px.detach();
    let regret = |left_view: bool, candidates: &[Tensor]| {
        let (target, other, warp, first) =
            if left_view { (&targets.0, &right, Target::Left, 0) } else { (&targets.1, &left, Target::Right, b) };
        let candidates: Vec<Tensor> = candidates.iter().map(|c| c.narrow(0, first, b)).collect();
        let scores: Vec<Tensor> = candidates.iter().map(|c| cosine(left_view, c, warp)).collect();
        let errors: Vec<Tensor> = tch::no_grad(|| {
            let error =
                |c: &Tensor| box_mean(photometric_error(target, &reconstruct(other, c, warp), ssim_weight), WINDOW);
            candidates.iter().map(error).collect()
        });
        let weights = (Tensor::cat(&scores, 1) * SIMILARITY_SCALE).softmax(1, Kind::Float);
        let errors = Tensor::cat(&errors, 1);
        let best = errors.amin(1, true);
        ((weights * &errors).sum_dim_intlist(1i64, true, Kind::Float) - best).mean(Kind::Float)
    };
    let shifts: Vec<Tensor> = step_shifts(radius).into_iter().map(|delta| &disp + delta).collect();
    let sets = jumps.iter().map(|&jump| neighbour_candidates(&disp, jump)).chain(std::iter::once(shifts));
    let terms: Vec<Tensor> = sets.flat_map(|c| [regret(true, &c), regret(false, &c)]).collect();
    Tensor::stack(&terms, 0).mean(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// A textured scene 4 px away: left and right views `[2, 3, H, W]` and random features.
    fn shifted_scene(h: i64, w: i64) -> (Tensor, Tensor) {
        let o = (Kind::Float, Device::Cpu);
        let wide = Tensor::rand([1, 3, h, w + 4], o);
        let images = Tensor::cat(&[wide.narrow(3, 4, w), wide.narrow(3, 0, w)], 0);
        (images, Tensor::randn([2, 8, h, w], o))
    }

    #[test]
    fn features_that_match_like_the_images_choose_the_true_shift_and_cost_little() {
        tch::manual_seed(11);
        let (h, w) = (12, 40);
        let (images, _) = shifted_scene(h, w);
        // Half the rows read the truth (4 px), half 1 px: every jump's set mixes both.
        let o = (Kind::Float, Device::Cpu);
        let rows = Tensor::arange(h, o).view([1, 1, h, 1]).remainder(2.0);
        let disp = (rows * 3.0 + 1.0).expand([2, 1, h, w], false).contiguous();
        // The images themselves as features: their cosine peaks at the true shift.
        let matching = candidate_choice(&(&images - 0.5), &images, &disp, &[1, 2], 2, 0.85).double_value(&[]);
        let constant = candidate_choice(&Tensor::ones([2, 8, h, w], o), &images, &disp, &[1, 2], 2, 0.85);
        let constant = constant.double_value(&[]);
        assert!(matching >= 0.0 && constant >= 0.0, "a regret is never negative: {matching}, {constant}");
        assert!(matching < 0.5 * constant, "matching features {matching} against uninformative ones {constant}");
    }

    #[test]
    fn the_gradient_reaches_the_features_and_nothing_else() {
        tch::manual_seed(12);
        let (images, feats) = shifted_scene(10, 32);
        let feats = feats.set_requires_grad(true);
        let disp = Tensor::full([2, 1, 10, 32], 2.5, (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let loss = candidate_choice(&feats, &images, &disp, &[2], 2, 0.85);
        loss.backward();
        assert!(feats.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "no gradient to the features");
        assert!(!disp.grad().defined(), "the disparity got a gradient");
    }
}
