//! The `hnet` command line: one subcommand per job.
use anyhow::Result;
use clap::{Parser, Subcommand};

mod synth;

#[derive(Parser, Debug)]
#[command(name = "hnet", version, about = "H-Net: unsupervised stereo depth estimation (train, evaluate, predict) on libtorch")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    Synth(synth::SynthArgs),
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Synth(args) => synth::run(args),
    }
}
