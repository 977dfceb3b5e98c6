//! `hnet export-gt`: computes a KITTI split's ground-truth depth once (velodyne projection, or
//! the benchmark's annotated maps for `eigen_benchmark`), or imports maps made elsewhere, and
//! caches it for `hnet eval`.
use crate::data::kitti::gt::{compute_ground_truth, default_cache_path, import_npy_dir, GtKind};
use crate::data::kitti::KittiRaw;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ExportGtArgs {
    /// Built-in split (eigen, eigen_benchmark, ...) or a split file.
    #[arg(long, default_value = "eigen")]
    pub split: String,
    /// KITTI raw root (holds the <date>/ folders).
    #[arg(long)]
    pub data_path: PathBuf,
    /// Output file (default: <data-path>/gt_depths_<split>.safetensors, where `hnet eval` looks).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Record frames with missing files as skipped instead of failing.
    #[arg(long)]
    pub skip_missing: bool,
    /// Import the maps instead of computing them: DIR/000000.npy, 000001.npy, … one H×W depth in
    /// metres per split line, in split order (monodepth2's gt_depths.npz unpacked by
    /// scripts/import_monodepth2_gt.py).
    #[arg(long, value_name = "DIR", conflicts_with = "skip_missing")]
    pub from_npy: Option<PathBuf>,
}

pub fn run(args: ExportGtArgs) -> Result<()> {
    let ds = KittiRaw::open(&args.data_path, &args.split)?;
    let (gt, skipped) = match &args.from_npy {
        Some(dir) => (import_npy_dir(dir, ds.entries())?, vec![]),
        None => compute_ground_truth(&ds, GtKind::for_split(&args.split), args.skip_missing)?,
    };
    let out = args.out.unwrap_or_else(|| default_cache_path(&args.data_path, &args.split));
    gt.save(&out)?;
    println!(
        "wrote ground truth for {} of {} frames of split {} to {}",
        gt.maps.len() - skipped.len(),
        gt.maps.len(),
        args.split,
        out.display()
    );
    if !skipped.is_empty() {
        println!("skipped {} frames with missing files", skipped.len());
    }
    Ok(())
}
