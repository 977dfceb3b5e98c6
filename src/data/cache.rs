//! Keeps every pair of a dataset in memory after its first load, so an epoch over a rendered
//! or decoded dataset costs the work once.
use super::{StereoDataset, StereoPair};
use anyhow::Result;
use std::sync::Mutex;

pub struct Cached<D: StereoDataset> {
    inner: D,
    slots: Mutex<Vec<Option<StereoPair>>>,
}

impl<D: StereoDataset> Cached<D> {
    pub fn new(inner: D) -> Self {
        let n = inner.len();
        Cached { inner, slots: Mutex::new((0..n).map(|_| None).collect()) }
    }
}

fn share(p: &StereoPair) -> StereoPair {
    StereoPair {
        left: p.left.shallow_clone(),
        right: p.right.shallow_clone(),
        depth_left: p.depth_left.as_ref().map(|t| t.shallow_clone()),
        depth_right: p.depth_right.as_ref().map(|t| t.shallow_clone()),
        fx: p.fx,
        baseline: p.baseline,
        name: p.name.clone(),
    }
}

impl<D: StereoDataset> StereoDataset for Cached<D> {
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn pairs_per_epoch(&self) -> usize {
        self.inner.pairs_per_epoch()
    }

    fn get(&self, index: usize) -> Result<StereoPair> {
        if let Some(p) = self.slots.lock().expect("cache lock").get(index).and_then(|s| s.as_ref()) {
            return Ok(share(p));
        }
        let pair = self.inner.get(index)?;
        if let Some(slot) = self.slots.lock().expect("cache lock").get_mut(index) {
            *slot = Some(share(&pair));
        }
        Ok(pair)
    }

    fn describe(&self) -> String {
        self.inner.describe()
    }
}
