//! `hnet plot RUN_DIR`: the run's training loss and validation metrics as a PNG.
use crate::image_io::save_rgb;
use crate::viz::plot::{plot, read_log};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct PlotArgs {
    /// A run folder (with metrics.jsonl) or a metrics.jsonl file.
    pub run: PathBuf,
    /// Output PNG (default: RUN_DIR/metrics.png).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: PlotArgs) -> Result<()> {
    let (log_path, dir) = if args.run.is_dir() {
        (args.run.join("metrics.jsonl"), args.run.clone())
    } else {
        (args.run.clone(), args.run.parent().map(|p| p.to_path_buf()).unwrap_or_default())
    };
    let log = read_log(&log_path)?;
    let out = args.out.unwrap_or_else(|| dir.join("metrics.png"));
    save_rgb(&out, &plot(&log).to_tensor())?;
    println!("{} training steps, {} validations -> {}", log.loss.len(), log.abs_rel.len(), out.display());
    Ok(())
}
