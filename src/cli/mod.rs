//! The `hnet` command line: one subcommand per job.
use anyhow::Result;
use clap::{Parser, Subcommand};

mod params;

#[derive(Parser, Debug)]
#[command(name = "hnet", version, about = "H-Net: unsupervised stereo depth estimation (train, evaluate, predict) on libtorch")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Parameter counts of every variant next to the paper's Table 3.
    Params(params::ParamsArgs),
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Params(a) => params::run(a),
    }
}
