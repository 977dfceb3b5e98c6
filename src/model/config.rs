//! The network's configuration (the `model` section of a run config), its per-variant presets and
//! their range checks; it lives with the model it configures, candle-style.
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

/// The paper's ablation variants (Table 2/3), named as on the command line and in configs.
/// `hnet-plan` goes beyond the paper: it reads a disparity out of a band-limited transport plan
/// and lets the decoder refine it (docs/hnet-plan.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// Monodepth2: each view alone.
    Backbone,
    /// Siamese encoder and decoder with per-scale fusion, no attention.
    SeSd,
    /// SE-SD with embedded-Gaussian matching over the whole image on the encoder.
    SeSdEgMnl,
    /// SE-SD with embedded-Gaussian matching along rows.
    SeSdEgMea,
    /// SE-SD with optimal-transport matching over the whole image on the encoder.
    SeSdOtMnl,
    /// The paper's H-Net: OT-MEA blocks on the encoder and the decoder.
    Hnet,
    /// Beyond the paper: the disparity read out of a band-limited plan, refined.
    HnetPlan,
}

impl Variant {
    pub const ALL: [Variant; 7] = [
        Variant::Backbone,
        Variant::SeSd,
        Variant::SeSdEgMnl,
        Variant::SeSdEgMea,
        Variant::SeSdOtMnl,
        Variant::Hnet,
        Variant::HnetPlan,
    ];

    /// The name used on the command line, in configs and checkpoints.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Backbone => "backbone",
            Variant::SeSd => "se-sd",
            Variant::SeSdEgMnl => "se-sd-eg-mnl",
            Variant::SeSdEgMea => "se-sd-eg-mea",
            Variant::SeSdOtMnl => "se-sd-ot-mnl",
            Variant::Hnet => "hnet",
            Variant::HnetPlan => "hnet-plan",
        }
    }

    /// Every variant's name, comma-separated (for error messages).
    pub fn names() -> String {
        Variant::ALL.map(Variant::name).join(", ")
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Variant {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match Variant::ALL.into_iter().find(|v| v.name() == s) {
            Some(v) => Ok(v),
            None => bail!("unknown variant `{s}` (expected one of {})", Variant::names()),
        }
    }
}

/// How two views' features are matched inside a mutual attention block.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Matching {
    /// No attention block.
    None,
    /// Embedded Gaussian, Eq. 2: softmax of C1(X1)ᵀC2(X2).
    Eg,
    /// Optimal transport, Eq. 4–5, solved by unrolled Sinkhorn.
    Ot,
}

/// How the Siamese branches are fused at each encoder level (`model/fusion.rs`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fusion {
    /// The paper's (§3.1): each branch's map replaced by a convolution of the concatenated pair.
    Concat,
    /// The branch's own map plus the fused one through per-channel gates that start at zero (a
    /// fresh network is monocular); what checkpoints without this key were trained with.
    #[default]
    Gated,
}

/// Which pixels may match: the same row of a rectified pair (MEA) or the whole image (MNL).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    Mea,
    Mnl,
}

/// The `model` section as configs and checkpoints write it: one flat object, each key documented
/// here. [`ModelConfig`] is what the code holds, with `hnet-plan`'s keys gathered into a
/// [`PlanConfig`] that exists only when `plan_readout` is set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelKeys {
    /// Two views in, Siamese encoder + per-scale fusion + Siamese decoder (§3.1). False = Monodepth2 backbone.
    siamese: bool,
    /// How the branches are fused (`concat`, the paper's, or `gated`, which starts monocular).
    #[serde(default)]
    fusion: Fusion,
    /// Attention output projections start at zero, so a fresh block is the identity (true for
    /// checkpoints without this key); false starts them random, as a plain 1×1 convolution.
    #[serde(default = "default_true")]
    zero_start_attention: bool,
    /// Each MEA block also adds its matching's read-out disparity (soft-argmax around the mode,
    /// `model/plan/readout.rs`) to both branches through its own 1×1 projection, so the branches
    /// carry where the match is, not only what the other view looks like there. Off in the paper.
    #[serde(default)]
    attention_disparity: bool,
    matching: Matching,
    scope: Scope,
    /// Encoder feature levels (0 = 1/2 … 4 = 1/32) followed by an attention block; the paper: [2, 3, 4].
    encoder_attention: Vec<usize>,
    /// Decoder up-blocks (4 = first, at 1/16 … 0 = last) followed by an attention block; the paper: [4, 3, 2].
    decoder_attention: Vec<usize>,
    /// Attention embedding width = channels / reduction (Wang et al.'s non-local blocks use 2).
    attention_reduction: i64,
    /// Unrolled Sinkhorn iterations for OT matching.
    sinkhorn_iters: i64,
    /// Entropic regularisation ε of the OT problem (cost e^{1-sim} lies in [1, e²]).
    sinkhorn_eps: f64,
    /// Initial bias of the sigmoid disparity heads; −4 starts at ≈1 % of the width (see docs).
    disp_head_bias: f64,
    /// Depth range of D = 1/(aΩ+b), §3.1.
    min_depth: f64,
    max_depth: f64,
    /// Band-limited matching (MEA only): a left pixel at x may match right pixels x − d with
    /// 0 ≤ d ≤ disparity_band · width, and symmetrically r→l. 0 = the whole row (the paper).
    #[serde(default)]
    disparity_band: f64,
    /// Beyond the paper: read a disparity out of the plan of the attention block after this encoder
    /// level (its expected displacement, STTR-style) and let the decoder predict a residual around it.
    #[serde(default)]
    plan_readout: Option<usize>,
    /// Largest decoder residual around the read-out, as a fraction of the width (tanh-bounded).
    #[serde(default = "default_residual_range")]
    residual_range: f64,
    /// Refine the read-out coarse-to-fine on each finer encoder level's grid (down to 1/2) over
    /// ±`refine_radius` pixels of that grid (0 = off).
    #[serde(default)]
    refine_radius: i64,
    /// After the 1/2 grid, refine once more at full resolution by matching the images' own
    /// patches of this side (zero-mean, normalised: ZNCC), which needs no training and gives the
    /// finest grid; 0 = no such step. Odd, 3..=9.
    #[serde(default)]
    refine_image_patch: i64,
    /// Before that full-resolution step, this many sweeps of propagation (`model/plan/refine.rs`): in
    /// each round of a sweep, each pixel also tries the disparities found `propagation_jumps[i]`
    /// pixels away (left, right, up, down) and keeps the best-matching window's, so pixels beside
    /// an object's edge stop reading a blend of both sides or the object's own disparity. At
    /// inference only (not in training steps). 0 = off; 0..=8.
    #[serde(default)]
    propagation_rounds: i64,
    /// The distances in image pixels of one propagation sweep's rounds, in order (1..=64 each, at
    /// most 8 rounds).
    #[serde(default = "default_propagation_jumps")]
    propagation_jumps: Vec<i64>,
    /// Learned full-resolution matching features (`model/plan/fine.rs`), this many channels: the
    /// network's output at full resolution is propagated (`fine_propagation_rounds`) and stepped
    /// ±`refine_radius` pixels by their cosine, in training as at inference. 0 = off; 0..=64.
    #[serde(default)]
    fine_features: i64,
    /// Sweeps of propagation (jumps `propagation_jumps`) on the learned features before their
    /// step; 0..=8, needs `fine_features`.
    #[serde(default)]
    fine_propagation_rounds: i64,
    /// Learned edge-aware refinement of the full-resolution disparity (`model/plan/edge.rs`,
    /// StereoNet's), this many channels: a dilated residual network sees each view's image, its
    /// disparity and the photometric error of the other view warped by it, and corrects the
    /// disparity, in training as at inference. 0 = off; 0..=64.
    #[serde(default)]
    edge_refinement: i64,
    /// The edge refinement also sees a local cost volume: the ZNCC of 5×5 image windows with the
    /// other view's at the match shifted by −R … R pixels (`model/plan/edge.rs`), as RAFT-Stereo
    /// looks its correlation up around the estimate. 0 = off; 0..=8, needs `edge_refinement`.
    #[serde(default)]
    edge_cost_radius: i64,
    /// Iterations of RAFT-Stereo's refinement on the 1/4 grid (`model/plan/iterative.rs`): a
    /// ConvGRU reads the correlation of learned features looked up around the decoder's 1/4
    /// disparity, moves it, and upsamples it by learned convex weights; its last iteration is the
    /// full-resolution output, and the loss sees every iteration. 0 = off; 0..=8.
    #[serde(default)]
    gru_iterations: i64,
    /// Give the read-out's edge pixels whose match lies outside the other image their inner
    /// neighbour's disparity (`model/plan/occlusion.rs`); needs `plan_readout`.
    #[serde(default)]
    border_fill: bool,
    /// OT only: an occlusion bin (SuperGlue/STTR) that positions without a match send their mass
    /// to, instead of onto their neighbours' matches (`model/sinkhorn.rs`).
    #[serde(default)]
    occlusion_bin: bool,
    /// Pixels (a multiple of 32) by which both images are padded left and right, edge columns
    /// repeated, before the network runs; outputs are cropped back. Near the sides, the zero
    /// padding of every convolution otherwise makes a pixel's features differ from its match's,
    /// which sits at another distance from the side. The disparity band stays a fraction of the
    /// real width (`model/plan/padding.rs`).
    #[serde(default)]
    side_padding: i64,
    /// A `median_filter`×`median_filter` median of the read-out after each grid it is refined on
    /// (`model/plan/median.rs`): removes isolated wrong matches. 0 = off; odd, 3..=9.
    #[serde(default)]
    median_filter: i64,
    /// Left-right consistency check of the finest read-out, in its pixels (`model/plan/consistency.rs`):
    /// a pixel whose match in the other view reads a disparity more than this far from its own,
    /// or lies outside that view, takes the farther of its nearest consistent neighbours on the
    /// row, and the median is applied once more. At inference only; 0 = off.
    #[serde(default)]
    lr_check: f64,
}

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
    /// `hnet-plan`'s read-out and the stages around it (the keys are documented on [`ModelKeys`]).
    pub plan: Option<PlanConfig>,
}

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
    pub edge_refinement: i64,
    pub edge_cost_radius: i64,
    pub gru_iterations: i64,
    pub refine_image_patch: i64,
    pub propagation_rounds: i64,
    pub propagation_jumps: Vec<i64>,
    pub border_fill: bool,
    pub median_filter: i64,
    pub lr_check: f64,
}

impl TryFrom<ModelKeys> for ModelConfig {
    type Error = String;
    fn try_from(k: ModelKeys) -> std::result::Result<Self, String> {
        let plan = match k.plan_readout {
            Some(readout_level) => Some(PlanConfig {
                readout_level,
                residual_range: k.residual_range,
                refine_radius: k.refine_radius,
                fine_features: k.fine_features,
                fine_propagation_rounds: k.fine_propagation_rounds,
                edge_refinement: k.edge_refinement,
                edge_cost_radius: k.edge_cost_radius,
                gru_iterations: k.gru_iterations,
                refine_image_patch: k.refine_image_patch,
                propagation_rounds: k.propagation_rounds,
                propagation_jumps: k.propagation_jumps,
                border_fill: k.border_fill,
                median_filter: k.median_filter,
                lr_check: k.lr_check,
            }),
            None => {
                let set = [
                    ("refine_radius", k.refine_radius != 0),
                    ("fine_features", k.fine_features != 0),
                    ("fine_propagation_rounds", k.fine_propagation_rounds != 0),
                    ("edge_refinement", k.edge_refinement != 0),
                    ("edge_cost_radius", k.edge_cost_radius != 0),
                    ("gru_iterations", k.gru_iterations != 0),
                    ("refine_image_patch", k.refine_image_patch != 0),
                    ("propagation_rounds", k.propagation_rounds != 0),
                    ("border_fill", k.border_fill),
                    ("median_filter", k.median_filter != 0),
                    ("lr_check", k.lr_check != 0.0),
                ];
                if let Some((key, _)) = set.iter().find(|(_, on)| *on) {
                    return Err(format!(
                        "model.{key} is a stage of hnet-plan's read-out: set model.plan_readout (as hnet-plan does)"
                    ));
                }
                None
            }
        };
        Ok(ModelConfig {
            siamese: k.siamese,
            fusion: k.fusion,
            zero_start_attention: k.zero_start_attention,
            attention_disparity: k.attention_disparity,
            matching: k.matching,
            scope: k.scope,
            encoder_attention: k.encoder_attention,
            decoder_attention: k.decoder_attention,
            attention_reduction: k.attention_reduction,
            sinkhorn_iters: k.sinkhorn_iters,
            sinkhorn_eps: k.sinkhorn_eps,
            disp_head_bias: k.disp_head_bias,
            min_depth: k.min_depth,
            max_depth: k.max_depth,
            disparity_band: k.disparity_band,
            occlusion_bin: k.occlusion_bin,
            side_padding: k.side_padding,
            plan,
        })
    }
}

impl From<ModelConfig> for ModelKeys {
    fn from(c: ModelConfig) -> Self {
        let p = c.plan.clone().unwrap_or_else(PlanConfig::off);
        ModelKeys {
            siamese: c.siamese,
            fusion: c.fusion,
            zero_start_attention: c.zero_start_attention,
            attention_disparity: c.attention_disparity,
            matching: c.matching,
            scope: c.scope,
            encoder_attention: c.encoder_attention,
            decoder_attention: c.decoder_attention,
            attention_reduction: c.attention_reduction,
            sinkhorn_iters: c.sinkhorn_iters,
            sinkhorn_eps: c.sinkhorn_eps,
            disp_head_bias: c.disp_head_bias,
            min_depth: c.min_depth,
            max_depth: c.max_depth,
            disparity_band: c.disparity_band,
            plan_readout: c.plan.map(|p| p.readout_level),
            residual_range: p.residual_range,
            refine_radius: p.refine_radius,
            refine_image_patch: p.refine_image_patch,
            propagation_rounds: p.propagation_rounds,
            propagation_jumps: p.propagation_jumps,
            fine_features: p.fine_features,
            fine_propagation_rounds: p.fine_propagation_rounds,
            edge_refinement: p.edge_refinement,
            edge_cost_radius: p.edge_cost_radius,
            gru_iterations: p.gru_iterations,
            border_fill: p.border_fill,
            occlusion_bin: c.occlusion_bin,
            side_padding: c.side_padding,
            median_filter: p.median_filter,
            lr_check: p.lr_check,
        }
    }
}

impl PlanConfig {
    /// Every stage off: what the keys of a network without a plan hold (level 0 is unused).
    fn off() -> Self {
        PlanConfig {
            readout_level: 0,
            residual_range: default_residual_range(),
            refine_radius: 0,
            fine_features: 0,
            fine_propagation_rounds: 0,
            edge_refinement: 0,
            edge_cost_radius: 0,
            gru_iterations: 0,
            refine_image_patch: 0,
            propagation_rounds: 0,
            propagation_jumps: default_propagation_jumps(),
            border_fill: false,
            median_filter: 0,
            lr_check: 0.0,
        }
    }

    /// Checks the plan stages' ranges and dependencies; errors name the offending key.
    fn validate(&self) -> Result<()> {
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
        if self.propagation_jumps.is_empty()
            || self.propagation_jumps.len() > 8
            || self.propagation_jumps.iter().any(|j| !(1..=64).contains(j))
        {
            bail!(
                "model.propagation_jumps must list 1 to 8 distances in 1..=64 pixels, got {:?}",
                self.propagation_jumps
            );
        }
        if self.propagation_rounds > 0 && self.refine_image_patch == 0 {
            bail!("model.propagation_rounds compares image windows: set model.refine_image_patch");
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
        if !(0..=64).contains(&self.edge_refinement) {
            bail!("model.edge_refinement must be in 0..=64 channels, got {}", self.edge_refinement);
        }
        if !(0..=8).contains(&self.edge_cost_radius) {
            bail!("model.edge_cost_radius must be in 0..=8 pixels, got {}", self.edge_cost_radius);
        }
        if self.edge_cost_radius > 0 && self.edge_refinement == 0 {
            bail!("model.edge_cost_radius is an input of the edge refinement: set model.edge_refinement");
        }
        if !(0..=8).contains(&self.gru_iterations) {
            bail!("model.gru_iterations must be in 0..=8, got {}", self.gru_iterations);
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
}

fn default_true() -> bool {
    true
}

fn default_residual_range() -> f64 {
    0.05
}

/// One jump of 4 px per round, what checkpoints from before `propagation_jumps` used.
fn default_propagation_jumps() -> Vec<i64> {
    vec![4]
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
        let plan = self.plan.as_ref().map(|p| PlanConfig {
            refine_image_patch: 0,
            propagation_rounds: 0,
            lr_check: 0.0,
            median_filter: 0,
            border_fill: false,
            ..p.clone()
        });
        ModelConfig { plan, ..self.clone() }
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
        let plan = self.plan.as_ref().map(|p| PlanConfig {
            propagation_jumps: p
                .propagation_jumps
                .iter()
                .map(|&j| ((j as f64 * k).round() as i64).clamp(1, 64))
                .collect(),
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
