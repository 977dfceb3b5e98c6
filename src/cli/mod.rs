//! The `hnet` command line: one subcommand per job.
use anyhow::Result;
use clap::{Parser, Subcommand};

mod eval;
mod export_gt;

#[derive(Parser, Debug)]
#[command(name = "hnet", version, about = "H-Net: unsupervised stereo depth estimation (train, evaluate, predict) on libtorch")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Evaluate depth on KITTI (Eigen split) or Cityscapes.
    Eval(eval::EvalArgs),
    /// Compute and cache a KITTI split's ground-truth depth.
    ExportGt(export_gt::ExportGtArgs),
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Eval(a) => eval::run(a),
        Command::ExportGt(a) => export_gt::run(a),
    }
}
