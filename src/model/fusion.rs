//! Per-scale fusion of the Siamese branches (§3.1): the two branches' maps are concatenated
//! and each branch gets its own 3×3 convolution (separate weights) over the concatenation.
use super::layers::{split_views, ReflectConv3x3};
use tch::{nn, nn::Module, Tensor};

#[derive(Debug)]
pub struct StereoFusion {
    left: ReflectConv3x3,
    right: ReflectConv3x3,
}

impl StereoFusion {
    pub fn new(vs: nn::Path, channels: i64) -> Self {
        StereoFusion {
            left: ReflectConv3x3::new(&vs / "left", 2 * channels, channels),
            right: ReflectConv3x3::new(&vs / "right", 2 * channels, channels),
        }
    }
}

impl Module for StereoFusion {
    /// `[2B, C, H, W]` (left, right) → fused `[2B, C, H, W]` (left, right).
    fn forward(&self, x: &Tensor) -> Tensor {
        let (l, r) = split_views(x);
        let both = Tensor::cat(&[l, r], 1);
        Tensor::cat(&[self.left.forward(&both).elu(), self.right.forward(&both).elu()], 0)
    }
}
