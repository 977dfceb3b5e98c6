//! Opens a training data source ([`DataSource`]) as training and validation sets.
use crate::config::TrainConfig;
use crate::data::cache::Cached;
use crate::data::cityscapes::Cityscapes;
use crate::data::kitti::KittiRaw;
use crate::data::pairs::{PairsDataset, PairsOptions};
pub use crate::data::spec::{parse_data_source, DataSource};
use crate::data::synthetic::{SyntheticConfig, SyntheticWorld};
use crate::data::{StereoDataset, StereoPair};
use anyhow::{Context, Result};

/// Seed offset of the held-out synthetic validation scenes (disjoint from the training seeds).
pub const SYNTHETIC_VAL_SEED_OFFSET: u64 = 1_000_003;

pub type Split = (Box<dyn StereoDataset>, Option<Box<dyn StereoDataset>>);

/// The first `n` pairs of a dataset (validation sets are capped so an epoch's check stays quick).
pub struct Take<D: StereoDataset> {
    inner: D,
    n: usize,
}

impl<D: StereoDataset> Take<D> {
    pub fn new(inner: D, limit: usize) -> Self {
        let n = if limit == 0 { inner.len() } else { inner.len().min(limit) };
        Take { inner, n }
    }
}

impl<D: StereoDataset> StereoDataset for Take<D> {
    fn len(&self) -> usize {
        self.n
    }
    fn get(&self, index: usize) -> Result<StereoPair> {
        self.inner.get(index)
    }
    fn describe(&self) -> String {
        format!("{} (first {})", self.inner.describe(), self.n)
    }
}

/// The synthetic world's training and held-out validation sets at the training size.
pub fn synthetic(t: &TrainConfig) -> Split {
    let train = SyntheticWorld::new(SyntheticConfig {
        width: t.width,
        height: t.height,
        seed: t.seed,
        count: t.synthetic_train,
    })
    .with_baseline_scale_min(t.synthetic_baseline_min);
    let val = SyntheticWorld::new(SyntheticConfig {
        width: t.width,
        height: t.height,
        seed: t.seed + SYNTHETIC_VAL_SEED_OFFSET,
        count: t.synthetic_val,
    });
    (Box::new(Cached::new(train)), Some(Box::new(Cached::new(val))))
}

/// The validation list that goes with a KITTI training split.
fn kitti_val_split(split: &str) -> Option<&'static str> {
    match split {
        "eigen_zhou" => Some("eigen_zhou_val"),
        "eigen_full" => Some("eigen_full_val"),
        _ => None,
    }
}

/// Training and validation sets for `source`; `split` names the KITTI split list and `pairs` says
/// how a folder of pairs is read.
pub fn open(source: &DataSource, t: &TrainConfig, split: &str, pairs: &PairsOptions) -> Result<Split> {
    let spec = source.to_string();
    match source {
        DataSource::Synthetic => Ok(synthetic(t)),
        DataSource::Kitti(root) => {
            let train = KittiRaw::open(root, split).with_context(|| format!("--data {spec} --split {split}"))?;
            let val: Option<Box<dyn StereoDataset>> = match kitti_val_split(split) {
                Some(v) => {
                    Some(Box::new(Cached::new(Take::new(KittiRaw::open(root, v)?.with_depth(true), t.val_limit))))
                }
                None => None,
            };
            Ok((Box::new(train), val))
        }
        DataSource::Cityscapes(root) => {
            let train = Cityscapes::open(root, "train").with_context(|| format!("--data {spec}"))?;
            let val = Cityscapes::open(root, "val")
                .ok()
                .map(|v| Box::new(Cached::new(Take::new(v, t.val_limit))) as Box<dyn StereoDataset>);
            Ok((Box::new(train), val))
        }
        DataSource::Pairs(root) => {
            let all = PairsDataset::open(root, pairs).with_context(|| format!("--data {spec}"))?;
            if all.skipped() > 0 {
                tracing::warn!("skipped {} bad pairs in {}", all.skipped(), root.display());
            }
            if t.val_fraction <= 0.0 {
                return Ok((Box::new(all), None));
            }
            let (train, val) = all.split(t.val_fraction, t.seed)?;
            // Without ground truth the held-out pairs cannot be scored; keep them out of training anyway.
            let has_gt = val.files().iter().any(|f| f.depth_left.is_some());
            let val: Option<Box<dyn StereoDataset>> =
                has_gt.then(|| Box::new(Take::new(val, t.val_limit)) as Box<dyn StereoDataset>);
            Ok((Box::new(train), val))
        }
    }
}
