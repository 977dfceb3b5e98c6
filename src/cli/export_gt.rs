//! `hnet export-gt`: computes a KITTI split's ground-truth depth once (velodyne projection, or
//! the benchmark's annotated maps for `eigen_benchmark`) and caches it for `hnet eval`.
use crate::data::kitti::gt::{compute_ground_truth, default_cache_path, GtKind};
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
}

/// The GT source a split uses.
pub fn gt_kind(split: &str) -> GtKind {
    if split == "eigen_benchmark" {
        GtKind::Benchmark
    } else {
        GtKind::Velodyne
    }
}

pub fn run(args: ExportGtArgs) -> Result<()> {
    let ds = KittiRaw::open(&args.data_path, &args.split)?;
    let (gt, skipped) = compute_ground_truth(&ds, gt_kind(&args.split), args.skip_missing)?;
    let out = args.out.unwrap_or_else(|| default_cache_path(&args.data_path, &args.split));
    gt.save(&out)?;
    println!("wrote ground truth for {} of {} frames of split {} to {}", gt.maps.len() - skipped.len(), gt.maps.len(), args.split, out.display());
    if !skipped.is_empty() {
        println!("skipped {} frames with missing files", skipped.len());
    }
    Ok(())
}
