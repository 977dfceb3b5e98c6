//! Training settings: the `train` section of a run's JSON (`config.rs`), defaults the paper's
//! (§4.1) except the image size and batch, each key checked with a message that names it.
use crate::loss::proxy::ProxyTeacher;
use crate::loss::smoothness::SmoothnessOrder;
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

/// Training settings; defaults are the paper's (§4.1) except the image size and batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub height: i64,
    pub width: i64,
    pub batch_size: i64,
    pub epochs: usize,
    /// Optimiser steps per epoch; 0 = one pass over the training set.
    pub steps_per_epoch: usize,
    pub lr: f64,
    /// The learning rate is multiplied by `lr_decay` from this epoch on (paper: 15 of 20, ×0.1).
    pub lr_decay_epoch: usize,
    pub lr_decay: f64,
    /// γ of Eq. 7 (SSIM vs L1 weighting).
    pub ssim_weight: f64,
    /// λ of Eq. 9 (edge-aware smoothness).
    pub smoothness: f64,
    /// Which derivative of the disparity Eq. 8 penalises: `first` (the paper's) or `second`, which
    /// lets a slanted plane such as the ground ramp for free (`loss/smoothness.rs`).
    pub smoothness_order: SmoothnessOrder,
    /// Number of output scales in the loss (m of Eq. 9).
    pub scales: usize,
    /// monodepth2's per-pixel minimum reprojection with auto-masking (not in the paper).
    pub automask: bool,
    /// Probability of a horizontal flip that swaps the views.
    pub flip_prob: f64,
    /// Colour jitter of the network input (brightness, contrast, saturation), 0 = off.
    pub color_jitter: f64,
    /// The right view of each training pair is shifted left by a whole number of pixels (at the
    /// training size) drawn from 0..=this, so every true disparity grows by it: a prior that reads
    /// the disparity from the image position alone no longer fits, only a match does. 0 = off.
    pub right_shift_px: i64,
    /// Synthetic world: training and validation pair counts.
    pub synthetic_train: usize,
    pub synthetic_val: usize,
    /// Synthetic world: each training pair's baseline is drawn from [this × 0.54 m, 0.54 m], so
    /// its disparities shrink by that factor while the scene stays: a disparity read from the image
    /// row alone no longer fits. Validation keeps the KITTI rig. 1 = off.
    pub synthetic_baseline_min: f64,
    /// Fraction of a folder of pairs held out for validation.
    pub val_fraction: f64,
    /// At most this many validation pairs per epoch for KITTI, Cityscapes and folders (0 = all).
    pub val_limit: usize,
    pub seed: u64,
    /// Optional torchvision resnet18 weights (safetensors) for the encoder.
    pub pretrained_encoder: Option<String>,
    /// Optional trained checkpoint (a run or checkpoint folder) whose weights start the network
    /// where names and shapes match; stages it lacks start fresh. Adam and the step start at zero.
    pub init_from: Option<String>,
    /// Save a checkpoint every this many steps (0 = only at epoch ends).
    pub checkpoint_every: usize,
    /// Checkpoints a run keeps (older ones are removed); 0 = keep every one, e.g. to average the
    /// last few with `hnet average`.
    pub keep_checkpoints: usize,
    /// Proxy supervision (`hnet-plan` only, `loss/proxy.rs`): weight of the loss that pulls the
    /// network's own outputs towards its full pipeline where that passes a left-right check;
    /// 0 = off. Training then runs the `--network-only` path.
    pub proxy_weight: f64,
    /// The left-right check threshold in pixels for the proxy's confident matches.
    pub proxy_check_px: f64,
    /// The proxy's teacher is the full inference, its left-right check's fill included, and it
    /// teaches every pixel: the side one camera does not see learns the background's disparity
    /// that the fill gives it, where view synthesis has nothing to say.
    pub proxy_fill: bool,
    /// The proxy term pulls only the full-resolution output, the one `--network-only` returns,
    /// instead of the mean over every output scale and the read-out (where it is one part in five).
    pub proxy_full_only: bool,
    /// The proxy also teaches the side strips one camera does not see (pixels whose match lies
    /// outside the other image), with the teacher's border fill; the check's other failures stay
    /// untaught, unlike `proxy_fill`.
    pub proxy_unseen_sides: bool,
    /// Whose disparities teach the proxy term: `own` (the network's post-processed output,
    /// `hnet-plan`) or `matcher` (a frozen, untrained `hnet-plan`'s full inference, which any
    /// variant can learn from, the paper's `hnet` included; `train/matcher.rs`).
    pub proxy_teacher: ProxyTeacher,
    /// The proxy leaves untaught the pixels whose 5×5 window has less horizontal texture than
    /// this (root mean square of the grey image's horizontal difference, images in [0, 1];
    /// `loss/proxy.rs`): the teacher's matches there pass its left-right check by chance. 0 = off.
    pub proxy_min_texture: f64,
    /// Where a window repeats within the disparity band (stripes, tiles; `loss/repeated.rs`) and
    /// the proxy teaches, the proxy alone decides: those pixels leave Eq. 7's photometric term,
    /// whose second minimum there is as deep as the true one.
    pub proxy_decides_repeated: bool,
    /// Weight of the left-right disparity consistency loss (Godard et al. 2017, `loss/consistency.rs`;
    /// in pixels, as the proxy term); 0 = off.
    pub lr_consistency: f64,
    /// Weight of the candidate-choice loss that teaches `model.fine_features` to choose among
    /// propagation's candidates as their photometric errors do (`loss/candidates.rs`); 0 = off.
    pub candidate_choice: f64,
    /// Weight of the ternary census loss on the full-resolution output (`loss/census.rs`, 7×7
    /// windows, beside Eq. 7); 0 = off.
    pub census_weight: f64,
    /// The learned refinement stages after the decoder (`hnet-plan`'s iterative refinement, edge
    /// refinement and full-resolution features) train at this multiple of the learning rate:
    /// their last convolutions start at zero and at the backbone's rate move little in a short run.
    pub refinement_lr_scale: f64,
    /// The attention blocks and the fusion convolutions, the parts that carry the second view,
    /// train at this multiple of the learning rate, so they can move faster than the backbone
    /// (measured in docs/experiments.md, section 22).
    pub cross_view_lr_scale: f64,
    /// `hnet-plan`'s learned fill (`model.learned_fill`) trains at this multiple of the learning
    /// rate: it starts from nothing and learns from its own label alone, so a faster rate moves
    /// nothing else.
    pub learned_fill_lr_scale: f64,
    /// The learned fill's choice is taught also where its gate opens and the teacher does not move
    /// the pixel (the label there is the pixel's own disparity), so that a gate opened in error
    /// picks a candidate on the pixel's own surface; by default only the teacher's moves teach it.
    pub learned_fill_choice_where_open: bool,
    /// With `learned_fill_choice_where_open`, the choice's L1 is the mean over the teacher's moves
    /// plus the mean over the open pixels it leaves, not one mean over both: the moves keep their
    /// weight however many pixels the gate opens on.
    pub learned_fill_choice_open_apart: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            height: 192,
            width: 640,
            batch_size: 8,
            epochs: 20,
            steps_per_epoch: 0,
            lr: 1e-4,
            lr_decay_epoch: 15,
            lr_decay: 0.1,
            ssim_weight: 0.85,
            smoothness: 1e-3,
            smoothness_order: SmoothnessOrder::First,
            scales: 4,
            automask: false,
            flip_prob: 0.5,
            color_jitter: 0.2,
            right_shift_px: 0,
            synthetic_train: 2000,
            synthetic_val: 32,
            synthetic_baseline_min: 1.0,
            val_fraction: 0.1,
            val_limit: 200,
            seed: 0,
            pretrained_encoder: None,
            init_from: None,
            checkpoint_every: 0,
            keep_checkpoints: 2,
            proxy_weight: 0.0,
            proxy_check_px: 1.0,
            proxy_fill: false,
            proxy_full_only: false,
            proxy_unseen_sides: false,
            proxy_teacher: ProxyTeacher::Own,
            proxy_min_texture: 0.0,
            proxy_decides_repeated: false,
            lr_consistency: 0.0,
            candidate_choice: 0.0,
            census_weight: 0.0,
            refinement_lr_scale: 1.0,
            learned_fill_lr_scale: 1.0,
            learned_fill_choice_where_open: false,
            learned_fill_choice_open_apart: false,
            cross_view_lr_scale: 1.0,
        }
    }
}

impl TrainConfig {
    pub fn validate(&self) -> Result<()> {
        let min = crate::model::hnet::MIN_INPUT_SIDE;
        if self.height < min || self.width < min {
            bail!("train.height and train.width must be at least {min}, got {}x{}", self.width, self.height);
        }
        if self.batch_size < 1 {
            bail!("train.batch_size must be at least 1, got {}", self.batch_size);
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            bail!("train.lr must be positive, got {}", self.lr);
        }
        if !(1..=4).contains(&self.scales) {
            bail!("train.scales must be 1..=4, got {}", self.scales);
        }
        if !(0.0..=1.0).contains(&self.ssim_weight) {
            bail!("train.ssim_weight must be in [0, 1], got {}", self.ssim_weight);
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            bail!("train.val_fraction must be in [0, 1), got {}", self.val_fraction);
        }
        if self.epochs < 1 {
            bail!("train.epochs must be at least 1, got {}", self.epochs);
        }
        if !(self.lr_decay > 0.0 && self.lr_decay <= 1.0) {
            bail!("train.lr_decay must be in (0, 1], got {}", self.lr_decay);
        }
        if !(0.0..=1.0).contains(&self.flip_prob) {
            bail!("train.flip_prob must be in [0, 1], got {}", self.flip_prob);
        }
        if !(0.0..1.0).contains(&self.color_jitter) {
            bail!("train.color_jitter must be in [0, 1), got {}", self.color_jitter);
        }
        if self.init_from.is_some() && self.pretrained_encoder.is_some() {
            bail!("train.init_from and train.pretrained_encoder both set the encoder's weights: choose one");
        }
        if !(0..self.width / 2).contains(&self.right_shift_px) {
            bail!("train.right_shift_px must be in [0, train.width / 2), got {}", self.right_shift_px);
        }
        if !(0.0..=0.5).contains(&self.proxy_min_texture) {
            bail!("train.proxy_min_texture must be in [0, 0.5] (images in [0, 1]), got {}", self.proxy_min_texture);
        }
        // The loss terms' weights (λ of Eq. 9 and the terms beyond the paper).
        let weights = [
            ("smoothness", self.smoothness),
            ("proxy_weight", self.proxy_weight),
            ("lr_consistency", self.lr_consistency),
            ("candidate_choice", self.candidate_choice),
            ("census_weight", self.census_weight),
        ];
        for (key, weight) in weights {
            if !(weight >= 0.0 && weight.is_finite()) {
                bail!("train.{key} must be a finite number ≥ 0, got {weight}");
            }
        }
        for (key, scale) in [
            ("refinement_lr_scale", self.refinement_lr_scale),
            ("cross_view_lr_scale", self.cross_view_lr_scale),
            ("learned_fill_lr_scale", self.learned_fill_lr_scale),
        ] {
            if !(scale > 0.0 && scale <= 100.0) {
                bail!("train.{key} must be in (0, 100], got {scale}");
            }
        }
        if !(self.proxy_check_px > 0.0 && self.proxy_check_px.is_finite()) {
            bail!("train.proxy_check_px must be a positive number of pixels, got {}", self.proxy_check_px);
        }
        if !(self.synthetic_baseline_min > 0.0 && self.synthetic_baseline_min <= 1.0) {
            bail!("train.synthetic_baseline_min must be in (0, 1], got {}", self.synthetic_baseline_min);
        }
        if self.synthetic_train < 1 {
            bail!("train.synthetic_train must be at least 1, got {}", self.synthetic_train);
        }
        Ok(())
    }
}
