//! `hnet synth`: renders the built-in synthetic stereo world to disk (left/right PNGs, 16-bit depth
//! PNGs for both views, calib.json), in the same layout as a folder of pairs for `--data pairs:DIR`.
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

use crate::data::synthetic::{write_dataset, SyntheticConfig};

/// `hnet synth --help`'s description.
pub const LONG_ABOUT: &str =
    "Render synthetic rectified stereo pairs with ground-truth depth (KITTI-like rig: scaled KITTI \
intrinsics, 0.54 m baseline, camera 1.65 m above the road).

Writes OUT/left/000000.png, OUT/right/000000.png (8-bit RGB), OUT/depth_left/000000.png, \
OUT/depth_right/000000.png (16-bit PNG, depth in metres x 256 as KITTI stores it, 0 = invalid, \
i.e. depth >= 256 m) and OUT/calib.json {fx, fy, cx, cy, baseline, width, height}. \
The same --seed, --count and size always give bit-identical files.";

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Output folder (created if missing; existing pairs with the same names are replaced)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Number of stereo pairs to render (at least 1)
    #[arg(long, value_name = "N")]
    pub count: usize,
    /// Random seed of the world; pair i is drawn from (seed, i) alone
    #[arg(long, default_value_t = 0, value_name = "S")]
    pub seed: u64,
    /// Image width in pixels (at least 32)
    #[arg(long, default_value_t = 320)]
    pub width: i64,
    /// Image height in pixels (at least 32)
    #[arg(long, default_value_t = 96)]
    pub height: i64,
}

pub fn run(args: SynthArgs) -> Result<()> {
    let cfg = SyntheticConfig { width: args.width, height: args.height, seed: args.seed, count: args.count };
    cfg.validate()?;
    let start = std::time::Instant::now();
    write_dataset(&args.out, &cfg)
        .with_context(|| format!("cannot write the synthetic dataset to {}", args.out.display()))?;
    tracing::info!(
        "wrote {} synthetic pairs ({}x{}, seed {}) to {} in {:.1} s",
        cfg.count,
        cfg.width,
        cfg.height,
        cfg.seed,
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
