//! ResNet18 encoder (He et al. 2016), written out with torchvision's variable names
//! (`conv1`, `bn1`, `layer1.0.conv1`, …, `layer4.1.downsample.1`) so a torchvision `resnet18`
//! state dict saved as safetensors loads with `VarStore::load`. Multi-scale features as in
//! monodepth2: 1/2 (64), 1/4 (64), 1/8 (128), 1/16 (256), 1/32 (512) channels.
use super::layers::{normalise_image, Conv2d};
use tch::{nn, nn::ModuleT, Tensor};

/// Channels of the five feature levels.
pub const ENCODER_CHANNELS: [i64; 5] = [64, 64, 128, 256, 512];

/// BatchNorm as PyTorch initialises it: weight 1, bias 0 (tch's default draws the weight).
pub fn batch_norm(vs: nn::Path, c: i64) -> nn::BatchNorm {
    let cfg =
        nn::BatchNormConfig { ws_init: nn::Init::Const(1.0), bs_init: nn::Init::Const(0.0), ..Default::default() };
    nn::batch_norm2d(vs, c, cfg)
}

fn conv(vs: nn::Path, c_in: i64, c_out: i64, k: i64, stride: i64, padding: i64) -> Conv2d {
    let cfg = nn::ConvConfig { stride, padding, bias: false, ..Default::default() };
    Conv2d::new(vs, c_in, c_out, k, cfg)
}

/// torchvision's `BasicBlock`: two 3×3 convs with a (possibly downsampling) shortcut.
#[derive(Debug)]
struct BasicBlock {
    conv1: Conv2d,
    bn1: nn::BatchNorm,
    conv2: Conv2d,
    bn2: nn::BatchNorm,
    downsample: Option<(Conv2d, nn::BatchNorm)>,
}

impl BasicBlock {
    fn new(vs: nn::Path, c_in: i64, c_out: i64, stride: i64) -> Self {
        let downsample = (stride != 1 || c_in != c_out).then(|| {
            let d = &vs / "downsample";
            (conv(&d / "0", c_in, c_out, 1, stride, 0), batch_norm(&d / "1", c_out))
        });
        BasicBlock {
            conv1: conv(&vs / "conv1", c_in, c_out, 3, stride, 1),
            bn1: batch_norm(&vs / "bn1", c_out),
            conv2: conv(&vs / "conv2", c_out, c_out, 3, 1, 1),
            bn2: batch_norm(&vs / "bn2", c_out),
            downsample,
        }
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let y = x.apply(&self.conv1).apply_t(&self.bn1, train).relu();
        let y = y.apply(&self.conv2).apply_t(&self.bn2, train);
        let shortcut = match &self.downsample {
            Some((c, bn)) => x.apply(c).apply_t(bn, train),
            None => x.shallow_clone(),
        };
        (y + shortcut).relu()
    }
}

/// The ResNet18 trunk, exposed stage by stage so attention blocks can sit between stages.
#[derive(Debug)]
pub struct ResnetEncoder {
    conv1: Conv2d,
    bn1: nn::BatchNorm,
    layers: Vec<Vec<BasicBlock>>,
}

impl ResnetEncoder {
    pub fn new(vs: nn::Path) -> Self {
        let mut layers = Vec::new();
        let mut c_in = 64;
        for (i, &c_out) in ENCODER_CHANNELS[1..].iter().enumerate() {
            let stride = if i == 0 { 1 } else { 2 };
            let p = &vs / format!("layer{}", i + 1);
            layers
                .push(vec![BasicBlock::new(&p / "0", c_in, c_out, stride), BasicBlock::new(&p / "1", c_out, c_out, 1)]);
            c_in = c_out;
        }
        ResnetEncoder { conv1: conv(&vs / "conv1", 3, 64, 7, 2, 3), bn1: batch_norm(&vs / "bn1", 64), layers }
    }

    /// Level 0 (1/2 resolution) from an image in [0, 1], normalised as (x − 0.45) / 0.225.
    pub fn stem(&self, image: &Tensor, train: bool) -> Tensor {
        let x = normalise_image(image);
        x.apply(&self.conv1).apply_t(&self.bn1, train).relu()
    }

    /// Level `level` (1..=4) from level `level − 1`; level 1 includes the 3×3/2 max-pool.
    pub fn stage(&self, level: usize, x: &Tensor, train: bool) -> Tensor {
        let mut y = if level == 1 { x.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false) } else { x.shallow_clone() };
        for block in &self.layers[level - 1] {
            y = block.forward_t(&y, train);
        }
        y
    }
}
