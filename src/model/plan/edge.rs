//! Beyond the paper (`hnet-plan`): learned edge-aware refinement of the full-resolution disparity,
//! StereoNet's (Khamis et al. 2018): a residual network of dilated 3×3 convolutions sees each
//! view's image, its disparity and the photometric error of the other view warped by it, and adds
//! a correction in pixels. It learns in training what the weightless post-processing does at
//! inference (snapping disparity edges to image edges, replacing isolated wrong matches, filling
//! the side without a match), from the photometric and proxy losses.
use super::super::layers::{normalise_image, split_views, Conv2d, IMAGE_STD};
use crate::warp::{reconstruct, Target};
use tch::{nn, nn::Module, Tensor};

/// Dilations of the residual blocks (StereoNet's): a receptive field of about 70 pixels, wider
/// than the halo an upsampled coarse disparity leaves beside an edge.
const DILATIONS: [i64; 6] = [1, 2, 4, 8, 1, 1];

/// Input planes: the view's image (3), its disparity (1) and the photometric error of the other
/// view warped to it (3).
const INPUTS: i64 = 7;

/// Disparity in pixels → the network's input scale (of order one for the synthetic world's and
/// KITTI's disparities at 320 wide).
const DISPARITY_SCALE: f64 = 0.1;

#[derive(Debug)]
pub struct EdgeRefinement {
    stem: Conv2d,
    blocks: Vec<(Conv2d, Conv2d)>,
    out: Conv2d,
}

fn conv3x3(vs: nn::Path, c_in: i64, c_out: i64, dilation: i64) -> Conv2d {
    Conv2d::new(vs, c_in, c_out, 3, nn::ConvConfig { padding: dilation, dilation, ..Default::default() })
}

impl EdgeRefinement {
    /// `channels` wide throughout; the output convolution starts at zero, so a fresh network's
    /// disparity is the decoder's.
    pub fn new(vs: nn::Path, channels: i64) -> Self {
        let blocks = DILATIONS
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                let b = &vs / format!("block{i}");
                (conv3x3(&b / "a", channels, channels, d), conv3x3(&b / "b", channels, channels, d))
            })
            .collect();
        let zero = nn::ConvConfig { padding: 1, ws_init: nn::Init::Const(0.0), ..Default::default() };
        EdgeRefinement {
            stem: conv3x3(&vs / "stem", INPUTS, channels, 1),
            blocks,
            out: Conv2d::new(&vs / "out", channels, 1, 3, zero),
        }
    }

    /// `images [2B, 3, H, W]` in [0, 1] and `disp_px [2B, 1, H, W]` in pixels (left views first);
    /// returns the refined disparity in pixels.
    pub fn forward(&self, images: &Tensor, disp_px: &Tensor) -> Tensor {
        let ((left, right), (dl, dr)) = (split_views(images), split_views(disp_px));
        let warped = Tensor::cat(&[reconstruct(&right, &dl, Target::Left), reconstruct(&left, &dr, Target::Right)], 0);
        let x = Tensor::cat(&[normalise_image(images), disp_px * DISPARITY_SCALE, (images - warped) / IMAGE_STD], 1);
        let mut y = self.stem.forward(&x).leaky_relu();
        for (a, b) in &self.blocks {
            y = (&y + b.forward(&a.forward(&y).leaky_relu())).leaky_relu();
        }
        disp_px + self.out.forward(&y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// The output convolution as after some training (it starts at zero).
    fn start_moved(net: &mut EdgeRefinement) {
        tch::no_grad(|| net.out.conv.ws.copy_(&(Tensor::randn_like(&net.out.conv.ws) * 0.1)));
    }

    #[test]
    fn starts_as_the_identity_and_every_weight_learns_once_it_moves() {
        tch::manual_seed(3);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = EdgeRefinement::new(vs.root(), 8);
        let o = (Kind::Float, Device::Cpu);
        let images = Tensor::rand([4, 3, 24, 40], o);
        let disp = Tensor::rand([4, 1, 24, 40], o) * 6.0;
        let fresh = net.forward(&images, &disp);
        assert!((&fresh - &disp).abs().max().double_value(&[]) < 1e-7, "a fresh refinement changes the disparity");
        // Once the output convolution is not zero, the loss reaches every weight and the disparity.
        start_moved(&mut net);
        let disp = disp.set_requires_grad(true);
        net.forward(&images, &disp).square().sum(Kind::Float).backward();
        for (name, t) in vs.variables() {
            assert!(t.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "{name} gets no gradient");
        }
        assert!(disp.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "no gradient to the disparity");
    }

    #[test]
    fn sees_the_other_view_through_the_photometric_error() {
        // The same left image and disparity with two different right images give different outputs.
        tch::manual_seed(4);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = EdgeRefinement::new(vs.root(), 8);
        start_moved(&mut net);
        let o = (Kind::Float, Device::Cpu);
        let left = Tensor::rand([1, 3, 16, 32], o);
        let disp = Tensor::full([2, 1, 16, 32], 3.0, o);
        let a = net.forward(&Tensor::cat(&[&left, &Tensor::rand([1, 3, 16, 32], o)], 0), &disp);
        let b = net.forward(&Tensor::cat(&[&left, &Tensor::rand([1, 3, 16, 32], o)], 0), &disp);
        let left_view_change = (a.get(0) - b.get(0)).abs().max().double_value(&[]);
        assert!(left_view_change > 1e-4, "the left view's correction ignores the right image");
    }
}
