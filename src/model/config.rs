//! The network's configuration (the `model` section of a run config), its per-variant presets and
//! their range checks; it lives with the model it configures, candle-style.
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

mod choices;
mod keys;
mod plan;
pub use choices::{FillPick, FillTeacher, Fusion, Matching, Scope, Stages, Variant};
use keys::ModelKeys;
pub use plan::PlanConfig;

/// The network's configuration. The paper's variants have no `plan`; `hnet-plan` has one, so a
/// plan stage cannot be set on a network without the read-out it refines.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ModelKeys", into = "ModelKeys")]
pub struct ModelConfig {
    pub siamese: bool,
    pub fusion: Fusion,
    pub zero_start_attention: bool,
    pub attention_disparity: bool,
    pub matching: Matching,
    pub scope: Scope,
    pub encoder_attention: Vec<usize>,
    pub decoder_attention: Vec<usize>,
    pub attention_reduction: i64,
    pub sinkhorn_iters: i64,
    pub sinkhorn_eps: f64,
    pub disp_head_bias: f64,
    pub min_depth: f64,
    pub max_depth: f64,
    pub disparity_band: f64,
    pub occlusion_bin: bool,
    pub side_padding: i64,
    /// `hnet-plan`'s read-out and the stages around it (the keys are documented in `model/config/keys.rs`).
    pub plan: Option<PlanConfig>,
}

impl ModelConfig {
    /// The preset of `variant`.
    pub fn preset(variant: Variant) -> Self {
        let base = ModelConfig {
            siamese: true,
            // A gated start (monocular at step 0); the paper's concatenating fusion with random
            // attention outputs collapsed to about zero disparity within 200 steps on the
            // synthetic world (docs/experiments.md, section 13).
            fusion: Fusion::Gated,
            zero_start_attention: true,
            attention_disparity: false,
            matching: Matching::None,
            scope: Scope::Mea,
            encoder_attention: vec![],
            decoder_attention: vec![],
            attention_reduction: 2,
            sinkhorn_iters: 10,
            sinkhorn_eps: 0.1,
            disp_head_bias: -4.0,
            min_depth: 0.1,
            max_depth: 100.0,
            disparity_band: 0.0,
            occlusion_bin: false,
            side_padding: 0,
            plan: None,
        };
        let with = |matching, scope, enc: &[usize], dec: &[usize]| ModelConfig {
            matching,
            scope,
            encoder_attention: enc.to_vec(),
            decoder_attention: dec.to_vec(),
            ..base.clone()
        };
        match variant {
            Variant::Backbone => ModelConfig { siamese: false, ..base },
            Variant::SeSd => base,
            // Global matching is quadratic in h·w, so MNL blocks sit on the encoder levels only
            // (which is also what the paper's +0.3M vs +0.6M parameter counts suggest).
            Variant::SeSdEgMnl => with(Matching::Eg, Scope::Mnl, &[2, 3, 4], &[]),
            Variant::SeSdEgMea => with(Matching::Eg, Scope::Mea, &[2, 3, 4], &[4, 3, 2]),
            Variant::SeSdOtMnl => with(Matching::Ot, Scope::Mnl, &[2, 3, 4], &[]),
            Variant::Hnet => with(Matching::Ot, Scope::Mea, &[2, 3, 4], &[4, 3, 2]),
            // SE-SD with band-limited OT-MEA blocks on the encoder (0.2 of the width) and an
            // occlusion bin, on images padded by 32 px at the sides, edge pixels without a match
            // filled from inside; the 1/8 block's plan gives a
            // disparity that is refined on the 1/4 and 1/2 grids and on 5×5 image patches (±2 px
            // each, a 5×5 median after each grid, two sweeps of propagation with jumps of 32 … 2 px
            // before the image step, a left-right check after it), and then by the decoder, which
            // sees it, instead of decoder blocks (docs/hnet-plan.md).
            Variant::HnetPlan => ModelConfig {
                disparity_band: 0.2,
                side_padding: 32,
                occlusion_bin: true,
                plan: Some(PlanConfig {
                    readout_level: 2,
                    refine_radius: 2,
                    refine_image_patch: 5,
                    propagation_rounds: 2,
                    propagation_jumps: vec![32, 16, 8, 4, 2],
                    median_filter: 5,
                    lr_check: 1.0,
                    border_fill: true,
                    ..PlanConfig::off()
                }),
                ..with(Matching::Ot, Scope::Mea, &[2, 3, 4], &[])
            },
        }
    }

    /// Checks ranges; errors name the offending key.
    pub fn validate(&self) -> Result<()> {
        if self.sinkhorn_iters < 1 {
            bail!("model.sinkhorn_iters must be at least 1, got {}", self.sinkhorn_iters);
        }
        if !(self.sinkhorn_eps > 0.0 && self.sinkhorn_eps.is_finite()) {
            bail!("model.sinkhorn_eps must be positive, got {}", self.sinkhorn_eps);
        }
        if self.attention_reduction < 1 {
            bail!("model.attention_reduction must be at least 1, got {}", self.attention_reduction);
        }
        if !(self.min_depth > 0.0 && self.max_depth > self.min_depth) {
            bail!("model.min_depth/max_depth must satisfy 0 < min_depth < max_depth");
        }
        if let Some(l) = self.encoder_attention.iter().find(|&&l| !(1..=4).contains(&l)) {
            bail!("model.encoder_attention level {l} is out of range 1..=4");
        }
        if let Some(l) = self.decoder_attention.iter().find(|&&l| l > 4) {
            bail!("model.decoder_attention up-block {l} is out of range 0..=4");
        }
        let has_blocks = !self.encoder_attention.is_empty() || !self.decoder_attention.is_empty();
        if self.matching != Matching::None && !self.siamese {
            bail!("model.matching needs two views: set model.siamese to true");
        }
        if self.matching == Matching::None && has_blocks {
            bail!("model.encoder_attention/decoder_attention are set but model.matching is \"none\"");
        }
        if !(0.0..=1.0).contains(&self.disparity_band) {
            bail!("model.disparity_band must be in [0, 1] (a fraction of the width), got {}", self.disparity_band);
        }
        if self.disparity_band > 0.0 && self.scope != Scope::Mea {
            bail!("model.disparity_band needs model.scope \"mea\" (a band is a part of one row)");
        }
        if !(0..=256).contains(&self.side_padding) || self.side_padding % 32 != 0 {
            bail!("model.side_padding must be a multiple of 32 in 0..=256, got {}", self.side_padding);
        }
        if self.side_padding > 0 && self.scope == Scope::Mnl && self.has_attention() {
            bail!("model.side_padding works with MEA attention (row matching), not MNL");
        }
        if self.attention_disparity && !(self.scope == Scope::Mea && self.has_attention()) {
            bail!("model.attention_disparity reads a disparity out of MEA blocks: it needs model.scope \"mea\" and attention blocks");
        }
        if self.occlusion_bin && self.matching != Matching::Ot {
            bail!("model.occlusion_bin is part of optimal transport: set model.matching to \"ot\"");
        }
        if let Some(plan) = &self.plan {
            let l = plan.readout_level;
            if !self.encoder_attention.contains(&l) {
                bail!("model.plan_readout level {l} has no attention block: add it to model.encoder_attention");
            }
            if self.scope != Scope::Mea || self.disparity_band <= 0.0 {
                bail!("model.plan_readout needs model.scope \"mea\" and a model.disparity_band > 0 (an unbanded read-out starts at the row centre)");
            }
            plan.validate()?;
        }
        Ok(())
    }

    /// This network with every stage that has no trained weights switched off (`--network-only`):
    /// no ZNCC step on image windows, no propagation on them, no medians, no left-right check, no
    /// border fill. What remains is learned: the encoder, the attention plans and their
    /// read-out, its refinement on the learned feature grids, the decoder, and the learned
    /// full-resolution features' propagation and step.
    pub fn network_only(&self) -> Self {
        let mut m = self.fills_only();
        if let Some(p) = m.plan.as_mut() {
            (p.lr_check, p.border_fill) = (0.0, false);
        }
        m
    }

    /// This network followed only by the fills of the pixels one camera does not see
    /// (`--fills-only`): the border fill and the left-right check's fill, which move only pixels the
    /// network's two views disagree on and, by the sides, pixels whose match would leave the image.
    /// No ZNCC step on image windows, no propagation on them, no medians: what matches is learned,
    /// what one camera cannot see is filled by geometry.
    pub fn fills_only(&self) -> Self {
        let plan = self.plan.as_ref().map(|p| PlanConfig {
            refine_image_patch: 0,
            propagation_rounds: 0,
            window_min_texture: 0.0,
            median_filter: 0,
            ..p.clone()
        });
        ModelConfig { plan, ..self.clone() }
    }

    /// This network with the inference stages `stages` selects.
    pub fn with_stages(&self, stages: Stages) -> Self {
        match stages {
            Stages::Full => self.clone(),
            Stages::Fills => self.fills_only(),
            Stages::Network => self.network_only(),
        }
    }

    /// This config for images `width` pixels wide when it was trained at `trained_width`: the
    /// settings in image pixels (side padding, propagation jumps) scale with the width, so they
    /// cover the same part of the scene; fractions of the width (the band) and grid-cell radii
    /// need no change.
    pub fn for_width(&self, trained_width: i64, width: i64) -> Self {
        if width == trained_width || trained_width <= 0 {
            return self.clone();
        }
        let k = width as f64 / trained_width as f64;
        let side_padding = if self.side_padding == 0 {
            0
        } else {
            (((self.side_padding as f64 * k) / 32.0).round().max(1.0) as i64 * 32).min(256)
        };
        let scale = |jumps: &[i64]| jumps.iter().map(|&j| ((j as f64 * k).round() as i64).clamp(1, 64)).collect();
        let plan = self.plan.as_ref().map(|p| PlanConfig {
            propagation_jumps: scale(&p.propagation_jumps),
            fine_inference_jumps: scale(&p.fine_inference_jumps),
            ..p.clone()
        });
        ModelConfig { side_padding, plan, ..self.clone() }
    }

    /// True when any stage without trained weights post-processes the network's output.
    pub fn has_post_processing(&self) -> bool {
        self.plan.as_ref().is_some_and(PlanConfig::has_post_processing)
    }

    /// This config with `change` applied to its plan, if it has one.
    pub fn with_plan(mut self, change: impl FnOnce(&mut PlanConfig)) -> Self {
        if let Some(p) = self.plan.as_mut() {
            change(p);
        }
        self
    }

    /// True when attention blocks are built.
    pub fn has_attention(&self) -> bool {
        self.matching != Matching::None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jumps_in_pixels_scale_with_the_width_and_fractions_do_not() {
        let cfg = ModelConfig::preset(Variant::HnetPlan).with_plan(|p| {
            (p.fine_features, p.propagation_jumps, p.fine_inference_jumps) = (8, vec![32, 16, 2], vec![8, 1]);
        });
        let wider = cfg.for_width(320, 640);
        let plan = wider.plan.as_ref().unwrap();
        assert_eq!(plan.propagation_jumps, [64, 32, 4]);
        assert_eq!(plan.fine_inference_jumps, [16, 2]);
        assert_eq!(wider.disparity_band, cfg.disparity_band);
        // Narrower, a jump never falls under one pixel; no inference jumps stay none.
        let narrow = cfg.with_plan(|p| p.fine_inference_jumps.clear()).for_width(320, 80);
        let plan = narrow.plan.as_ref().unwrap();
        assert_eq!(plan.propagation_jumps, [8, 4, 1]);
        assert!(plan.fine_inference_jumps.is_empty());
    }
}
