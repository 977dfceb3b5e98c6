//! `hnet average`: one checkpoint whose weights are the mean of several of a run's (SWA-style),
//! for inference.
use crate::train::average::average_checkpoints;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct AverageArgs {
    /// Checkpoints to average (run or checkpoint folders of one network, e.g. a run's last few
    /// `checkpoints/step-N`); at least two.
    #[arg(required = true, num_args = 2..)]
    pub checkpoints: Vec<PathBuf>,
    /// The new run folder the averaged checkpoint goes to (`--checkpoint OUT` takes it).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: AverageArgs) -> Result<()> {
    let dir = average_checkpoints(&args.checkpoints, &args.out)?;
    println!("mean of {} checkpoints -> {}", args.checkpoints.len(), dir.display());
    Ok(())
}
