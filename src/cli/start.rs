//! Where a command's network comes from: a checkpoint, or a fresh network of a variant (shared by
//! `adapt` and `diagnose`).
use crate::config::Variant;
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
    /// Variant for --from-scratch.
    #[arg(long, value_enum, default_value_t = Variant::HnetPlan)]
    pub variant: Variant,
}
