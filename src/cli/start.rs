//! Where a command's network comes from: a checkpoint, or a fresh network of a variant (shared by
//! `adapt` and `diagnose`).
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("start").required(true).args(["checkpoint", "from_scratch"])))]
pub struct ModelStart {
    /// Checkpoint to start from (run folder or checkpoint folder).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Start from a freshly initialised network of `--variant` instead.
    #[arg(long)]
    pub from_scratch: bool,
    /// Variant for --from-scratch (one of backbone, se-sd, se-sd-eg-mnl, se-sd-eg-mea, se-sd-ot-mnl, hnet, hnet-plan).
    #[arg(long, default_value = "hnet-plan")]
    pub variant: String,
}
