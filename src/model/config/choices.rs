//! The closed sets a model config chooses from: the paper's variants, the matching, the fusion,
//! the learned fill's teacher and pick, the attention's scope, and which stages run at inference.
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

/// What teaches `hnet-plan`'s learned fill (`model.learned_fill_teacher`): the post-processing of
/// its own input, the occlusion fills alone, every post-processing stage, or the two mixed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FillTeacher {
    /// The border fill and the left-right check's fill, as `--fills-only` runs them: the stage
    /// learns the pixels one camera does not see.
    #[default]
    Fills,
    /// Every post-processing stage the config enables, as the full inference runs them (also the
    /// image-window propagation and refinement, the medians): the stage learns their answer
    /// wherever they move a pixel.
    Full,
    /// The fills' answer where the fills move a pixel, every stage's elsewhere: on Motorcycle the
    /// fills taught the pixels one camera does not see better, the full post-processing the edges.
    Mixed,
}

/// How `hnet-plan`'s learned fill reads its choice's scores at inference
/// (`model.learned_fill_pick`); training always reads the mean, which has a gradient.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FillPick {
    /// The softmax-weighted mean of the candidates' disparities, as in training.
    #[default]
    Mean,
    /// The candidate of the largest score: where the scores hesitate between two surfaces the mean
    /// lies on neither. Better on Middlebury Motorcycle's bad-3, worse on the synthetic world's
    /// abs_rel (`docs/experiments.md` §44, §45).
    Top,
}

/// Which pixels may match: the same row of a rectified pair (MEA) or the whole image (MNL).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    Mea,
    Mnl,
}

/// Which of a network's inference stages run: all that its config enables, the network followed
/// by the occlusion fills alone ([`ModelConfig::fills_only`]), or the network alone
/// ([`ModelConfig::network_only`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Stages {
    #[default]
    Full,
    Fills,
    Network,
}

impl Stages {
    /// How a report names the stages that ran (none when all of them did).
    pub fn label(self) -> Option<&'static str> {
        match self {
            Stages::Full => None,
            Stages::Fills => Some("network and occlusion fills"),
            Stages::Network => Some("network only"),
        }
    }
}
