//! Per-scale fusion of the Siamese branches (§3.1): the two branches' maps are concatenated
//! and each branch gets its own 3×3 convolution (separate weights) over the concatenation. The
//! fused map is added to the branch's own (a residual whose convolution starts at zero), so a
//! fresh SE-SD computes exactly what the backbone does and the fusion learns what to add.
use super::layers::{split_views, ReflectConv3x3};
use tch::{nn, nn::Module, Tensor};

#[derive(Debug)]
pub struct StereoFusion {
    left: ReflectConv3x3,
    right: ReflectConv3x3,
}

impl StereoFusion {
    pub fn new(vs: nn::Path, channels: i64) -> Self {
        let zero = |p: nn::Path| {
            let mut c = ReflectConv3x3::new(p, 2 * channels, channels);
            c.init_head(0.0, 0.0);
            c
        };
        StereoFusion { left: zero(&vs / "left"), right: zero(&vs / "right") }
    }
}

impl Module for StereoFusion {
    /// `[2B, C, H, W]` (left, right) → fused `[2B, C, H, W]` (left, right).
    fn forward(&self, x: &Tensor) -> Tensor {
        let (l, r) = split_views(x);
        let both = Tensor::cat(&[&l, &r], 1);
        Tensor::cat(&[&l + self.left.forward(&both).elu(), &r + self.right.forward(&both).elu()], 0)
    }
}
