//! Window statistics the matching stages share: unit feature vectors and window means.
use tch::{Kind, Tensor};

/// Each pixel's feature vector `[N, C, H, W]` scaled to unit length.
pub fn unit_vectors(feats: &Tensor) -> Tensor {
    feats / feats.square().sum_dim_intlist(1i64, true, Kind::Float).clamp_min(1e-12).sqrt()
}

/// The mean of `t [N, C, H, W]` over each `window`×`window` neighbourhood (those cut by the
/// border average what they hold); 1 = `t` itself.
pub fn box_mean(t: Tensor, window: i64) -> Tensor {
    match window {
        1 => t,
        k => t.avg_pool2d([k, k], [1, 1], [k / 2, k / 2], false, false, None::<i64>),
    }
}
