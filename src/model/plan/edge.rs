//! Beyond the paper (`hnet-plan`): learned edge-aware refinement of the full-resolution disparity,
//! StereoNet's (Khamis et al. 2018): a residual network of dilated 3×3 convolutions sees each
//! view's image, its disparity and the photometric error of the other view warped by it, and adds
//! a correction in pixels. It learns in training what the weightless post-processing does at
//! inference (snapping disparity edges to image edges, replacing isolated wrong matches, filling
//! the side without a match), from the photometric and proxy losses. Optionally it also sees a
//! local cost volume around its disparity, the ZNCC of image windows at −R … R pixels from the
//! match, so that it can learn to match to a fraction of a pixel, as RAFT-Stereo's update reads
//! its correlation looked up around the estimate, and a soft-argmax read-out of that volume at a
//! learned temperature (GC-Net's soft argmin, Kendall et al. 2017, over the local window).
use super::super::layers::{normalise_image, split_views, zero_conv, Conv2d, IMAGE_STD};
use super::refine::{step_shifts, window_zncc};
use crate::warp::{reconstruct, Target};
use tch::{nn, nn::Module, Kind, Tensor};

/// Dilations of the residual blocks (StereoNet's): a receptive field of about 70 pixels, wider
/// than the halo an upsampled coarse disparity leaves beside an edge.
const DILATIONS: [i64; 6] = [1, 2, 4, 8, 1, 1];

/// Input planes: the view's image (3), its disparity (1) and the photometric error of the other
/// view warped to it (3); the cost volume's 2R + 1 come after them.
const INPUTS: i64 = 7;

/// Side of the image windows whose ZNCC makes the cost volume (the post-processing step's).
const COST_PATCH: i64 = 5;

/// Disparity in pixels → the network's input scale (of order one for the synthetic world's and
/// KITTI's disparities at 320 wide).
const DISPARITY_SCALE: f64 = 0.1;

/// What the read-out's temperature weight is multiplied by: Adam moves a weight by about its
/// learning rate per step, and a temperature that sharpens ZNCC in [−1, 1] is of order 10.
const TEMPERATURE_GAIN: f64 = 100.0;

#[derive(Debug)]
pub struct EdgeRefinement {
    stem: Conv2d,
    blocks: Vec<(Conv2d, Conv2d)>,
    out: Conv2d,
    /// R of the cost volume's −R … R shifts; 0 = none.
    cost_radius: i64,
    readout: Option<CostReadout>,
}

/// The correction Σ_δ softmax_δ(τ·c_δ + ℓ_δ) · δ over the cost volume's shifts δ = −R … R, with τ a
/// learned temperature and ℓ logits the refinement's features learn (where the cost misleads:
/// occlusions, repeated texture). Both start at zero: uniform weights, no correction.
#[derive(Debug)]
struct CostReadout {
    temperature: Tensor,
    logits: Conv2d,
}

impl CostReadout {
    fn new(vs: nn::Path, channels: i64, radius: i64) -> Self {
        CostReadout {
            temperature: vs.zeros("temperature", &[1]),
            logits: zero_conv(&vs / "logits", channels, 2 * radius + 1, 3),
        }
    }

    /// `cost [N, 2R + 1, H, W]` and the refinement's features `y [N, C, H, W]` → pixels `[N, 1, H, W]`.
    fn forward(&self, cost: &Tensor, y: &Tensor) -> Tensor {
        let radius = (cost.size()[1] - 1) / 2;
        let weights = (cost * (&self.temperature * TEMPERATURE_GAIN) + self.logits.forward(y)).softmax(1, Kind::Float);
        let shifts = Tensor::arange_start(-radius, radius + 1, (Kind::Float, cost.device())).view([1, -1, 1, 1]);
        (weights * shifts).sum_dim_intlist(1, true, Kind::Float)
    }
}

pub(super) fn conv3x3(vs: nn::Path, c_in: i64, c_out: i64, dilation: i64) -> Conv2d {
    Conv2d::new(vs, c_in, c_out, 3, nn::ConvConfig { padding: dilation, dilation, ..Default::default() })
}

impl EdgeRefinement {
    /// `channels` wide throughout, with a cost volume of `cost_radius` (0 = none) and, with
    /// `cost_readout`, its soft-argmax; the output convolution and the read-out start at zero, so a
    /// fresh network's disparity is the decoder's.
    pub fn new(vs: nn::Path, channels: i64, cost_radius: i64, cost_readout: bool) -> Self {
        let blocks = DILATIONS
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                let b = &vs / format!("block{i}");
                (conv3x3(&b / "a", channels, channels, d), conv3x3(&b / "b", channels, channels, d))
            })
            .collect();
        EdgeRefinement {
            stem: conv3x3(&vs / "stem", INPUTS + cost_planes(cost_radius), channels, 1),
            blocks,
            out: zero_conv(&vs / "out", channels, 1, 3),
            cost_radius,
            readout: (cost_readout && cost_radius > 0)
                .then(|| CostReadout::new(&vs / "readout", channels, cost_radius)),
        }
    }

    /// `images [2B, 3, H, W]` in [0, 1] and `disp_px [2B, 1, H, W]` in pixels (left views first);
    /// returns the refined disparity in pixels.
    pub fn forward(&self, images: &Tensor, disp_px: &Tensor) -> Tensor {
        let ((left, right), (dl, dr)) = (split_views(images), split_views(disp_px));
        let warped = Tensor::cat(&[reconstruct(&right, &dl, Target::Left), reconstruct(&left, &dr, Target::Right)], 0);
        let mut planes = vec![normalise_image(images), disp_px * DISPARITY_SCALE, (images - warped) / IMAGE_STD];
        let cost = (self.cost_radius > 0)
            .then(|| tch::no_grad(|| local_cost_volume(images, &disp_px.detach(), self.cost_radius)));
        planes.extend(cost.iter().map(|c| c.shallow_clone()));
        let x = Tensor::cat(&planes, 1);
        let mut y = self.stem.forward(&x).leaky_relu();
        for (a, b) in &self.blocks {
            y = (&y + b.forward(&a.forward(&y).leaky_relu())).leaky_relu();
        }
        let refined = disp_px + self.out.forward(&y);
        match (&self.readout, &cost) {
            (Some(readout), Some(cost)) => refined + readout.forward(cost, &y),
            _ => refined,
        }
    }
}

/// Planes of a cost volume of radius `radius` (0 = none).
fn cost_planes(radius: i64) -> i64 {
    match radius {
        0 => 0,
        r => 2 * r + 1,
    }
}

/// For each view of `images [2B, 3, H, W]` and its disparity `disp_px [2B, 1, H, W]` (pixels, left
/// views first), the ZNCC of each pixel's window with the other view's at its match moved by
/// δ = −`radius` … `radius` pixels: `[2B, 2·radius + 1, H, W]` in [−1, 1]. A lookup without a
/// gradient (RAFT-Stereo's too): what it teaches is where to move, not how to move the lookup.
pub fn local_cost_volume(images: &Tensor, disp_px: &Tensor, radius: i64) -> Tensor {
    let zncc = window_zncc(images, COST_PATCH);
    let (dl, dr) = split_views(disp_px);
    let view = |left_view: bool, d: &Tensor, target: Target| {
        let planes: Vec<Tensor> =
            step_shifts(radius).into_iter().map(|delta| zncc(left_view, &(d + delta), target)).collect();
        Tensor::cat(&planes, 1)
    };
    Tensor::cat(&[view(true, &dl, Target::Left), view(false, &dr, Target::Right)], 0)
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
        let mut net = EdgeRefinement::new(vs.root(), 8, 0, false);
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
    fn the_cost_volume_peaks_at_the_true_match() {
        // Right view = left shifted by 5 px; from a 3 px estimate the best window is at δ = +2
        // (left view: match at x − 3 − 2) and, for the right view, at δ = +2 too (x + 3 + 2).
        tch::manual_seed(5);
        let o = (Kind::Float, Device::Cpu);
        let wide = Tensor::rand([1, 3, 12, 64 + 5], o);
        let pair = Tensor::cat(&[wide.narrow(3, 0, 64), wide.narrow(3, 5, 64)], 0);
        let cost = local_cost_volume(&pair, &Tensor::full([2, 1, 12, 64], 3.0, o), 3);
        assert_eq!(cost.size(), [2, 7, 12, 64]);
        // Inside, away from the sides where a match falls off the image and the rows' ends.
        let best = cost.narrow(2, 3, 6).narrow(3, 12, 40).argmax(1, false);
        let at_plus_two = best.eq(3 + 2).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        assert!(at_plus_two > 0.99, "only {at_plus_two:.3} of the pixels peak at δ = +2");
        let peak = cost.narrow(1, 5, 1).narrow(2, 3, 6).narrow(3, 12, 40).mean(Kind::Float).double_value(&[]);
        assert!(peak > 0.99, "ZNCC at the true match is {peak:.3}, not 1");
    }

    #[test]
    fn with_a_cost_volume_every_weight_learns_and_the_correction_depends_on_it() {
        tch::manual_seed(6);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = EdgeRefinement::new(vs.root(), 8, 2, false);
        start_moved(&mut net);
        let o = (Kind::Float, Device::Cpu);
        let images = Tensor::rand([2, 3, 16, 32], o);
        let disp = Tensor::full([2, 1, 16, 32], 3.0, o);
        net.forward(&images, &disp).square().sum(Kind::Float).backward();
        for (name, t) in vs.variables() {
            assert!(t.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "{name} gets no gradient");
        }
        // The stem's weights on the cost planes (the last 5 inputs) are what reads them: zeroed,
        // the output changes.
        let with = net.forward(&images, &disp);
        tch::no_grad(|| {
            let _ = net.stem.conv.ws.narrow(1, INPUTS, 5).zero_();
        });
        let without = net.forward(&images, &disp);
        assert!((with - without).abs().max().double_value(&[]) > 1e-5, "the cost volume does not reach the output");
    }

    #[test]
    fn sees_the_other_view_through_the_photometric_error() {
        // The same left image and disparity with two different right images give different outputs.
        tch::manual_seed(4);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = EdgeRefinement::new(vs.root(), 8, 0, false);
        start_moved(&mut net);
        let o = (Kind::Float, Device::Cpu);
        let left = Tensor::rand([1, 3, 16, 32], o);
        let disp = Tensor::full([2, 1, 16, 32], 3.0, o);
        let a = net.forward(&Tensor::cat(&[&left, &Tensor::rand([1, 3, 16, 32], o)], 0), &disp);
        let b = net.forward(&Tensor::cat(&[&left, &Tensor::rand([1, 3, 16, 32], o)], 0), &disp);
        let left_view_change = (a.get(0) - b.get(0)).abs().max().double_value(&[]);
        assert!(left_view_change > 1e-4, "the left view's correction ignores the right image");
    }

    /// The pair of the cost volume's test above: the right view is the left shifted
    /// by 5 px, so from an estimate of 3 px the match is 2 px on, for both views.
    fn shifted_pair() -> Tensor {
        let wide = Tensor::rand([1, 3, 12, 64 + 5], (Kind::Float, Device::Cpu));
        Tensor::cat(&[wide.narrow(3, 0, 64), wide.narrow(3, 5, 64)], 0)
    }

    #[test]
    fn the_cost_readout_starts_at_zero_and_its_temperature_learns_at_once() {
        tch::manual_seed(7);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = EdgeRefinement::new(vs.root(), 8, 3, true);
        let (pair, disp) = (shifted_pair(), Tensor::full([2, 1, 12, 64], 3.0, (Kind::Float, Device::Cpu)));
        let fresh = net.forward(&pair, &disp);
        assert!((&fresh - &disp).abs().max().double_value(&[]) < 1e-6, "a fresh read-out moves the disparity");
        // The loss that wants the true match reaches the temperature and the logits from step 0,
        // while the residual output (zero-started, as the refinement's own) is still zero.
        (fresh - 5.0).square().mean(Kind::Float).backward();
        let grad = |name: &str| vs.variables()[name].grad().abs().sum(Kind::Float).double_value(&[]);
        assert!(grad("readout.temperature") > 0.0, "the temperature gets no gradient");
        assert!(grad("readout.logits.weight") > 0.0, "the logits get no gradient");
        // It pulls the temperature up: sharper weights move towards the best window.
        assert!(vs.variables()["readout.temperature"].grad().double_value(&[0]) < 0.0);
    }

    #[test]
    fn a_sharp_cost_readout_moves_the_estimate_onto_the_match() {
        tch::manual_seed(5);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = EdgeRefinement::new(vs.root(), 8, 3, true);
        let readout = net.readout.as_mut().expect("a read-out");
        tch::no_grad(|| readout.temperature.copy_(&Tensor::from(50.0 / TEMPERATURE_GAIN as f32)));
        let (pair, disp) = (shifted_pair(), Tensor::full([2, 1, 12, 64], 3.0, (Kind::Float, Device::Cpu)));
        let moved = net.forward(&pair, &disp);
        // Inside, away from the sides where a match falls off the image and the rows' ends.
        let inside = moved.narrow(2, 3, 6).narrow(3, 12, 40);
        let off = (inside - 5.0).abs().mean(Kind::Float).double_value(&[]);
        assert!(off < 0.1, "the read-out lands {off:.3} px off the true match on average");
        // By hand at one pixel: the softmax of τ·ZNCC over δ = −3 … 3, times δ.
        let cost = local_cost_volume(&pair, &disp, 3).get(0);
        let (y, x) = (5, 30);
        let c: Vec<f64> = (0..7).map(|i| cost.double_value(&[i, y, x])).collect();
        let z: Vec<f64> = c.iter().map(|v| (50.0 * v).exp()).collect();
        let hand: f64 = z.iter().enumerate().map(|(i, e)| e * (i as f64 - 3.0)).sum::<f64>() / z.iter().sum::<f64>();
        let got = moved.double_value(&[0, 0, y, x]) - 3.0;
        assert!((got - hand).abs() < 1e-4, "read-out {got:.5} against {hand:.5} by hand");
    }
}
