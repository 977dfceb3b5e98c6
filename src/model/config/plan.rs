//! `hnet-plan`'s part of the model configuration: the read-out level, the stages that refine it
//! and those that post-process it, with their range checks.
use super::keys::{default_propagation_jumps, default_residual_range};
use super::{FillPick, FillTeacher};
use anyhow::{bail, Result};

/// `hnet-plan`: the disparity read out of one encoder block's plan, the stages that refine it and
/// those that post-process the network's output (docs/hnet-plan.md). Field names are the keys'.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanConfig {
    /// The encoder level whose attention block's plan is read out (`model.plan_readout`).
    pub readout_level: usize,
    pub residual_range: f64,
    pub refine_radius: i64,
    pub fine_features: i64,
    pub fine_propagation_rounds: i64,
    /// Sweeps of the learned features' propagation at inference; 0 = `fine_propagation_rounds`.
    pub fine_inference_rounds: i64,
    /// Their jumps at inference; empty = `propagation_jumps`.
    pub fine_inference_jumps: Vec<i64>,
    pub edge_refinement: i64,
    pub edge_cost_radius: i64,
    pub edge_cost_readout: bool,
    pub gru_iterations: i64,
    pub learned_fill: i64,
    pub learned_fill_teacher: FillTeacher,
    pub learned_fill_pick: FillPick,
    pub learned_fill_stay: bool,
    pub refine_image_patch: i64,
    pub propagation_rounds: i64,
    pub propagation_jumps: Vec<i64>,
    pub window_min_texture: f64,
    pub border_fill: bool,
    pub median_filter: i64,
    pub lr_check: f64,
}

impl PlanConfig {
    /// Every stage off: what the keys of a network without a plan hold (level 0 is unused).
    pub(super) fn off() -> Self {
        PlanConfig {
            readout_level: 0,
            residual_range: default_residual_range(),
            refine_radius: 0,
            fine_features: 0,
            fine_propagation_rounds: 0,
            fine_inference_rounds: 0,
            fine_inference_jumps: Vec::new(),
            edge_refinement: 0,
            edge_cost_radius: 0,
            edge_cost_readout: false,
            gru_iterations: 0,
            learned_fill: 0,
            learned_fill_teacher: FillTeacher::Fills,
            learned_fill_pick: FillPick::Mean,
            learned_fill_stay: false,
            refine_image_patch: 0,
            propagation_rounds: 0,
            propagation_jumps: default_propagation_jumps(),
            window_min_texture: 0.0,
            border_fill: false,
            median_filter: 0,
            lr_check: 0.0,
        }
    }

    /// Checks the plan stages' ranges and dependencies; errors name the offending key.
    pub(super) fn validate(&self) -> Result<()> {
        if !(0..=8).contains(&self.refine_radius) {
            bail!("model.refine_radius must be in 0..=8, got {}", self.refine_radius);
        }
        let patch = self.refine_image_patch;
        if !(patch == 0 || (3..=9).contains(&patch) && patch % 2 == 1) {
            bail!("model.refine_image_patch must be 0 (off) or odd in 3..=9, got {patch}");
        }
        if !(0..=8).contains(&self.propagation_rounds) {
            bail!("model.propagation_rounds must be in 0..=8, got {}", self.propagation_rounds);
        }
        let jumps_out_of_range = |jumps: &[i64]| jumps.len() > 8 || jumps.iter().any(|j| !(1..=64).contains(j));
        if self.propagation_jumps.is_empty() || jumps_out_of_range(&self.propagation_jumps) {
            bail!(
                "model.propagation_jumps must list 1 to 8 distances in 1..=64 pixels, got {:?}",
                self.propagation_jumps
            );
        }
        if jumps_out_of_range(&self.fine_inference_jumps) {
            bail!(
                "model.fine_inference_jumps must list at most 8 distances in 1..=64 pixels, got {:?}",
                self.fine_inference_jumps
            );
        }
        if !self.fine_inference_jumps.is_empty() && self.fine_features == 0 {
            bail!("model.fine_inference_jumps compares learned features: set model.fine_features");
        }
        if self.propagation_rounds > 0 && self.refine_image_patch == 0 {
            bail!("model.propagation_rounds compares image windows: set model.refine_image_patch");
        }
        if !(0.0..=0.5).contains(&self.window_min_texture) {
            bail!("model.window_min_texture must be in [0, 0.5] (images in [0, 1]), got {}", self.window_min_texture);
        }
        if self.window_min_texture > 0.0 && self.refine_image_patch == 0 {
            bail!("model.window_min_texture gates the image-window stages: set model.refine_image_patch");
        }
        if self.refine_image_patch > 0 && self.refine_radius == 0 {
            bail!("model.refine_image_patch refines the read-out at full resolution: set model.refine_radius");
        }
        if !(0..=64).contains(&self.fine_features) {
            bail!("model.fine_features must be in 0..=64 channels, got {}", self.fine_features);
        }
        if self.fine_features > 0 && self.refine_radius == 0 {
            bail!("model.fine_features refines the read-out at full resolution: set model.refine_radius");
        }
        if !(0..=8).contains(&self.fine_propagation_rounds) {
            bail!("model.fine_propagation_rounds must be in 0..=8, got {}", self.fine_propagation_rounds);
        }
        if self.fine_propagation_rounds > 0 && self.fine_features == 0 {
            bail!("model.fine_propagation_rounds compares learned features: set model.fine_features");
        }
        if !(0..=8).contains(&self.fine_inference_rounds) {
            bail!("model.fine_inference_rounds must be in 0..=8, got {}", self.fine_inference_rounds);
        }
        if self.fine_inference_rounds > 0 && self.fine_features == 0 {
            bail!("model.fine_inference_rounds compares learned features: set model.fine_features");
        }
        if !(0..=64).contains(&self.edge_refinement) {
            bail!("model.edge_refinement must be in 0..=64 channels, got {}", self.edge_refinement);
        }
        if !(0..=8).contains(&self.edge_cost_radius) {
            bail!("model.edge_cost_radius must be in 0..=8 pixels, got {}", self.edge_cost_radius);
        }
        if self.edge_cost_radius > 0 && self.edge_refinement == 0 {
            bail!("model.edge_cost_radius is an input of the edge refinement: set model.edge_refinement");
        }
        if self.edge_cost_readout && self.edge_cost_radius == 0 {
            bail!("model.edge_cost_readout reads the edge refinement's cost volume: set model.edge_cost_radius");
        }
        if !(0..=8).contains(&self.gru_iterations) {
            bail!("model.gru_iterations must be in 0..=8, got {}", self.gru_iterations);
        }
        if !(0..=64).contains(&self.learned_fill) {
            bail!("model.learned_fill must be in 0..=64 channels, got {}", self.learned_fill);
        }
        if self.learned_fill > 0 && self.lr_check == 0.0 && !self.border_fill {
            bail!("model.learned_fill is taught by the occlusion fills: set model.lr_check or model.border_fill");
        }
        if self.learned_fill_stay && self.learned_fill == 0 {
            bail!("model.learned_fill_stay is a candidate of the learned fill's choice: set model.learned_fill");
        }
        let k = self.median_filter;
        if !(k == 0 || (3..=9).contains(&k) && k % 2 == 1) {
            bail!("model.median_filter must be 0 (off) or odd in 3..=9, got {k}");
        }
        if !(self.lr_check >= 0.0 && self.lr_check.is_finite()) {
            bail!("model.lr_check must be 0 (off) or a positive number of pixels, got {}", self.lr_check);
        }
        if !(self.residual_range > 0.0 && self.residual_range <= 1.0) {
            bail!("model.residual_range must be in (0, 1], got {}", self.residual_range);
        }
        Ok(())
    }

    /// True when any stage without trained weights post-processes the network's output.
    pub fn has_post_processing(&self) -> bool {
        self.refine_image_patch > 0
            || self.propagation_rounds > 0
            || self.lr_check > 0.0
            || self.median_filter > 0
            || self.border_fill
    }

    /// The learned features' propagation, its jumps and sweeps: `propagation_jumps` and
    /// `fine_propagation_rounds` in training, and at inference `fine_inference_jumps` and
    /// `fine_inference_rounds` where they are set.
    pub fn fine_propagation(&self, inference: bool) -> (&[i64], i64) {
        let jumps = match inference && !self.fine_inference_jumps.is_empty() {
            true => &self.fine_inference_jumps,
            false => &self.propagation_jumps,
        };
        let rounds = match inference && self.fine_inference_rounds > 0 {
            true => self.fine_inference_rounds,
            false => self.fine_propagation_rounds,
        };
        (jumps, rounds)
    }
}
