//! Beyond the paper (`hnet-plan`): RAFT-Stereo's iterative refinement (Lipson et al. 2021) on the
//! 1/4 grid. A ConvGRU, started from the decoder's 1/4 features, reads the correlation of learned
//! features looked up around the current disparity (`correlation.rs`) and moves it; after each
//! iteration the disparity is upsampled to full resolution by learned convex weights
//! (`convex.rs`). The disparity is detached between iterations, as RAFT-Stereo's, so each update
//! learns to move towards the match from wherever the last one left it; the loss sees every
//! iteration's output.
use super::super::layers::{zero_conv, Conv2d};
use super::convex::{convex_upsample, mask_channels};
use super::correlation::{lookup, PLANES};
use tch::{nn, nn::Module, Tensor};

/// The lookup's grid: 1/4 of the input, upsampled by 4.
pub const FACTOR: i64 = 4;
/// Channels of the matching features, the hidden state and the context.
const CHANNELS: i64 = 64;
/// Disparity in pixels of the 1/4 grid → the network's input scale (of order one).
const DISPARITY_SCALE: f64 = 0.25;
/// RAFT's ×0.25 on the mask logits, which keeps the fresh mask's softmax near uniform.
const MASK_SCALE: f64 = 0.25;

#[derive(Debug)]
pub struct IterativeRefinement {
    /// Encoder features at 1/4 → the features the correlation compares.
    features: Conv2d,
    /// Decoder features at 1/4 → the GRU's first hidden state and its context input.
    context: Conv2d,
    corr_in: Conv2d,
    disp_in: Conv2d,
    motion: Conv2d,
    gru: [Conv2d; 3],
    delta: (Conv2d, Conv2d),
    mask: (Conv2d, Conv2d),
    iterations: i64,
}

fn conv(vs: nn::Path, c_in: i64, c_out: i64, k: i64) -> Conv2d {
    Conv2d::new(vs, c_in, c_out, k, nn::ConvConfig { padding: k / 2, ..Default::default() })
}

impl IterativeRefinement {
    /// `iterations` updates on features of `encoder_channels` and context of `decoder_channels`.
    /// The update's and the mask's last convolutions start at zero: a fresh refinement keeps the
    /// decoder's 1/4 disparity, upsampled by a 3×3 mean.
    pub fn new(vs: nn::Path, encoder_channels: i64, decoder_channels: i64, iterations: i64) -> Self {
        let c = CHANNELS;
        let gru = ["z", "r", "q"].map(|g| conv(&vs / "gru" / g, c + 2 * c, c, 3));
        IterativeRefinement {
            features: conv(&vs / "features", encoder_channels, c, 3),
            context: conv(&vs / "context", decoder_channels, 2 * c, 3),
            corr_in: conv(&vs / "motion" / "corr", PLANES, c, 1),
            disp_in: conv(&vs / "motion" / "disp", 1, c / 2, 7),
            motion: conv(&vs / "motion" / "out", c + c / 2, c - 1, 3),
            gru,
            delta: (conv(&vs / "delta" / "a", c, c, 3), zero_conv(&vs / "delta" / "b", c, 1, 3)),
            mask: (conv(&vs / "mask" / "a", c, c, 3), zero_conv(&vs / "mask" / "b", c, mask_channels(FACTOR), 1)),
            iterations,
        }
    }

    /// RAFT's ConvGRU: z, r gates and the candidate from [h, x] by 3×3 convolutions.
    fn gru_step(&self, h: &Tensor, x: &Tensor) -> Tensor {
        let [cz, cr, cq] = &self.gru;
        let hx = Tensor::cat(&[h, x], 1);
        let z = cz.forward(&hx).sigmoid();
        let r = cr.forward(&hx).sigmoid();
        let q = cq.forward(&Tensor::cat(&[&(&r * h), x], 1)).tanh();
        (1.0 - &z) * h + z * q
    }

    /// From `encoder [2B, Ce, h, w]`, `decoder [2B, Cd, h, w]` (both views, left first, on the 1/4
    /// grid) and the decoder's disparity there `disp_px [2B, 1, h, w]` (pixels of that grid): the
    /// full-resolution disparity `[2B, 1, 4h, 4w]` in pixels after each iteration, the last last.
    pub fn forward(&self, encoder: &Tensor, decoder: &Tensor, disp_px: &Tensor) -> Vec<Tensor> {
        let feats = self.features.forward(encoder);
        let ctx = self.context.forward(decoder);
        let (h0, context) = {
            let parts = ctx.split(CHANNELS, 1);
            (parts[0].tanh(), parts[1].relu())
        };
        let mut h = h0;
        let mut disp = disp_px.shallow_clone();
        let mut outputs = Vec::with_capacity(self.iterations as usize);
        for _ in 0..self.iterations {
            disp = disp.detach();
            let corr = lookup(&feats, &disp);
            let d_in = &disp * DISPARITY_SCALE;
            let m = Tensor::cat(&[self.corr_in.forward(&corr).relu(), self.disp_in.forward(&d_in).relu()], 1);
            let motion = Tensor::cat(&[self.motion.forward(&m).relu(), d_in], 1);
            h = self.gru_step(&h, &Tensor::cat(&[&motion, &context], 1));
            disp = &disp + self.delta.1.forward(&self.delta.0.forward(&h).relu());
            let mask = self.mask.1.forward(&self.mask.0.forward(&h).relu()) * MASK_SCALE;
            outputs.push(convex_upsample(&disp, &mask, FACTOR));
        }
        outputs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn moved(net: &mut IterativeRefinement) {
        tch::no_grad(|| {
            for c in [&mut net.delta.1, &mut net.mask.1] {
                c.conv.ws.copy_(&(Tensor::randn_like(&c.conv.ws) * 0.1));
            }
        });
    }

    fn inputs(seed: i64) -> (Tensor, Tensor, Tensor) {
        tch::manual_seed(seed);
        let o = (Kind::Float, Device::Cpu);
        (Tensor::rand([2, 8, 6, 10], o), Tensor::rand([2, 4, 6, 10], o), Tensor::rand([2, 1, 6, 10], o) * 3.0)
    }

    #[test]
    fn a_fresh_refinement_keeps_the_disparity_and_every_weight_learns_once_it_moves() {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = IterativeRefinement::new(vs.root(), 8, 4, 3);
        let (enc, dec, disp) = inputs(1);
        let outs = net.forward(&enc, &dec, &disp);
        assert_eq!(outs.len(), 3);
        assert_eq!(outs[2].size(), [2, 1, 24, 40]);
        // Untrained: the 1/4 disparity ×4 (a 3×3 mean, so compare the mean over the map).
        let expect = (&disp * 4.0).mean(Kind::Float).double_value(&[]);
        let got = outs[2].mean(Kind::Float).double_value(&[]);
        assert!((got - expect).abs() < 0.1 * expect, "fresh output mean {got} vs {expect}");
        moved(&mut net);
        let enc = enc.set_requires_grad(true);
        net.forward(&enc, &dec, &disp).iter().map(|o| o.square().mean(tch::Kind::Float)).sum::<Tensor>().backward();
        for (name, t) in vs.variables() {
            assert!(t.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "{name} gets no gradient");
        }
        assert!(enc.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "no gradient reaches the encoder");
    }

    #[test]
    fn the_update_reads_the_correlation() {
        // Zeroing the weights that read the lookup changes the output: the GRU moves by the match.
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = IterativeRefinement::new(vs.root(), 8, 4, 2);
        moved(&mut net);
        let (enc, dec, disp) = inputs(2);
        let with = net.forward(&enc, &dec, &disp).pop().unwrap();
        tch::no_grad(|| {
            let _ = net.corr_in.conv.ws.zero_();
        });
        let without = net.forward(&enc, &dec, &disp).pop().unwrap();
        assert!((with - without).abs().max().double_value(&[]) > 1e-5, "the correlation does not reach the output");
    }

    #[test]
    fn the_starting_disparity_passes_no_gradient() {
        // The decoder's own 1/4 output learns from its own loss term, not through the updates.
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = IterativeRefinement::new(vs.root(), 8, 4, 2);
        moved(&mut net);
        let (enc, dec, disp) = inputs(3);
        let disp = disp.set_requires_grad(true);
        let dec = dec.set_requires_grad(true);
        net.forward(&enc, &dec, &disp).pop().unwrap().sum(Kind::Float).backward();
        assert!(!disp.grad().defined(), "the starting disparity got a gradient");
        assert!(dec.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "no gradient reaches the context");
    }
}
