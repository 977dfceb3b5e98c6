//! Small building blocks shared by the encoder, decoder and fusion layers.
use super::precision::{current, Precision};
use tch::{nn, nn::Module, Kind, Tensor};

/// `x` with channels-last strides (NHWC storage behind the NCHW shape), which oneDNN's fast
/// bf16 convolutions want.
fn channels_last(x: &Tensor) -> Tensor {
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// A 2-d convolution (tch's `nn::Conv2D` weights, so checkpoints keep their names) that runs in
/// the thread's [`Precision`]: in bf16 the input and a bf16 copy of the fp32 weights are
/// channels-last, and the output is cast back to fp32.
#[derive(Debug)]
pub struct Conv2d {
    pub conv: nn::Conv2D,
    stride: i64,
    padding: i64,
    dilation: i64,
}

impl Conv2d {
    pub fn new(vs: nn::Path, c_in: i64, c_out: i64, k: i64, cfg: nn::ConvConfig) -> Self {
        let (stride, padding, dilation) = (cfg.stride, cfg.padding, cfg.dilation);
        Conv2d { conv: nn::conv2d(vs, c_in, c_out, k, cfg), stride, padding, dilation }
    }
}

impl Conv2d {
    /// This convolution's stride and padding with weights `ws` and bias `bs`, in the thread's
    /// precision.
    fn forward_with(&self, x: &Tensor, ws: &Tensor, bs: Option<&Tensor>) -> Tensor {
        match current() {
            Precision::Fp32 => x.conv2d(ws, bs, [self.stride], [self.padding], [self.dilation], 1),
            Precision::Bf16 => {
                let bf = |t: &Tensor| t.to_kind(Kind::BFloat16);
                let (xb, wb) = (channels_last(&bf(x)), channels_last(&bf(ws)));
                let bias = bs.map(bf);
                xb.conv2d(&wb, bias.as_ref(), [self.stride], [self.padding], [self.dilation], 1).to_kind(Kind::Float)
            }
        }
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Tensor {
        self.forward_with(x, &self.conv.ws, self.conv.bs.as_ref())
    }
}

/// Several 1×1 convolutions (with biases) of the same input as one: their weights stacked, the
/// output split back in order. One pass over `x`, forward and backward, serves them all.
pub fn fused_1x1(convs: &[&Conv2d], x: &Tensor) -> Vec<Tensor> {
    let ws: Vec<&Tensor> = convs.iter().map(|c| &c.conv.ws).collect();
    let bs: Vec<&Tensor> = convs.iter().map(|c| c.conv.bs.as_ref().expect("a 1×1 projection with bias")).collect();
    let sizes: Vec<i64> = ws.iter().map(|w| w.size()[0]).collect();
    let y = convs[0].forward_with(x, &Tensor::cat(&ws, 0), Some(&Tensor::cat(&bs, 0)));
    y.split_with_sizes(&sizes, 1)
}

/// 3×3 convolution on a reflection-padded input (monodepth2's `Conv3x3`), keeps the size.
#[derive(Debug)]
pub struct ReflectConv3x3 {
    conv: Conv2d,
}

impl ReflectConv3x3 {
    pub fn new(vs: nn::Path, c_in: i64, c_out: i64) -> Self {
        ReflectConv3x3 { conv: Conv2d::new(vs / "conv", c_in, c_out, 3, Default::default()) }
    }

    /// Sets the bias to a constant and scales the weights, so a disparity head starts near
    /// sigmoid(bias) everywhere instead of wherever the random features push it.
    pub fn init_head(&mut self, bias: f64, weight_scale: f64) {
        tch::no_grad(|| {
            if let Some(b) = self.conv.conv.bs.as_mut() {
                let _ = b.fill_(bias);
            }
            let _ = self.conv.conv.ws.g_mul_scalar_(weight_scale);
        });
    }
}

impl Module for ReflectConv3x3 {
    fn forward(&self, x: &Tensor) -> Tensor {
        self.conv.forward(&x.reflection_pad2d([1, 1, 1, 1]))
    }
}

/// Reflection-padded 3×3 convolution followed by ELU (monodepth2's `ConvBlock`).
#[derive(Debug)]
pub struct ConvBlock {
    conv: ReflectConv3x3,
}

impl ConvBlock {
    pub fn new(vs: nn::Path, c_in: i64, c_out: i64) -> Self {
        ConvBlock { conv: ReflectConv3x3::new(vs / "conv", c_in, c_out) }
    }
}

impl Module for ConvBlock {
    fn forward(&self, x: &Tensor) -> Tensor {
        self.conv.forward(x).elu()
    }
}

/// 1×1 convolution with bias.
pub fn conv1x1(vs: nn::Path, c_in: i64, c_out: i64) -> Conv2d {
    Conv2d::new(vs, c_in, c_out, 1, Default::default())
}

/// 1×1 convolution whose weight starts at zero and bias at `bias`: a residual branch that starts
/// as the identity (bias 0), or an output that starts constant everywhere.
pub fn conv1x1_const(vs: nn::Path, c_in: i64, c_out: i64, bias: f64) -> Conv2d {
    let cfg = nn::ConvConfig { ws_init: nn::Init::Const(0.0), bs_init: nn::Init::Const(bias), ..Default::default() };
    Conv2d::new(vs, c_in, c_out, 1, cfg)
}

/// k×k convolution (odd k, padding k / 2 keeps the size) whose weight starts at zero: the last
/// layer of a learned correction, so that a fresh network passes its input on unchanged.
pub fn zero_conv(vs: nn::Path, c_in: i64, c_out: i64, k: i64) -> Conv2d {
    Conv2d::new(
        vs,
        c_in,
        c_out,
        k,
        nn::ConvConfig { padding: k / 2, ws_init: nn::Init::Const(0.0), ..Default::default() },
    )
}

/// Resizes `x` to `(h, w)` with nearest-neighbour sampling (the decoder's ×2 upsampling,
/// generalised so sizes that are not multiples of 32 still line up with the skips).
pub fn upsample_nearest_to(x: &Tensor, h: i64, w: i64) -> Tensor {
    x.upsample_nearest2d([h, w], None, None)
}

/// Images in [0, 1] normalised as monodepth2's encoder expects: (x − 0.45) / 0.225.
pub fn normalise_image(image: &Tensor) -> Tensor {
    (image - 0.45) / IMAGE_STD
}

/// The spread [`normalise_image`] divides by (also the scale of image differences fed to a network).
pub const IMAGE_STD: f64 = 0.225;

/// Splits a batch `[2B, …]` holding (left, right) into its halves.
pub fn split_views(x: &Tensor) -> (Tensor, Tensor) {
    let b = x.size()[0] / 2;
    (x.narrow(0, 0, b), x.narrow(0, b, b))
}

/// Swaps the halves of a `[2B, …]` batch: (left, right) → (right, left).
pub fn swap_views(x: &Tensor) -> Tensor {
    let (l, r) = split_views(x);
    Tensor::cat(&[r, l], 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn fused_projections_equal_each_convolution_alone() {
        tch::manual_seed(2);
        let vs = nn::VarStore::new(Device::Cpu);
        let (a, b) = (conv1x1(vs.root() / "a", 6, 3), conv1x1(vs.root() / "b", 6, 5));
        let c = conv1x1_const(vs.root() / "c", 6, 1, 1.0);
        let x = Tensor::randn([2, 6, 4, 7], (Kind::Float, Device::Cpu));
        let fused = fused_1x1(&[&a, &b, &c], &x);
        for (got, conv) in fused.iter().zip([&a, &b, &c]) {
            let alone = conv.forward(&x);
            assert_eq!(got.size(), alone.size());
            assert!((got - alone).abs().max().double_value(&[]) < 1e-5);
        }
    }
}
