//! The self-supervised loss of §3.4 (Eq. 7–9): for each of m scales and both views, the
//! disparity is upsampled to the input resolution, the view is reconstructed from the other
//! one (Eq. 7's photometric error) and an edge-aware smoothness term (Eq. 8) is added; the
//! total is averaged over scales and views (Eq. 9).
mod box3;
pub mod candidates;
pub mod census;
pub mod consistency;
pub mod fused;
pub mod photometric;
pub mod proxy;
pub mod repeated;
pub mod smoothness;

use crate::image_io::resize_bilinear;
use crate::model::depth::disp_to_pixels;
use crate::model::plan::learned_fill::ChoiceTaught;
use crate::warp::{reconstruct, Target};
use fused::{photometric_term, FusedView};
use photometric::{photometric_error, SsimTarget};
use smoothness::{edge_aware_smoothness, SmoothnessOrder};
use tch::{Device, Kind, Tensor};

#[derive(Clone, Copy, Debug)]
pub struct LossConfig {
    /// γ of Eq. 7.
    pub ssim_weight: f64,
    /// λ of Eq. 9.
    pub smoothness: f64,
    /// Which derivative Eq. 8 penalises (the paper's: the first).
    pub smoothness_order: SmoothnessOrder,
    /// m of Eq. 9.
    pub scales: usize,
    /// monodepth2's per-pixel minimum with the unwarped source (auto-masking); off in the paper.
    pub automask: bool,
    /// Width whose 0.058·width converts network disparity to pixels; None = the images' width.
    /// Crops of a larger image set it to the full image's width so disparity keeps one meaning.
    pub disparity_width: Option<i64>,
    /// Proxy supervision of the network's own outputs by its full pipeline (`proxy.rs`).
    pub proxy: Option<proxy::ProxyConfig>,
    /// Weight of the left-right disparity consistency term (`consistency.rs`, in pixels); 0 = off.
    pub lr_consistency: f64,
    /// Weight of the candidate-choice loss of the learned full-resolution features
    /// (`candidates.rs`); 0 = off.
    pub candidate_choice: f64,
    /// Weight of the census loss on the full-resolution output (`census.rs`); 0 = off.
    pub census: f64,
    /// Where the learned fill's choice is taught beside the teacher's moves (`FillTraining::loss`).
    pub learned_fill_choice: ChoiceTaught,
}

/// Network disparities `disp` of any size as pixel shifts of the `h`×`w` images the loss compares,
/// upsampled bilinearly; disparities are in units of a `disparity_width` image.
pub fn image_pixels(disp: &Tensor, h: i64, w: i64, disparity_width: i64) -> Tensor {
    disp_to_pixels(&resize_bilinear(disp, h, w), disparity_width)
}

/// The total loss and its two parts (already averaged as in Eq. 9).
pub struct LossTerms {
    pub total: Tensor,
    pub photometric: f64,
    pub smoothness: f64,
}

/// How Eq. 7's photometric error and its gradient are computed: through libtorch's autograd
/// (any device), or in one fused pass on the CPU (`fused.rs`, the same maths, several times faster).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PhotometricPath {
    Autograd,
    Fused,
}

impl PhotometricPath {
    /// Fused for images in CPU memory that need no gradient themselves (always so in training).
    pub fn for_images(left: &Tensor, right: &Tensor) -> Self {
        let data = !left.requires_grad() && !right.requires_grad();
        if data && left.device() == Device::Cpu && left.kind() == Kind::Float && right.kind() == Kind::Float {
            PhotometricPath::Fused
        } else {
            PhotometricPath::Autograd
        }
    }
}

/// One target view's side of the photometric error, the same at every output.
enum ViewStats {
    Autograd(SsimTarget),
    Fused(FusedView),
}

/// Eq. 9. Each entry of `disps` holds the (left, right) network disparities `[B, 1, h_s, w_s]` of
/// one output (a scale, or hnet-plan's read-out); `left`, `right` are the un-jittered input
/// images `[B, 3, H, W]`. Every entry given is used.
pub fn stereo_loss(cfg: &LossConfig, disps: &[(Tensor, Tensor)], left: &Tensor, right: &Tensor) -> LossTerms {
    stereo_loss_by(PhotometricPath::for_images(left, right), cfg, disps, left, right, None)
}

/// [`stereo_loss`] with the photometric error computed by `path`, and, where `left_out
/// [2B, 1, H, W]` (left views first) is true, no photometric error and no gradient from it (the
/// pixels count as explained, as auto-masking's do).
pub fn stereo_loss_by(
    path: PhotometricPath,
    cfg: &LossConfig,
    disps: &[(Tensor, Tensor)],
    left: &Tensor,
    right: &Tensor,
    left_out: Option<&Tensor>,
) -> LossTerms {
    let (h, w) = (left.size()[2], left.size()[3]);
    let mut photo = Tensor::zeros([], (Kind::Float, left.device()));
    let mut smooth = Tensor::zeros([], (Kind::Float, left.device()));
    // Each view's SSIM statistics, and with automasking its identity error, are the same at every
    // output, so they are computed once.
    let b = left.size()[0];
    let views =
        [(left, right, Target::Left, 0), (right, left, Target::Right, b)].map(|(target, source, which, first)| {
            let ssim = (path == PhotometricPath::Autograd || cfg.automask).then(|| SsimTarget::new(target));
            // Pixels the unwarped source already explains (static scene, no parallax) are masked by
            // taking the minimum with the identity error.
            let identity = ssim
                .as_ref()
                .filter(|_| cfg.automask)
                .map(|t| tch::no_grad(|| photometric_error(t, source, cfg.ssim_weight)));
            // A left-out pixel's floor is 0: its error is 0, whatever the disparity.
            let left_out = left_out.map(|m| m.narrow(0, first, b));
            let stats = match path {
                PhotometricPath::Autograd => ViewStats::Autograd(ssim.expect("built for the autograd path")),
                PhotometricPath::Fused => ViewStats::Fused(FusedView::new(target, source)),
            };
            (target, source, which, stats, identity, left_out)
        });
    for (dl, dr) in disps {
        for (disp, (target, source, which, stats, identity, left_out)) in [dl, dr].into_iter().zip(&views) {
            let px = image_pixels(disp, h, w, cfg.disparity_width.unwrap_or(w));
            // A tiny noise breaks ties with the identity error, drawn afresh for each output.
            let floor = identity.as_ref().map(|id| id + Tensor::randn_like(id) * 1e-5);
            let floor = match (floor, left_out) {
                (floor, None) => floor,
                (Some(floor), Some(m)) => Some(floor.masked_fill(m, 0.0)),
                (None, Some(m)) => {
                    Some(Tensor::full([b, 1, h, w], f64::INFINITY, (Kind::Float, left.device())).masked_fill(m, 0.0))
                }
            };
            photo += match stats {
                ViewStats::Autograd(stats) => {
                    let err = photometric_error(stats, &reconstruct(source, &px, *which), cfg.ssim_weight);
                    match &floor {
                        Some(floor) => err.minimum(floor),
                        None => err,
                    }
                    .mean(Kind::Float)
                }
                ViewStats::Fused(view) => {
                    photometric_term(view, &(px * which.shift_sign()), cfg.ssim_weight, floor.as_ref())
                }
            };
            // Smoothness at the head's own resolution, against the image shrunk to it (antialiased),
            // scaled by 1/2^s (the shrink factor) as monodepth2 does so coarse scales do not dominate.
            let (hs, ws) = (disp.size()[2], disp.size()[3]);
            smooth += edge_aware_smoothness(disp, &resize_bilinear(target, hs, ws), cfg.smoothness_order)
                * (ws as f64 / w as f64);
        }
    }
    let n = (2 * disps.len().max(1)) as f64;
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
        LossConfig {
            ssim_weight: 0.85,
            smoothness: 1e-3,
            smoothness_order: SmoothnessOrder::First,
            scales: 4,
            automask: false,
            disparity_width: None,
            proxy: None,
            lr_consistency: 0.0,
            candidate_choice: 0.0,
            census: 0.0,
            learned_fill_choice: ChoiceTaught::Moved,
        }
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
    fn each_view_is_paired_with_its_own_disparity() {
        // A rendered street pair: boxes, poles and walls in front of the ground make the left and
        // right disparity maps differ (occlusion edges sit at different columns).
        use crate::data::synthetic::{SyntheticConfig, SyntheticWorld};
        use crate::data::StereoDataset;
        let world = SyntheticWorld::new(SyntheticConfig { width: 160, height: 64, seed: 3, count: 1 });
        let p = world.get(0).unwrap();
        let w = 160;
        let unit = disp_to_pixels(&Tensor::from(1.0f32), w).double_value(&[]);
        let net_disp = |depth: &Tensor| (p.disparity_px(depth) / unit).unsqueeze(0).unsqueeze(0);
        let (dl, dr) = (net_disp(p.depth_left.as_ref().unwrap()), net_disp(p.depth_right.as_ref().unwrap()));
        assert!((&dl - &dr).abs().max().double_value(&[]) > 0.5 / unit, "the two views' disparities should differ");
        let (l, r) = (p.left.unsqueeze(0), p.right.unsqueeze(0));
        let one = LossConfig { scales: 1, ..cfg() };
        let at =
            |a: &Tensor, b: &Tensor| stereo_loss(&one, &[(a.shallow_clone(), b.shallow_clone())], &l, &r).photometric;
        let truth = at(&dl, &dr);
        for (what, loss) in
            [("swapped", at(&dr, &dl)), ("left halved", at(&(&dl * 0.5), &dr)), ("right halved", at(&dl, &(&dr * 0.5)))]
        {
            assert!(loss > truth * 1.02, "{what}: {loss} vs truth {truth}");
        }
    }

    #[test]
    fn left_out_pixels_cost_nothing_and_get_no_gradient() {
        // At a wrong constant disparity every pixel has an error and a gradient, on both paths;
        // leaving out the left half of the columns takes both away there and nowhere else (but for
        // the two columns beside the cut, which share SSIM's 3×3 windows with the other half).
        let (l, r) = pair(4);
        let one = LossConfig { scales: 1, smoothness: 0.0, ..cfg() };
        let left_out = Tensor::zeros([2, 1, 16, 48], (Kind::Bool, Device::Cpu));
        let _ = left_out.narrow(3, 0, 24).fill_(1);
        for path in [PhotometricPath::Autograd, PhotometricPath::Fused] {
            let grads = |mask: Option<&Tensor>| {
                let d = constant_disps(1.0, 48).swap_remove(0);
                let (dl, dr) = (d.0.set_requires_grad(true), d.1.set_requires_grad(true));
                let terms = stereo_loss_by(path, &one, &[(dl.shallow_clone(), dr.shallow_clone())], &l, &r, mask);
                terms.total.backward();
                (terms.photometric, dl.grad().abs(), dr.grad().abs())
            };
            let (all, gl, gr) = grads(None);
            let (some, ml, mr) = grads(Some(&left_out));
            assert!(some < 0.7 * all && some > 0.3 * all, "{path:?}: {some} of {all}");
            for (g, m) in [(gl, ml), (gr, mr)] {
                assert_eq!(m.narrow(3, 0, 23).max().double_value(&[]), 0.0, "{path:?}");
                assert!(g.narrow(3, 0, 23).sum(Kind::Float).double_value(&[]) > 0.0, "{path:?}");
                let kept = (m.narrow(3, 25, 23) - g.narrow(3, 25, 23)).abs().max().double_value(&[]);
                assert!(kept < 1e-6, "{path:?}: the kept pixels' gradient changed by {kept}");
            }
        }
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
