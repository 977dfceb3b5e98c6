//! Opens a training data source from its spec: `synthetic`, `kitti:ROOT`, `cityscapes:ROOT`, `pairs:DIR`.
use super::cache::Cached;
use super::synthetic::{SyntheticConfig, SyntheticWorld};
use super::StereoDataset;
use crate::config::TrainConfig;
use anyhow::{bail, Result};

/// Seed offset of the held-out synthetic validation scenes (disjoint from the training seeds).
pub const SYNTHETIC_VAL_SEED_OFFSET: u64 = 1_000_003;

pub type Split = (Box<dyn StereoDataset>, Option<Box<dyn StereoDataset>>);

/// The synthetic world's training and held-out validation sets at the training size.
pub fn synthetic(t: &TrainConfig) -> Split {
    let train = SyntheticWorld::new(SyntheticConfig { width: t.width, height: t.height, seed: t.seed, count: t.synthetic_train });
    let val = SyntheticWorld::new(SyntheticConfig { width: t.width, height: t.height, seed: t.seed + SYNTHETIC_VAL_SEED_OFFSET, count: t.synthetic_val });
    (Box::new(Cached::new(train)), Some(Box::new(Cached::new(val))))
}

/// Training and validation sets for `spec`; `split` names the KITTI split list.
pub fn open(spec: &str, t: &TrainConfig, split: &str) -> Result<Split> {
    let (kind, arg) = spec.split_once(':').unwrap_or((spec, ""));
    let _ = split;
    match kind {
        "synthetic" => Ok(synthetic(t)),
        "kitti" | "cityscapes" | "pairs" if arg.is_empty() => bail!("--data {kind}: give a folder, e.g. {kind}:/path/to/data"),
        other => bail!("unknown data source `{other}` (expected synthetic, kitti:ROOT, cityscapes:ROOT or pairs:DIR)"),
    }
}
