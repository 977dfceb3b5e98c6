//! The H-Net (§3.1, Fig. 1): Siamese ResNet18 encoder with mutual attention after the three
//! deeper stages, per-scale fusion of the branches, and a Siamese decoder with mutual attention
//! after its first three up-blocks. Both views run as one batch `[2B, …]` (left first), which is
//! how the branches share weights. The `backbone` variant is monodepth2: each view alone.
//! `hnet-plan` (beyond the paper) reads a disparity out of one block's band-limited plan and has
//! the decoder, which sees that read-out, predict a bounded residual around it.
use super::attention::{AttentionConfig, MutualAttention};
use super::config::{FillPick, ModelConfig, PlanConfig};
use super::decoder::DECODER_CHANNELS;
use super::decoder::{DepthDecoder, NUM_SCALES};
use super::depth::{sigmoid_to_disp, upsample_px, Units};
use super::encoder::{ResnetEncoder, ENCODER_CHANNELS};
use super::fusion::StereoFusion;
use super::output::{Attend, Recording};
pub use super::output::{AttentionRecord, HNetOutput};
use super::plan::edge::EdgeRefinement;
use super::plan::fine::{FineFeatures, WINDOW};
use super::plan::iterative::{IterativeRefinement, FACTOR};
use super::plan::learned_fill::{teacher_label, FillTraining, LearnedFill};
use super::plan::padding::SidePadding;
use super::plan::post::post_process;
use super::plan::readout::plan_disparity;
use super::plan::refine::{propagate_on_features, refine};
use crate::profile::{time, Section};
use tch::{nn, nn::Module, Tensor};

/// The decoder scale (1/4) whose features and disparity the iterative refinement starts from; the
/// encoder level before it (`feats[ITERATIVE_SCALE - 1]`) is on the same grid.
const ITERATIVE_SCALE: usize = 2;
const _: () = assert!(1 << ITERATIVE_SCALE == FACTOR);

/// Smallest input side: the 1/32 level must keep 2 pixels for the decoder's reflection padding.
pub const MIN_INPUT_SIDE: i64 = 64;

#[derive(Debug)]
pub struct HNet {
    pub cfg: ModelConfig,
    encoder: ResnetEncoder,
    fusion: Vec<StereoFusion>,
    /// Attention after encoder level i (index = level).
    encoder_attention: Vec<Option<MutualAttention>>,
    decoder: DepthDecoder,
    /// Attention after decoder up-block i (index = block).
    decoder_attention: Vec<Option<MutualAttention>>,
    /// `hnet-plan`'s learned full-resolution matching features, when `model.fine_features` > 0.
    fine: Option<FineFeatures>,
    /// `hnet-plan`'s learned edge refinement, when `model.edge_refinement` > 0.
    edge: Option<EdgeRefinement>,
    /// `hnet-plan`'s iterative refinement on the 1/4 grid, when `model.gru_iterations` > 0.
    iterative: Option<IterativeRefinement>,
    /// `hnet-plan`'s learned fill of the pixels one camera does not see, when `model.learned_fill` > 0.
    learned_fill: Option<LearnedFill>,
}

/// Training or inference: BatchNorm's statistics, and whether post-processing runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Train,
    Infer,
}

impl HNet {
    /// Sets `model.disparity_band` (a fraction of the input width) in the config and in every
    /// attention block, for inputs of another width that must keep the band in pixels.
    pub fn set_disparity_band(&mut self, band: f64) {
        self.cfg.disparity_band = band;
        for block in self.encoder_attention.iter_mut().chain(self.decoder_attention.iter_mut()).flatten() {
            block.set_disparity_band(band);
        }
    }

    pub fn new(vs: &nn::Path, cfg: &ModelConfig) -> Self {
        // A block on a grid of stride 2^k sees side_padding >> k padded columns on each side.
        let block = |path: nn::Path, on: bool, c: i64, k: usize| {
            (on && cfg.has_attention())
                .then(|| MutualAttention::new(path, c, AttentionConfig::for_model(cfg, cfg.side_padding >> k)))
        };
        let encoder_attention = (0..5)
            .map(|l| {
                block(
                    vs / "attention" / format!("encoder{l}"),
                    cfg.encoder_attention.contains(&l),
                    ENCODER_CHANNELS[l],
                    l + 1,
                )
            })
            .collect();
        let decoder_attention = (0..5)
            .map(|i| {
                block(
                    vs / "attention" / format!("decoder{i}"),
                    cfg.decoder_attention.contains(&i),
                    DECODER_CHANNELS[i],
                    i,
                )
            })
            .collect();
        let fusion = if cfg.siamese {
            (0..5).map(|l| StereoFusion::new(vs / "fusion" / l.to_string(), ENCODER_CHANNELS[l], cfg.fusion)).collect()
        } else {
            vec![]
        };
        HNet {
            cfg: cfg.clone(),
            encoder: ResnetEncoder::new(vs / "encoder"),
            fusion,
            encoder_attention,
            // hnet-plan's heads start at a zero residual: the first estimate is the plan's.
            decoder: match cfg.plan {
                None => DepthDecoder::new(vs / "decoder", (cfg.disp_head_bias, 0.01), 0),
                Some(_) => DepthDecoder::new(vs / "decoder", (0.0, 0.0), 1),
            },
            decoder_attention,
            fine: cfg
                .plan
                .as_ref()
                .filter(|p| p.fine_features > 0)
                .map(|p| FineFeatures::new(vs / "fine", p.fine_features)),
            edge: cfg
                .plan
                .as_ref()
                .filter(|p| p.edge_refinement > 0)
                .map(|p| EdgeRefinement::new(vs / "edge", p.edge_refinement, p.edge_cost_radius, p.edge_cost_readout)),
            iterative: cfg.plan.as_ref().filter(|p| p.gru_iterations > 0).map(|p| {
                let (encoder_c, decoder_c) = (ENCODER_CHANNELS[ITERATIVE_SCALE - 1], DECODER_CHANNELS[ITERATIVE_SCALE]);
                IterativeRefinement::new(vs / "iterative", encoder_c, decoder_c, p.gru_iterations)
            }),
            learned_fill: cfg
                .plan
                .as_ref()
                .filter(|p| p.learned_fill > 0)
                .map(|p| LearnedFill::new(vs / "learned_fill", p.learned_fill, p.learned_fill_stay)),
        }
    }

    /// Disparity maps for both views at all scales. Sizes need not be multiples of 32.
    pub fn forward_t(&self, left: &Tensor, right: &Tensor, mode: Mode) -> HNetOutput {
        self.forward_inner(&self.cfg, left, right, mode, left.size()[3], None)
    }

    /// [`Self::forward_t`] for crops of a wider image: disparities keep the units of an image
    /// `disparity_width` pixels wide (what the loss converts them to pixels with).
    pub fn forward_crop(&self, left: &Tensor, right: &Tensor, mode: Mode, disparity_width: i64) -> HNetOutput {
        self.forward_inner(&self.cfg, left, right, mode, disparity_width, None)
    }

    /// An inference with the stages of `stages`: this network's config or one derived from it
    /// ([`ModelConfig::network_only`], [`ModelConfig::for_width`]).
    pub fn infer_with(&self, stages: &ModelConfig, left: &Tensor, right: &Tensor, disparity_width: i64) -> HNetOutput {
        self.forward_inner(stages, left, right, Mode::Infer, disparity_width, None)
    }

    /// A training forward that also returns the teacher of proxy supervision (`loss/proxy.rs`):
    /// the network's own full-resolution disparity, post-processed as at inference, computed
    /// without a graph. Without `fill` the left-right check is left out (the loss checks the views
    /// itself); with it, the teacher is the full inference, the check's fill included.
    pub fn forward_with_teacher(
        &self,
        left: &Tensor,
        right: &Tensor,
        disparity_width: i64,
        fill: bool,
    ) -> (HNetOutput, Tensor) {
        let mut teacher = None;
        let out = self.forward_inner(
            &self.cfg,
            left,
            right,
            Mode::Train,
            disparity_width,
            Some(Recording::Teacher { disp: &mut teacher, fill }),
        );
        (out, teacher.expect("proxy supervision needs post-processing stages (checked with the config)"))
    }

    /// Inference that also returns every attention block's matching matrix (for pictures).
    pub fn forward_with_attention(&self, left: &Tensor, right: &Tensor) -> (HNetOutput, Vec<AttentionRecord>) {
        let mut records = Vec::new();
        let out = tch::no_grad(|| {
            self.forward_inner(
                &self.cfg,
                left,
                right,
                Mode::Infer,
                left.size()[3],
                Some(Recording::Attention(&mut records)),
            )
        });
        (out, records)
    }

    /// The network (§3.1, and `hnet-plan`'s read-out), then at inference the post-processing
    /// `stages` enable. `stages` is this network's config or one derived from it
    /// ([`ModelConfig::network_only`], [`ModelConfig::for_width`]).
    fn forward_inner(
        &self,
        stages: &ModelConfig,
        left: &Tensor,
        right: &Tensor,
        mode: Mode,
        disparity_width: i64,
        mut record: Option<Recording>,
    ) -> HNetOutput {
        let (batch, image_w) = (left.size()[0], left.size()[3]);
        let sides = SidePadding { pad: stages.side_padding, image_w };
        let x = sides.apply(&Tensor::cat(&[left, right], 0));
        let units = Units { padded_w: x.size()[3], disparity_width };
        let attention = match &mut record {
            Some(Recording::Attention(r)) => Some(&mut **r),
            _ => None,
        };
        let mut attend = Attend { sides: &sides, batch, record: attention };
        let (feats, plan_px) = self.encode(&x, mode, stages, &mut attend);
        let plan = stages.plan.as_ref();
        let readout = plan_px.zip(plan).map(|(px, plan)| {
            let px = self.refine_on_features(&feats, px, plan.refine_radius);
            let unit = units.per_pixel(px.size()[3]);
            px * unit
        });
        // Each view's own features on the 1/4 grid, before fusion mixes the views: what the
        // iterative refinement's correlation compares.
        let matching = feats[ITERATIVE_SCALE - 1].shallow_clone();
        let feats = match self.cfg.siamese {
            true => time("fusion", || feats.iter().zip(&self.fusion).map(|(f, fuse)| fuse.forward(f)).collect()),
            false => feats,
        };
        let full = (x.size()[2], units.padded_w);
        let (mut disps, context) = self.decode(&feats, readout.as_ref(), full, image_w, stages, &units, &mut attend);
        let mut iterations = Vec::new();
        if let Some(gru) = &self.iterative {
            let start = &disps[ITERATIVE_SCALE] / units.per_pixel(disps[ITERATIVE_SCALE].size()[3]);
            let unit = units.full_res();
            let to_full = |px: Tensor| (upsample_px(&px, full.0, full.1) * unit).clamp_min(1.0 / stages.max_depth);
            iterations = time("iterative refinement", || gru.forward(&matching, &context, &start))
                .into_iter()
                .map(to_full)
                .collect();
            disps[0] = iterations.pop().expect("at least one iteration (checked with the config)");
        }
        let (mut fine_features, mut decoder_full) = (None, None);
        if let (Some(fine), Some(plan)) = (&self.fine, plan) {
            let feats = time("fine features", || fine.forward(&x));
            let propagation = plan.fine_propagation(mode == Mode::Infer);
            let matched = self.match_on_fine_features(&feats, &disps[0], plan, propagation, &units);
            decoder_full = Some(sides.crop(std::mem::replace(&mut disps[0], matched)));
            fine_features = Some(sides.crop(feats));
        }
        if let Some(edge) = &self.edge {
            let unit = units.full_res();
            let refined = time("edge refinement", || edge.forward(&x, &(&disps[0] / unit))) * unit;
            disps[0] = refined.clamp_min(1.0 / stages.max_depth);
        }
        let mut learned_fill = None;
        if let Some(stage) = &self.learned_fill {
            // On the image's columns, in pixels; the stage learns from its own label alone.
            let unit = units.full_res();
            let input = sides.crop(disps[0].detach()) / unit;
            let pick = match mode {
                Mode::Train => FillPick::Mean,
                Mode::Infer => plan.map_or(FillPick::Mean, |p| p.learned_fill_pick),
            };
            let filled = time("learned fill", || stage.forward(&sides.crop(x.shallow_clone()), &input, pick));
            match mode {
                Mode::Infer => {
                    let px = filled.disp.clamp_min(1.0 / (stages.max_depth * unit));
                    disps[0] = sides.on_real_columns(&disps[0], |_| px * unit);
                }
                Mode::Train => {
                    let label = sides.crop(teacher_label(&x, &disps[0], stages, &sides, unit)) / unit;
                    learned_fill = Some(FillTraining { filled, input, label });
                }
            }
        }
        let post = plan.filter(|p| p.has_post_processing());
        if let (Some(Recording::Teacher { disp: t, fill }), Some(plan)) = (&mut record, post) {
            let teacher = PlanConfig { lr_check: if *fill { plan.lr_check } else { 0.0 }, ..plan.clone() };
            let band = stages.disparity_band;
            **t =
                Some(sides.crop(tch::no_grad(|| {
                    post_process(&x, &disps[0].detach(), &teacher, band, &sides, units.full_res())
                })));
        }
        if let (Mode::Infer, Some(plan)) = (mode, post) {
            disps[0] = post_process(&x, &disps[0], plan, stages.disparity_band, &sides, units.full_res());
        }
        HNetOutput {
            disps: disps.into_iter().map(|d| sides.crop(d)).collect(),
            readout: readout.map(|r| sides.crop(r)),
            fine_features,
            decoder_full,
            iterations: iterations.into_iter().map(|d| sides.crop(d)).collect(),
            learned_fill,
        }
    }

    /// The Siamese encoder with its attention blocks; `hnet-plan` also reads the disparity out of
    /// one block's plan (pixels of that block's grid).
    fn encode(
        &self,
        x: &Tensor,
        mode: Mode,
        stages: &ModelConfig,
        attend: &mut Attend,
    ) -> (Vec<Tensor>, Option<Tensor>) {
        let train = mode == Mode::Train;
        let mut feats = vec![time("encoder", || self.encoder.stem(x, train))];
        let mut plan_px = None;
        for level in 1..=4 {
            let mut f = time("encoder", || self.encoder.stage(level, &feats[level - 1], train));
            if let Some(att) = &self.encoder_attention[level] {
                let (y, m) = attend.run(att, &f, format!("encoder level {level} (1/{})", 1 << (level + 1)));
                if stages.plan.as_ref().map(|p| p.readout_level) == Some(level) {
                    plan_px = Some(time("read-out", || plan_disparity(&m, x.size()[0], f.size()[2])));
                }
                f = y;
            }
            feats.push(f);
        }
        (feats, plan_px)
    }

    /// The read-out refined coarse-to-fine on every finer encoder level's grid down to 1/2, by
    /// the cosine of the learned features (`model/plan/refine.rs`); pixels of the 1/2 grid.
    fn refine_on_features(&self, feats: &[Tensor], mut px: Tensor, radius: i64) -> Tensor {
        if radius > 0 {
            for f in feats[..self.cfg.plan.as_ref().map_or(0, |p| p.readout_level)].iter().rev() {
                px = time("refinement", || refine(f, &upsample_px(&px, f.size()[2], f.size()[3]), radius, 1));
            }
        }
        px
    }

    /// The Siamese decoder and its heads: sigmoid disparities (§3.1), or for `hnet-plan` the
    /// read-out plus a bounded residual. Scales 0 … 3, on the padded grid, and the decoder's
    /// features at scale [`ITERATIVE_SCALE`]. With the iterative refinement, whose output replaces
    /// scale 0, the full-resolution block does not run and scale 0 is left undefined.
    #[allow(clippy::too_many_arguments)]
    fn decode(
        &self,
        feats: &[Tensor],
        readout: Option<&Tensor>,
        full: (i64, i64),
        image_w: i64,
        stages: &ModelConfig,
        units: &Units,
        attend: &mut Attend,
    ) -> (Vec<Tensor>, Tensor) {
        // The decoder sees the read-out as a fraction of the width (×10, so it is of order one).
        let guide = readout.map(|d| d * (10.0 / (image_w as f64 * units.full_res())));
        let mut y = feats[4].shallow_clone();
        let mut disps: Vec<Tensor> = (0..NUM_SCALES).map(|_| Tensor::new()).collect();
        let mut context = Tensor::new();
        let first_block = usize::from(self.iterative.is_some());
        for i in (first_block..5).rev() {
            let skip = if i > 0 { Some(&feats[i - 1]) } else { None };
            y = time("decoder", || self.decoder.up_block(i, &y, skip, full, guide.as_ref()));
            if let Some(att) = &self.decoder_attention[i] {
                y = attend.run(att, &y, format!("decoder block {i} (1/{})", 1 << i)).0;
            }
            if i == ITERATIVE_SCALE {
                context = y.shallow_clone();
            }
            if i < NUM_SCALES {
                let _decoder = Section::new("decoder");
                let head = self.decoder.disp_head(i, &y);
                disps[i] = match readout.zip(stages.plan.as_ref()) {
                    None => sigmoid_to_disp(&head.sigmoid(), stages.min_depth, stages.max_depth),
                    Some((r, plan)) => {
                        let base = r.upsample_bilinear2d([head.size()[2], head.size()[3]], false, None, None);
                        let residual = head.tanh() * (plan.residual_range * image_w as f64 * units.full_res());
                        (base + residual).clamp_min(1.0 / stages.max_depth)
                    }
                };
            }
        }
        (disps, context)
    }

    /// The decoder's full-resolution disparity (network units, padded grid) propagated (`rounds`
    /// sweeps of `jumps`) and stepped on learned full-resolution features (`model/plan/fine.rs`):
    /// the network's last, learned stage.
    /// Features and disparity are detached here. The features learn from the proxy's hinge alone
    /// ([`crate::loss::proxy::Proxy::feature_margin`]), as MC-CNN's from labelled matches: the
    /// photometric loss reached them only through the last ±2 px step and made them worse. Through
    /// propagation a source pixel's disparity took the loss of every pixel that copied it, and the
    /// decoder's output turned to speckle within 50 steps (docs/experiments.md §15, §16).
    fn match_on_fine_features(
        &self,
        feats: &Tensor,
        disp: &Tensor,
        plan: &PlanConfig,
        (jumps, rounds): (&[i64], i64),
        units: &Units,
    ) -> Tensor {
        let unit = units.full_res();
        let (feats, disp) = (&feats.detach(), &disp.detach());
        let px = time("propagation", || propagate_on_features(feats, &(disp / unit), WINDOW, jumps, rounds));
        time("refinement", || refine(feats, &px, plan.refine_radius, WINDOW)) * unit
    }
}

#[cfg(test)]
#[path = "hnet_tests.rs"]
mod tests;
