//! Per-scale fusion of the Siamese branches (§3.1): the two branches' maps are concatenated
//! and each branch gets its own 3×3 convolution (separate weights) over the concatenation. The
//! fused map is added to the branch's own through a per-channel gate that starts at zero
//! (ReZero/LayerScale), so a fresh SE-SD computes exactly what the backbone does and the fusion
//! fades in. (A zero-initialised convolution instead would be moved by Adam by lr per weight in the
//! first step, which over a fan-in of up to 9216 replaces the skip features at once.)
use super::layers::{split_views, ReflectConv3x3};
use tch::{nn, nn::Module, Tensor};

#[derive(Debug)]
pub struct StereoFusion {
    left: ReflectConv3x3,
    right: ReflectConv3x3,
    /// Per-channel gates `[1, C, 1, 1]` of the fused maps, starting at zero.
    gate_left: Tensor,
    gate_right: Tensor,
}

impl StereoFusion {
    pub fn new(vs: nn::Path, channels: i64) -> Self {
        StereoFusion {
            left: ReflectConv3x3::new(&vs / "left", 2 * channels, channels),
            right: ReflectConv3x3::new(&vs / "right", 2 * channels, channels),
            gate_left: vs.zeros("gate_left", &[1, channels, 1, 1]),
            gate_right: vs.zeros("gate_right", &[1, channels, 1, 1]),
        }
    }
}

impl Module for StereoFusion {
    /// `[2B, C, H, W]` (left, right) → fused `[2B, C, H, W]` (left, right).
    fn forward(&self, x: &Tensor) -> Tensor {
        let (l, r) = split_views(x);
        let both = Tensor::cat(&[&l, &r], 1);
        let fused_l = self.left.forward(&both).elu() * &self.gate_left;
        let fused_r = self.right.forward(&both).elu() * &self.gate_right;
        Tensor::cat(&[&l + fused_l, &r + fused_r], 0)
    }
}
