//! Where a command's network comes from: a checkpoint, or a fresh network of a variant or a config
//! (shared by `adapt` and `diagnose`).
use crate::config::{RunConfig, Variant};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("start").required(true).args(["checkpoint", "from_scratch"])))]
pub struct ModelStart {
    /// Checkpoint to start from (run folder or checkpoint folder).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Start from a freshly initialised network of `--variant` (or of `--config`) instead.
    #[arg(long)]
    pub from_scratch: bool,
    /// Variant for --from-scratch, with its preset's settings.
    #[arg(long, value_enum, default_value_t = Variant::HnetPlan)]
    pub variant: Variant,
    /// Config for --from-scratch instead of --variant's preset: a JSON file, or the name of a preset
    /// built into the binary. Its model keys build the network; its train keys (the loss terms)
    /// are those `adapt` trains with.
    #[arg(long, requires = "from_scratch", conflicts_with = "variant")]
    pub config: Option<PathBuf>,
}

impl ModelStart {
    /// The config of the fresh network: `--config`, or `--variant`'s preset.
    pub fn fresh_config(&self) -> Result<RunConfig> {
        match &self.config {
            Some(path) => RunConfig::load(path),
            None => Ok(RunConfig::for_variant(self.variant)),
        }
    }
}
