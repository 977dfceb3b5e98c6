//! Monodepth2's depth decoder (Godard et al. 2019): up-blocks of reflection-padded 3×3 conv + ELU,
//! nearest ×2 upsampling, skip connections from the encoder, and sigmoid disparity heads at 4
//! scales (full, 1/2, 1/4, 1/8). Exposed block by block so attention can follow an up-block.
//! `hnet-plan` adds `guide` input channels (the plan's read-out disparity) to every up-block, and
//! its heads predict a residual around that read-out.
use super::encoder::ENCODER_CHANNELS;
use super::layers::{upsample_nearest_to, ConvBlock, ReflectConv3x3};
use tch::{nn, nn::Module, Tensor};

/// Output channels of up-blocks 0 (full resolution) … 4 (1/16).
pub const DECODER_CHANNELS: [i64; 5] = [16, 32, 64, 128, 256];
/// Number of disparity heads (scales 0..4).
pub const NUM_SCALES: usize = 4;

#[derive(Debug)]
pub struct DepthDecoder {
    /// `upconv_i_0`: conv before upsampling; `upconv_i_1`: conv after concatenating the skip.
    up: Vec<(ConvBlock, ConvBlock)>,
    heads: Vec<ReflectConv3x3>,
}

impl DepthDecoder {
    /// The heads start with bias `head_init.0` and their random weights scaled by `head_init.1`;
    /// `guide` extra channels are concatenated to every up-block's skip (0 for the paper).
    pub fn new(vs: nn::Path, head_init: (f64, f64), guide: i64) -> Self {
        let mut up = Vec::new();
        for i in 0..5 {
            let c_in = if i == 4 { ENCODER_CHANNELS[4] } else { DECODER_CHANNELS[i + 1] };
            let c_skip = if i > 0 { ENCODER_CHANNELS[i - 1] } else { 0 } + guide;
            let c = DECODER_CHANNELS[i];
            up.push((
                ConvBlock::new(&vs / format!("upconv_{i}_0"), c_in, c),
                ConvBlock::new(&vs / format!("upconv_{i}_1"), c + c_skip, c),
            ));
        }
        let heads = (0..NUM_SCALES)
            .map(|s| {
                let mut h = ReflectConv3x3::new(&vs / format!("dispconv_{s}"), DECODER_CHANNELS[s], 1);
                h.init_head(head_init.0, head_init.1);
                h
            })
            .collect();
        DepthDecoder { up, heads }
    }

    /// Up-block `i` (4 first … 0 last): conv, ×2 nearest upsampling to the skip's size (or to
    /// `full` for block 0), concatenation with the encoder skip at level `i − 1` (and with the
    /// `guide` map, bilinearly resized), conv.
    pub fn up_block(
        &self,
        i: usize,
        x: &Tensor,
        skip: Option<&Tensor>,
        full: (i64, i64),
        guide: Option<&Tensor>,
    ) -> Tensor {
        let (c0, c1) = &self.up[i];
        let y = c0.forward(x);
        let (h, w) = match skip {
            Some(s) => (s.size()[2], s.size()[3]),
            None => full,
        };
        let mut parts = vec![upsample_nearest_to(&y, h, w)];
        parts.extend(skip.map(|s| s.shallow_clone()));
        parts.extend(guide.map(|g| g.upsample_bilinear2d([h, w], false, None, None)));
        c1.forward(&Tensor::cat(&parts, 1))
    }

    /// Pre-activation output of disparity head `scale` from up-block `scale`'s output (a sigmoid
    /// makes it Ω of §3.1; `hnet-plan` takes its tanh as a residual).
    pub fn disp_head(&self, scale: usize, x: &Tensor) -> Tensor {
        self.heads[scale].forward(x)
    }
}
