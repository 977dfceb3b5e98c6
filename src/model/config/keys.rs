//! The `model` section as configs and checkpoints write it (one flat object, each key documented
//! here) and its conversion to and from [`ModelConfig`], which gathers `hnet-plan`'s keys into a
//! [`PlanConfig`].
use super::{FillPick, FillTeacher, Fusion, Matching, ModelConfig, PlanConfig, Scope};
use serde::{Deserialize, Serialize};

/// The `model` section as configs and checkpoints write it: one flat object, each key documented
/// here. [`ModelConfig`] is what the code holds, with `hnet-plan`'s keys gathered into a
/// [`PlanConfig`] that exists only when `plan_readout` is set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ModelKeys {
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
    /// Propagation and the image-window step leave alone the pixels whose window has less
    /// horizontal texture than this (root mean square of the grey image's horizontal difference,
    /// images in [0, 1]; `model/plan/window.rs`): every shift matches such a window alike, so the
    /// network's own disparity stands there. At inference only; 0 = off.
    #[serde(default)]
    window_min_texture: f64,
    /// Learned full-resolution matching features (`model/plan/fine.rs`), this many channels: the
    /// network's output at full resolution is propagated (`fine_propagation_rounds`) and stepped
    /// ±`refine_radius` pixels by their cosine, in training as at inference. 0 = off; 0..=64.
    #[serde(default)]
    fine_features: i64,
    /// Sweeps of propagation (jumps `propagation_jumps`) on the learned features before their
    /// step; 0..=8, needs `fine_features`.
    #[serde(default)]
    fine_propagation_rounds: i64,
    /// Sweeps of that propagation at inference, where they differ from training's (RAFT-Stereo
    /// runs more iterations at inference than in training): each sweep keeps a pixel's disparity
    /// or takes a better-matching neighbour's, so more sweeps converge further. It reads the same
    /// weights, so it can be changed in a checkpoint's `checkpoint.json`. 0 = as in training;
    /// 0..=8, needs `fine_features`.
    #[serde(default)]
    fine_inference_rounds: i64,
    /// The jumps in image pixels of those sweeps at inference (1..=64 each, at most 8), where they
    /// differ from `propagation_jumps`, which training's sweeps run: a last jump of 1 px settles
    /// outlines that 2 px steps over. Empty = `propagation_jumps`; needs `fine_features`.
    #[serde(default)]
    fine_inference_jumps: Vec<i64>,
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
    /// The edge refinement also moves the disparity by a soft-argmax of its cost volume at a
    /// learned temperature, with learned logits (`model/plan/edge.rs`): a learned sub-pixel match.
    /// Needs `edge_cost_radius`.
    #[serde(default)]
    edge_cost_readout: bool,
    /// Iterations of RAFT-Stereo's refinement on the 1/4 grid (`model/plan/iterative.rs`): a
    /// ConvGRU reads the correlation of learned features looked up around the decoder's 1/4
    /// disparity, moves it, and upsamples it by learned convex weights; its last iteration is the
    /// full-resolution output, and the loss sees every iteration. 0 = off; 0..=8.
    #[serde(default)]
    gru_iterations: i64,
    /// A learned stage for the pixels one camera does not see (`model/plan/learned_fill.rs`), this
    /// many channels: it reads the left-right gap of the network's two views and moves a pixel's
    /// disparity to one beside it on its row (a learned attention over offsets of 1 … 60 px),
    /// taught by the post-processing of its own input (`learned_fill_teacher`); in training as at
    /// inference. Needs `border_fill` or `lr_check`. 0 = off; 0..=64.
    #[serde(default)]
    learned_fill: i64,
    /// What teaches the learned fill: `fills` (the occlusion fills of its input, as `--fills-only`
    /// runs them), `full` (every post-processing stage, as the full inference runs them) or
    /// `mixed` (the fills' answer where they move a pixel, every stage's elsewhere).
    #[serde(default)]
    learned_fill_teacher: FillTeacher,
    /// How the learned fill's choice reads its scores at inference: `mean` (their softmax-weighted
    /// mean, as in training) or `top` (the candidate of the largest score).
    #[serde(default)]
    learned_fill_pick: FillPick,
    /// The learned fill's choice also scores the pixel's own disparity (an offset of 0), so that
    /// where its gate opens on a pixel that should stay, the choice can keep it.
    #[serde(default)]
    learned_fill_stay: bool,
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
                fine_inference_rounds: k.fine_inference_rounds,
                fine_inference_jumps: k.fine_inference_jumps,
                edge_refinement: k.edge_refinement,
                edge_cost_radius: k.edge_cost_radius,
                edge_cost_readout: k.edge_cost_readout,
                gru_iterations: k.gru_iterations,
                learned_fill: k.learned_fill,
                learned_fill_teacher: k.learned_fill_teacher,
                learned_fill_pick: k.learned_fill_pick,
                learned_fill_stay: k.learned_fill_stay,
                refine_image_patch: k.refine_image_patch,
                propagation_rounds: k.propagation_rounds,
                propagation_jumps: k.propagation_jumps,
                window_min_texture: k.window_min_texture,
                border_fill: k.border_fill,
                median_filter: k.median_filter,
                lr_check: k.lr_check,
            }),
            None => {
                let set = [
                    ("refine_radius", k.refine_radius != 0),
                    ("fine_features", k.fine_features != 0),
                    ("fine_propagation_rounds", k.fine_propagation_rounds != 0),
                    ("fine_inference_rounds", k.fine_inference_rounds != 0),
                    ("fine_inference_jumps", !k.fine_inference_jumps.is_empty()),
                    ("edge_refinement", k.edge_refinement != 0),
                    ("edge_cost_radius", k.edge_cost_radius != 0),
                    ("edge_cost_readout", k.edge_cost_readout),
                    ("gru_iterations", k.gru_iterations != 0),
                    ("learned_fill", k.learned_fill != 0),
                    ("learned_fill_teacher", k.learned_fill_teacher != FillTeacher::Fills),
                    ("learned_fill_pick", k.learned_fill_pick != FillPick::Mean),
                    ("learned_fill_stay", k.learned_fill_stay),
                    ("refine_image_patch", k.refine_image_patch != 0),
                    ("propagation_rounds", k.propagation_rounds != 0),
                    ("window_min_texture", k.window_min_texture != 0.0),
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
            window_min_texture: p.window_min_texture,
            fine_features: p.fine_features,
            fine_propagation_rounds: p.fine_propagation_rounds,
            fine_inference_rounds: p.fine_inference_rounds,
            fine_inference_jumps: p.fine_inference_jumps,
            edge_refinement: p.edge_refinement,
            edge_cost_radius: p.edge_cost_radius,
            edge_cost_readout: p.edge_cost_readout,
            gru_iterations: p.gru_iterations,
            learned_fill: p.learned_fill,
            learned_fill_teacher: p.learned_fill_teacher,
            learned_fill_pick: p.learned_fill_pick,
            learned_fill_stay: p.learned_fill_stay,
            border_fill: p.border_fill,
            occlusion_bin: c.occlusion_bin,
            side_padding: c.side_padding,
            median_filter: p.median_filter,
            lr_check: p.lr_check,
        }
    }
}

fn default_true() -> bool {
    true
}

pub(super) fn default_residual_range() -> f64 {
    0.05
}

/// One jump of 4 px per round, what checkpoints from before `propagation_jumps` used.
pub(super) fn default_propagation_jumps() -> Vec<i64> {
    vec![4]
}
