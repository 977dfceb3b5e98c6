//! Per-scale fusion of the Siamese branches (§3.1): the two branches' maps are concatenated
//! and each branch gets its own 3×3 convolution (separate weights) over the concatenation.
//! Two forms ([`Fusion`]):
//! - `concat`, the paper's: each branch's map is replaced by its convolution of the pair, so a
//!   fresh network already mixes the views and the decoder reads both from the first step;
//! - `gated`: the fused map is added to the branch's own through a per-channel gate that starts
//!   at zero (ReZero/LayerScale), so a fresh SE-SD computes exactly what the backbone does and the
//!   fusion fades in. A network trained by view synthesis can stay monocular in this form: the
//!   gates' gradients are small while a monocular prior already lowers the loss.
use super::config::Fusion;
use super::layers::{split_views, ReflectConv3x3};
use tch::{nn, nn::Module, Tensor};

#[derive(Debug)]
pub struct StereoFusion {
    left: ReflectConv3x3,
    right: ReflectConv3x3,
    /// Per-channel gates `[1, C, 1, 1]` of the fused maps, starting at zero (`gated` only).
    gates: Option<(Tensor, Tensor)>,
}

impl StereoFusion {
    pub fn new(vs: nn::Path, channels: i64, form: Fusion) -> Self {
        StereoFusion {
            left: ReflectConv3x3::new(&vs / "left", 2 * channels, channels),
            right: ReflectConv3x3::new(&vs / "right", 2 * channels, channels),
            gates: (form == Fusion::Gated)
                .then(|| (vs.zeros("gate_left", &[1, channels, 1, 1]), vs.zeros("gate_right", &[1, channels, 1, 1]))),
        }
    }
}

impl Module for StereoFusion {
    /// `[2B, C, H, W]` (left, right) → fused `[2B, C, H, W]` (left, right).
    fn forward(&self, x: &Tensor) -> Tensor {
        let (l, r) = split_views(x);
        let both = Tensor::cat(&[&l, &r], 1);
        let (fused_l, fused_r) = (self.left.forward(&both).elu(), self.right.forward(&both).elu());
        match &self.gates {
            None => Tensor::cat(&[fused_l, fused_r], 0),
            Some((gl, gr)) => Tensor::cat(&[&l + fused_l * gl, &r + fused_r * gr], 0),
        }
    }
}
