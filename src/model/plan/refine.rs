//! Beyond the paper (`hnet-plan`): refinement of the plan's coarse read-out on a finer grid. For
//! each pixel, the other view's features are sampled at the coarse match shifted by δ = −R … R
//! pixels (bilinear, along the epipolar line), compared with the pixel's own features (cosine), and
//! the disparity moves by the softmax-weighted mean δ: a local cost volume around the estimate, as
//! coarse-to-fine stereo networks refine, which gives sub-pixel steps the 1/4 plan cannot.
use super::propagation::{propagate_cpu, Similarity};
use super::window::{box_mean, unit_vectors};
use crate::warp::{reconstruct, Target};
use tch::{Kind, Tensor};

/// Sharpness of the softmax over δ applied to cosine similarities in [−1, 1].
pub const SIMILARITY_SCALE: f64 = 10.0;

/// `feats [2B, C, h, w]` (left views first), `disp_px [2B, 1, h, w]` in pixels of this grid;
/// returns the refined disparity in the same units. Similarity: the features' cosine, averaged over
/// a `window`×`window` neighbourhood (1 = none; cost aggregation, as block matching averages over a
/// window: per-pixel cosines of learned full-resolution features choose noisily, one speckle per
/// pixel).
pub fn refine(feats: &Tensor, disp_px: &Tensor, radius: i64, window: i64) -> Tensor {
    step_towards_best_match(disp_px, radius, feature_cosine(feats, window))
}

/// The cosine of each pixel's feature vector with the other view's at its match x ∓ d (sampled
/// bilinearly), averaged over a `window`×`window` neighbourhood (1 = none):
/// `similarity(left_view, d [B, 1, h, w], target) → [B, 1, h, w]` in [−1, 1].
pub(crate) fn feature_cosine(feats: &Tensor, window: i64) -> impl Fn(bool, &Tensor, Target) -> Tensor {
    let b = feats.size()[0] / 2;
    let f = unit_vectors(feats);
    let (fl, fr) = (f.narrow(0, 0, b), f.narrow(0, b, b));
    move |left_view, d, target| {
        let (own, other) = if left_view { (&fl, &fr) } else { (&fr, &fl) };
        box_mean((own * reconstruct(other, d, target)).sum_dim_intlist(1i64, true, Kind::Float), window)
    }
}

/// [`refine`] on the images `[2B, 3, H, W]` themselves: the similarity is the zero-mean normalised
/// cross-correlation (ZNCC) of `patch`×`patch` windows, computed with box filters over the other
/// view sampled at each shift (3 channels per shift instead of 3·patch² for patch vectors).
pub fn refine_on_images(images: &Tensor, disp_px: &Tensor, radius: i64, patch: i64) -> Tensor {
    step_towards_best_match(disp_px, radius, window_zncc(images, patch))
}

/// The ZNCC of each pixel's `patch`×`patch` window with the other view's window at its match
/// x ∓ d: `similarity(left_view, d [B, 1, H, W], target) → [B, 1, H, W]` in [−1, 1].
pub(crate) fn window_zncc(images: &Tensor, patch: i64) -> impl Fn(bool, &Tensor, Target) -> Tensor {
    let b = images.size()[0] / 2;
    let window_mean = move |t: &Tensor| box_mean(t.shallow_clone(), patch);
    let sum_channels = |t: Tensor| t.sum_dim_intlist(1i64, true, Kind::Float);
    let (il, ir) = (images.narrow(0, 0, b), images.narrow(0, b, b));
    // Each view's own window statistics: mean and variance (summed over channels).
    let stats = |i: &Tensor| {
        let mean = window_mean(i);
        let var = sum_channels(window_mean(&i.square()) - mean.square()).clamp_min(0.0);
        (mean, var)
    };
    let (own_l, own_r) = (stats(&il), stats(&ir));
    move |left_view, d, target| {
        let (own, (own_mean, own_var), other) = if left_view { (&il, &own_l, &ir) } else { (&ir, &own_r, &il) };
        let j = reconstruct(other, d, target);
        let j_mean = window_mean(&j);
        // Window means are linear, so the channel sums of j² and own·j are pooled as one plane each.
        // Variances clamped at zero (rounding makes flat windows slightly negative) and a floor
        // under their product: flat windows (sky) get a similarity near 0, never NaN.
        let j_var = (window_mean(&sum_channels(j.square())) - sum_channels(j_mean.square())).clamp_min(0.0);
        let cov = window_mean(&sum_channels(own * &j)) - sum_channels(own_mean * &j_mean);
        cov / (own_var * j_var).clamp_min(1e-6).sqrt()
    }
}

/// Propagation, as PatchMatch stereo spreads good matches (Bleyer et al. 2011): each pixel also
/// tries the disparities found `jump` pixels away to its left, right, top and bottom and keeps the
/// one whose image window matches best (ZNCC), so a background pixel next to a near object takes
/// the background's disparity instead of the blend of both that upsampling a coarse map gives.
/// One round per entry of `jumps`, in order, and `sweeps` passes over them: long jumps first reach
/// across a wide halo (a wheel's spokes), short ones settle the edge, as jump flooding does.
/// `images [2B, 3, H, W]`, `disp_px [2B, 1, H, W]` (left views first).
pub fn propagate_on_images(images: &Tensor, disp_px: &Tensor, patch: i64, jumps: &[i64], sweeps: i64) -> Tensor {
    propagate(images, disp_px, Similarity::Zncc { patch }, jumps, sweeps)
}

/// [`propagate_on_images`] with learned features `[2B, C, H, W]` (`model/plan/fine.rs`) compared by
/// their cosine averaged over `window`×`window` pixels instead of image windows.
pub fn propagate_on_features(feats: &Tensor, disp_px: &Tensor, window: i64, jumps: &[i64], sweeps: i64) -> Tensor {
    propagate(feats, disp_px, Similarity::Cosine { window }, jumps, sweeps)
}

/// Propagation on the CPU by one pass per round (`model/plan/propagation.rs`), elsewhere through
/// libtorch's ops.
fn propagate(maps: &Tensor, disp_px: &Tensor, similarity: Similarity, jumps: &[i64], sweeps: i64) -> Tensor {
    match maps.device() {
        tch::Device::Cpu => propagate_cpu(maps, disp_px, similarity, jumps, sweeps),
        _ => propagate_with_libtorch(maps, disp_px, similarity, jumps, sweeps),
    }
}

/// [`propagate_on_images`] or [`propagate_on_features`] through libtorch's ops (any device).
pub(super) fn propagate_with_libtorch(
    maps: &Tensor,
    disp_px: &Tensor,
    similarity: Similarity,
    jumps: &[i64],
    sweeps: i64,
) -> Tensor {
    // The maps' own window statistics are the same in every round: computed once.
    match similarity {
        Similarity::Zncc { patch } => rounds(&window_zncc(maps, patch), disp_px, jumps, sweeps),
        Similarity::Cosine { window } => rounds(&feature_cosine(maps, window), disp_px, jumps, sweeps),
    }
}

fn rounds(
    similarity: &impl Fn(bool, &Tensor, Target) -> Tensor,
    disp_px: &Tensor,
    jumps: &[i64],
    sweeps: i64,
) -> Tensor {
    let rounds = (0..sweeps).flat_map(|_| jumps.iter().copied());
    rounds.fold(disp_px.shallow_clone(), |d, jump| propagation_round(similarity, &d, jump))
}

/// One round of [`propagate_on_images`]: the pixel's own disparity and its four neighbours' at
/// distance `jump` (the 3×3 offsets with diagonals cost 1.8× as much and measured 0.004 worse on
/// held-out pairs with jumps; docs/experiments.md §12).
fn propagation_round(similarity: &impl Fn(bool, &Tensor, Target) -> Tensor, disp_px: &Tensor, jump: i64) -> Tensor {
    let b = disp_px.size()[0] / 2;
    let candidates = neighbour_candidates(disp_px, jump);
    let pick = |left_view: bool, target: Target, range: (i64, i64)| {
        let cands: Vec<Tensor> = candidates.iter().map(|c| c.narrow(0, range.0, range.1)).collect();
        // The choice has no gradient (an argmax), so its scores are computed without a graph; the
        // chosen disparity keeps its own. A running maximum, where the first best candidate wins
        // as in an argmax: an argmax across five channels took 22 ms here, this a fraction of one.
        let scores: Vec<Tensor> = tch::no_grad(|| cands.iter().map(|c| similarity(left_view, c, target)).collect());
        let (mut best, mut chosen) = (scores[0].shallow_clone(), cands[0].shallow_clone());
        for (cand, score) in cands.iter().zip(&scores).skip(1) {
            let better = score.gt_tensor(&best);
            chosen = cand.where_self(&better, &chosen);
            best = score.maximum(&best);
        }
        chosen
    };
    Tensor::cat(&[pick(true, Target::Left, (0, b)), pick(false, Target::Right, (b, b))], 0)
}

/// A round's candidates for every pixel of `disp_px [N, 1, H, W]`: its own disparity, then its
/// neighbours' `jump` pixels to the left, right, top and bottom (replicated at the borders).
pub(crate) fn neighbour_candidates(disp_px: &Tensor, jump: i64) -> Vec<Tensor> {
    let (h, w) = (disp_px.size()[2], disp_px.size()[3]);
    let padded = disp_px.pad([jump, jump, jump, jump], "replicate", None);
    [(0, 0), (0, -jump), (0, jump), (-jump, 0), (jump, 0)]
        .iter()
        .map(|&(dy, dx)| padded.narrow(2, jump + dy, h).narrow(3, jump + dx, w))
        .collect()
}

/// The shifts δ = −`radius` … `radius` (pixels) that a step compares around each disparity.
pub(crate) fn step_shifts(radius: i64) -> Vec<f64> {
    (-radius..=radius).map(|d| d as f64).collect()
}

/// The refinement step shared by both similarities: for each view, `similarity(left_view, d + δ,
/// target)` `[B, 1, h, w]` at δ = −R … R, a softmax over δ, and the disparity moved by its mean δ.
fn step_towards_best_match(
    disp_px: &Tensor,
    radius: i64,
    similarity: impl Fn(bool, &Tensor, Target) -> Tensor,
) -> Tensor {
    let b = disp_px.size()[0] / 2;
    let (dl, dr) = (disp_px.narrow(0, 0, b), disp_px.narrow(0, b, b));
    let shifts = step_shifts(radius);
    let offsets = Tensor::from_slice(&shifts).to_kind(Kind::Float).to_device(disp_px.device()).view([1, -1, 1, 1]);
    // Left pixels match right ones at x − d; right pixels match left ones at x + d.
    let step = |left_view: bool, d: &Tensor, target: Target| {
        let s: Vec<Tensor> = shifts.iter().map(|&delta| similarity(left_view, &(d + delta), target)).collect();
        let weights = (Tensor::cat(&s, 1) * SIMILARITY_SCALE).softmax(1, Kind::Float);
        d + (weights * &offsets).sum_dim_intlist(1i64, true, Kind::Float)
    };
    Tensor::cat(&[step(true, &dl, Target::Left), step(false, &dr, Target::Right)], 0).clamp_min(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn refinement_moves_a_coarse_estimate_to_the_true_shift() {
        tch::manual_seed(1);
        let d = 6;
        let wide = Tensor::randn([1, 16, 4, 48 + d], (Kind::Float, Device::Cpu));
        let feats = Tensor::cat(&[wide.narrow(3, 0, 48), wide.narrow(3, d, 48)], 0); // left x ↔ right x − 6
        let coarse = Tensor::full([2, 1, 4, 48], 4.0, (Kind::Float, Device::Cpu)); // 2 px off
        let fine = refine(&feats, &coarse, 3, 1);
        let left = fine.get(0).narrow(2, 8, 40);
        let right = fine.get(1).narrow(2, 0, 40);
        for t in [left, right] {
            let err = (t - d as f64).abs().mean(Kind::Float).double_value(&[]);
            assert!(err < 0.3, "mean error {err} px after refinement (2 px before)");
        }
    }

    #[test]
    fn image_windows_refine_a_shift_on_the_image_grid_whatever_the_brightness() {
        tch::manual_seed(3);
        let d = 5;
        let wide = Tensor::rand([1, 3, 8, 64 + d], (Kind::Float, Device::Cpu));
        // The right view is darker and offset: ZNCC of zero-mean patches ignores both.
        let pair = Tensor::cat(&[wide.narrow(3, 0, 64), wide.narrow(3, d, 64) * 0.5 + 0.2], 0); // left x ↔ right x − 5
        let mut disp = Tensor::full([2, 1, 8, 64], 3.5, (Kind::Float, Device::Cpu));
        for _ in 0..3 {
            disp = refine_on_images(&pair, &disp, 2, 5);
        }
        let err = (disp.get(0).narrow(2, 10, 50) - d as f64).abs().mean(Kind::Float).double_value(&[]);
        assert!(err < 0.3, "mean error {err} px after refining on image patches (1.5 px before)");
    }

    /// A `[2, 3, h, w]` pair: background at 2 px left of x = 24, a near surface at 8 px from there
    /// on; the right view is rendered from both (the near surface hides the background's x 18..24
    /// matches).
    fn edge_scene(h: i64, w: i64) -> Tensor {
        tch::manual_seed(4);
        let texture = || Tensor::rand([1, 3, h, w + 8], (Kind::Float, Device::Cpu));
        edge_scene_of(&texture(), &texture(), w)
    }

    /// The edge scene's layout `[2, C, h, w]` from a background and a near surface `[1, C, h, w + 8]`.
    fn edge_scene_of(bg: &Tensor, fg: &Tensor, w: i64) -> Tensor {
        let left = Tensor::cat(&[bg.narrow(3, 0, 24), fg.narrow(3, 24, w - 24)], 3);
        let right = Tensor::cat(&[bg.narrow(3, 2, 16), fg.narrow(3, 24, w - 16)], 3); // x_r = x − d
        Tensor::cat(&[&left, &right], 0)
    }

    /// The edge scene's coarse start `[2, 1, h, w]`, a ramp 2 → 8 over x 18..30 as upsampling a
    /// coarse map blends an edge (the right view's half is not checked), and the left view's
    /// mean error near the edge (x 12..18 and 24..30) over `rows`.
    fn blended_edge(h: i64, w: i64, rows: (i64, i64)) -> (Tensor, impl Fn(&Tensor) -> f64) {
        let x = Tensor::arange(w, (Kind::Float, Device::Cpu));
        let ramp = ((&x - 18.0) / 12.0).clamp(0.0, 1.0) * 6.0 + 2.0;
        let disp = ramp.view([1, 1, 1, w]).expand([2, 1, h, w], false).contiguous();
        let truth = x.ge(24.0).to_kind(Kind::Float) * 6.0 + 2.0;
        let err = move |d: &Tensor| {
            let e = (d.get(0).get(0).narrow(0, rows.0, rows.1) - &truth).abs();
            let near_edge = Tensor::cat(&[e.narrow(1, 12, 6), e.narrow(1, 24, 6)], 1);
            near_edge.mean(Kind::Float).double_value(&[])
        };
        (disp, err)
    }

    #[test]
    fn propagation_sharpens_a_blended_edge() {
        let (h, w) = (16i64, 64i64);
        let images = edge_scene(h, w);
        // Visible pixels near the edge, away from the image sides and the rows' ends.
        let (disp, err) = blended_edge(h, w, (3, h - 6));
        let out = propagate_on_images(&images, &disp, 5, &[4], 3);
        let (before, after) = (err(&disp), err(&out));
        assert!(before > 0.5 && after < 0.2, "mean error near the edge {before:.2} px → {after:.2} px");
    }

    #[test]
    fn propagation_on_features_sharpens_a_blended_edge() {
        // The edge scene's layout in 16 random feature channels instead of RGB: cosine of the
        // pixels' own vectors, no windows.
        let (h, w) = (8i64, 64i64);
        tch::manual_seed(5);
        let texture = || Tensor::randn([1, 16, h, w + 8], (Kind::Float, Device::Cpu));
        let feats = edge_scene_of(&texture(), &texture(), w);
        let (disp, err) = blended_edge(h, w, (0, h));
        let out = propagate_on_features(&feats, &disp, 1, &[4], 3);
        let (before, after) = (err(&disp), err(&out));
        assert!(before > 0.5 && after < 0.05, "mean error near the edge {before:.2} px → {after:.2} px");
    }

    #[test]
    fn long_jumps_cross_a_halo_wider_than_short_rounds_reach() {
        // The edge scene started with the near surface's 8 px spread over the background from
        // x = 2 on: a 22 px halo, as a coarse map leaves around a thin object.
        let (h, w) = (16i64, 64i64);
        let images = edge_scene(h, w);
        let x = Tensor::arange(w, (Kind::Float, Device::Cpu));
        let start = x.ge(2.0).to_kind(Kind::Float) * 6.0 + 2.0;
        let disp = start.view([1, 1, 1, w]).expand([2, 1, h, w], false).contiguous();
        // Mean error over the halo's visible background, x 4..16 (x 18..24 is hidden in the right
        // view and has no match to find), away from the top and bottom rows.
        let halo_err = |d: &Tensor| {
            (d.get(0).get(0).narrow(0, 3, h - 6).narrow(1, 4, 12) - 2.0).abs().mean(Kind::Float).double_value(&[])
        };
        let jumps = halo_err(&propagate_on_images(&images, &disp, 5, &[16, 8], 1));
        let short = halo_err(&propagate_on_images(&images, &disp, 5, &[4], 2));
        assert!(
            jumps < 0.2 && short > 1.0,
            "halo error after 2 rounds: {jumps:.2} px with jumps of 16 and 8 px, {short:.2} px with 4 px ones"
        );
    }

    #[test]
    fn flat_windows_give_finite_disparities_and_gradients() {
        // A flat band (zero variance, as the sky) next to texture: no NaN forward or backward.
        tch::manual_seed(6);
        let textured = Tensor::rand([2, 3, 8, 32], (Kind::Float, Device::Cpu));
        let images = Tensor::cat(&[Tensor::full([2, 3, 8, 32], 0.7, (Kind::Float, Device::Cpu)), textured], 3);
        let disp = Tensor::full([2, 1, 8, 64], 2.0, (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let out = refine_on_images(&images, &disp, 2, 5);
        assert_eq!(out.isfinite().all().int64_value(&[]), 1, "non-finite refined disparity");
        out.sum(Kind::Float).backward();
        assert_eq!(disp.grad().isfinite().all().int64_value(&[]), 1, "non-finite gradient");
    }
}
