//! Tests of the fused photometric term: its value and gradient against the autograd path.
use crate::loss::{stereo_loss_by, LossConfig, PhotometricPath};
use tch::{Device, Kind, Tensor};

/// The loss and its gradients with respect to every disparity map, by `path`.
fn loss_and_grads(
    path: PhotometricPath,
    cfg: &LossConfig,
    disps: &[Tensor],
    l: &Tensor,
    r: &Tensor,
) -> (f64, Vec<Tensor>) {
    let leaves: Vec<Tensor> = disps.iter().map(|d| d.detach().set_requires_grad(true)).collect();
    let pairs: Vec<(Tensor, Tensor)> = leaves
        .iter()
        .map(|d| (d.narrow(0, 0, d.size()[0] / 2), d.narrow(0, d.size()[0] / 2, d.size()[0] / 2)))
        .collect();
    tch::manual_seed(11); // the same tie-breaking noise for both paths
    let terms = stereo_loss_by(path, cfg, &pairs, l, r, None);
    let refs: Vec<&Tensor> = leaves.iter().collect();
    let grads = Tensor::run_backward(&[&terms.total], &refs, false, false);
    (terms.total.double_value(&[]), grads)
}

#[test]
fn fused_value_and_gradient_match_autograd() {
    // Sizes down to 2×2 (where both reflections fold onto one row or column) and 3 rows
    // (where the middle row takes both folds); disparities that sample beyond both borders.
    let o = (Kind::Float, Device::Cpu);
    for (seed, (h, w)) in [(2i64, 2i64), (3, 5), (4, 7), (16, 48), (11, 30)].into_iter().enumerate() {
        for automask in [false, true] {
            tch::manual_seed(seed as i64);
            let (l, r) = (Tensor::rand([2, 3, h, w], o), Tensor::rand([2, 3, h, w], o));
            let scales = if h >= 8 { 3 } else { 1 };
            let cfg = LossConfig {
                ssim_weight: 0.85,
                smoothness: 1e-3,
                smoothness_order: crate::loss::smoothness::SmoothnessOrder::First,
                scales,
                automask,
                disparity_width: None,
                proxy: None,
                lr_consistency: 0.0,
                candidate_choice: 0.0,
                census: 0.0,
                learned_fill_choice: crate::model::plan::learned_fill::ChoiceTaught::Moved,
            };
            // Network disparities whose pixels span −0.3 w … 1.3 w: some samples fall off each side.
            let unit = crate::model::depth::disp_to_pixels(&Tensor::from(1.0f32), w).double_value(&[]);
            let disps: Vec<Tensor> = (0..scales)
                .map(|s| (Tensor::rand([4, 1, (h >> s).max(1), (w >> s).max(1)], o) * 1.6 - 0.3) * (w as f64 / unit))
                .collect();
            let (a, ga) = loss_and_grads(PhotometricPath::Autograd, &cfg, &disps, &l, &r);
            let (f, gf) = loss_and_grads(PhotometricPath::Fused, &cfg, &disps, &l, &r);
            assert!((a - f).abs() <= 1e-5 * a.abs(), "{h}×{w} automask {automask}: loss {f} fused vs {a}");
            for (s, (ga, gf)) in ga.iter().zip(&gf).enumerate() {
                let scale = ga.abs().max().double_value(&[]);
                let diff = (ga - gf).abs().max().double_value(&[]);
                assert!(scale > 0.0, "{h}×{w} scale {s}: no gradient");
                assert!(
                    diff <= 1e-4 * scale,
                    "{h}×{w} automask {automask} scale {s}: gradients differ by {diff} (largest {scale})"
                );
            }
        }
    }
}

#[test]
fn images_that_need_a_gradient_take_the_autograd_path() {
    let o = (Kind::Float, Device::Cpu);
    let (l, r) = (Tensor::rand([1, 3, 4, 4], o), Tensor::rand([1, 3, 4, 4], o));
    assert_eq!(PhotometricPath::for_images(&l, &r), PhotometricPath::Fused);
    assert_eq!(PhotometricPath::for_images(&l.set_requires_grad(true), &r), PhotometricPath::Autograd);
    assert_eq!(
        PhotometricPath::for_images(&l.to_kind(Kind::Double), &r.to_kind(Kind::Double)),
        PhotometricPath::Autograd
    );
}
