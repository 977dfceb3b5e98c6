//! KITTI raw (Geiger et al. 2013) in its standard layout:
//! `<root>/<date>/<date>_drive_XXXX_sync/image_0{2,3}/data/NNNNNNNNNN.{png,jpg}`,
//! `.../velodyne_points/data/NNNNNNNNNN.bin`, `<root>/<date>/calib_{cam_to_cam,velo_to_cam}.txt`.
//!
//! Pairs: a split line names the target camera; the pair's `left` is that camera's image and
//! `right` the other camera's. For an `r` line both images (and the depth) are mirrored
//! horizontally, so the pair stays geometrically left/right (a mirrored right view is a valid
//! left view of the mirrored scene), which is what a stereo network expects.
use crate::data::{StereoDataset, StereoPair};
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

pub mod calib;
#[cfg(any(test, feature = "fixtures"))]
pub mod fixture;
pub mod gt;
pub mod split;
pub mod velodyne;

use calib::CameraCalib;
use split::{Side, SplitEntry};

pub use crate::model::depth::KITTI_BASELINE;

/// A split of KITTI raw frames under `root`.
pub struct KittiRaw {
    root: PathBuf,
    entries: Vec<SplitEntry>,
    with_depth: bool,
    calibs: Mutex<HashMap<(String, u8), Arc<CameraCalib>>>,
}

impl KittiRaw {
    /// A dataset over `entries`; `root` must be a folder.
    pub fn new(root: &Path, entries: Vec<SplitEntry>) -> Result<Self> {
        if !root.is_dir() {
            bail!("KITTI root {} is not a folder", root.display());
        }
        Ok(KittiRaw { root: root.to_path_buf(), entries, with_depth: false, calibs: Mutex::new(HashMap::new()) })
    }

    /// A dataset over a built-in split (`eigen`, `eigen_zhou`, ...) or a split file.
    pub fn open(root: &Path, split: &str) -> Result<Self> {
        Self::new(root, split::load_split(split)?)
    }

    /// Also project the velodyne scan into `depth_left` for every pair (off by default).
    pub fn with_depth(mut self, on: bool) -> Self {
        self.with_depth = on;
        self
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn entries(&self) -> &[SplitEntry] {
        &self.entries
    }

    fn drive_dir(&self, e: &SplitEntry) -> PathBuf {
        self.root.join(&e.folder)
    }

    /// Image of camera `side` for the entry's frame: `.png` if present, else `.jpg`.
    pub fn image_path(&self, e: &SplitEntry, side: Side) -> Option<PathBuf> {
        let base = self.drive_dir(e).join(format!("image_0{}", side.camera())).join("data");
        ["png", "jpg"].iter().map(|ext| base.join(format!("{}.{ext}", e.stem()))).find(|p| p.is_file())
    }

    /// The path reported when neither image extension exists.
    pub fn expected_image_path(&self, e: &SplitEntry, side: Side) -> PathBuf {
        self.drive_dir(e).join(format!("image_0{}", side.camera())).join("data").join(format!("{}.png", e.stem()))
    }

    pub fn velodyne_path(&self, e: &SplitEntry) -> PathBuf {
        self.drive_dir(e).join("velodyne_points").join("data").join(format!("{}.bin", e.stem()))
    }

    /// Calibration files of the entry's date.
    pub fn calib_paths(&self, e: &SplitEntry) -> [PathBuf; 2] {
        let d = self.root.join(&e.date);
        [d.join("calib_cam_to_cam.txt"), d.join("calib_velo_to_cam.txt")]
    }

    /// The date's calibration for camera 2 or 3 (read once, then cached).
    pub fn calib(&self, date: &str, cam: u8) -> Result<Arc<CameraCalib>> {
        let key = (date.to_string(), cam);
        if let Some(c) = self.calibs.lock().unwrap().get(&key) {
            return Ok(c.clone());
        }
        let c = Arc::new(CameraCalib::read(&self.root.join(date), cam)?);
        self.calibs.lock().unwrap().insert(key, c.clone());
        Ok(c)
    }

    /// Files the entry lacks: both images if `images`, the scan and calibration if `velodyne`.
    pub fn missing_files(&self, e: &SplitEntry, images: bool, velodyne: bool) -> Vec<PathBuf> {
        let mut out = Vec::new();
        if images {
            for side in [e.side, e.side.other()] {
                if self.image_path(e, side).is_none() {
                    out.push(self.expected_image_path(e, side));
                }
            }
        }
        if velodyne {
            let v = self.velodyne_path(e);
            if !v.is_file() {
                out.push(v);
            }
            out.extend(self.calib_paths(e).into_iter().filter(|p| !p.is_file()));
        }
        out
    }

    /// Velodyne ground truth of the entry's target camera, at that date's image size.
    pub fn velodyne_depth(&self, e: &SplitEntry) -> Result<velodyne::SparseDepth> {
        let calib = self.calib(&e.date, e.side.camera())?;
        let points = velodyne::read_velodyne(&self.velodyne_path(e))?;
        Ok(velodyne::project_to_depth(&points, &calib))
    }
}

impl StereoDataset for KittiRaw {
    fn len(&self) -> usize {
        self.entries.len()
    }
    fn pairs_per_epoch(&self) -> usize {
        let frames: std::collections::HashSet<_> = self.entries.iter().map(|e| (&e.date, &e.folder, e.frame)).collect();
        frames.len()
    }

    fn get(&self, index: usize) -> Result<StereoPair> {
        let e = self
            .entries
            .get(index)
            .with_context(|| format!("KITTI index {index} out of range ({} frames)", self.entries.len()))?;
        let load = |side: Side| -> Result<tch::Tensor> {
            let p = self.image_path(e, side).with_context(|| {
                format!(
                    "KITTI frame {}: image {} (or .jpg) is missing",
                    e.name(),
                    self.expected_image_path(e, side).display()
                )
            })?;
            crate::image_io::load_rgb(&p)
        };
        let mut left = load(e.side)?;
        let mut right = load(e.side.other())?;
        if left.size() != right.size() {
            bail!(
                "KITTI frame {}: left and right images differ in size ({:?} vs {:?})",
                e.name(),
                left.size(),
                right.size()
            );
        }
        let fx = self.calib(&e.date, 2)?.fx();
        let mut depth = if self.with_depth {
            let d = self.velodyne_depth(e)?;
            Some(tch::Tensor::from_slice(&d.depth).view([d.height as i64, d.width as i64]))
        } else {
            None
        };
        if e.side == Side::Right {
            left = left.flip([2]);
            right = right.flip([2]);
            depth = depth.map(|d| d.flip([1]));
        }
        Ok(StereoPair {
            left,
            right,
            depth_left: depth,
            depth_right: None,
            fx,
            baseline: KITTI_BASELINE,
            name: e.name(),
        })
    }

    fn describe(&self) -> String {
        format!("KITTI raw at {}, {} frames", self.root.display(), self.entries.len())
    }
}

#[cfg(test)]
pub(crate) mod tests;
