//! Ground-truth depth for a KITTI test split, and its cache file (safetensors: one `[H, W]`
//! float map per frame named by index, `[0, 0]` for a skipped frame, plus the split's fingerprint).
use super::split::{fingerprint, SplitEntry};
use super::KittiRaw;
use crate::data::check_missing;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor};

/// Where a split's ground truth comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GtKind {
    /// Projected velodyne scans (Eigen et al. 2014).
    Velodyne,
    /// The KITTI depth benchmark's annotated maps (Uhrig et al. 2017), 16-bit PNG of depth × 256.
    Benchmark,
}

impl GtKind {
    /// The ground truth a split is scored against: `eigen_benchmark` the annotated maps, every
    /// other split the projected scans.
    pub fn for_split(split: &str) -> GtKind {
        if split == "eigen_benchmark" {
            GtKind::Benchmark
        } else {
            GtKind::Velodyne
        }
    }
}

/// One map per split entry; None for frames skipped as missing.
pub struct GroundTruth {
    pub maps: Vec<Option<Tensor>>,
    pub fingerprint: u64,
}

/// Candidate locations of an annotated benchmark map, searched in order:
/// `<root>/<date>/<drive>/proj_depth/groundtruth/image_0c/`, then `<root>/<drive>/...`,
/// `<root>/train/<drive>/...`, `<root>/val/<drive>/...` (the layouts of the depth-annotated archive).
pub fn benchmark_candidates(root: &Path, e: &SplitEntry) -> Vec<PathBuf> {
    let drive = e.folder.rsplit('/').next().unwrap_or(&e.folder);
    let tail = PathBuf::from("proj_depth")
        .join("groundtruth")
        .join(format!("image_0{}", e.side.camera()))
        .join(format!("{}.png", e.stem()));
    vec![
        root.join(&e.folder).join(&tail),
        root.join(drive).join(&tail),
        root.join("train").join(drive).join(&tail),
        root.join("val").join(drive).join(&tail),
    ]
}

/// Computes ground truth for every entry; missing inputs are an error listing them, or with
/// `skip_missing` those frames become None. Returns the maps and the skipped entries' indices.
pub fn compute_ground_truth(ds: &KittiRaw, kind: GtKind, skip_missing: bool) -> Result<(GroundTruth, Vec<usize>)> {
    let entries = ds.entries();
    let missing: Vec<Vec<PathBuf>> = entries
        .iter()
        .map(|e| match kind {
            GtKind::Velodyne => ds.missing_files(e, false, true),
            GtKind::Benchmark => {
                let c = benchmark_candidates(ds.root(), e);
                if c.iter().any(|p| p.is_file()) {
                    vec![]
                } else {
                    vec![c[0].clone()]
                }
            }
        })
        .collect();
    let skipped = check_missing("test frames", &missing, skip_missing)?;
    let mut maps = Vec::with_capacity(entries.len());
    let what = match kind {
        GtKind::Velodyne => "projecting scans",
        GtKind::Benchmark => "reading maps",
    };
    let bar = crate::progress::Progress::new(what, entries.len(), "frames");
    for (i, e) in entries.iter().enumerate() {
        bar.inc(String::new);
        if !missing[i].is_empty() {
            maps.push(None);
            continue;
        }
        let map = match kind {
            GtKind::Velodyne => {
                let d = ds.velodyne_depth(e).with_context(|| format!("ground truth of {}", e.name()))?;
                Tensor::from_slice(&d.depth).view([d.height as i64, d.width as i64])
            }
            GtKind::Benchmark => {
                let p = benchmark_candidates(ds.root(), e).into_iter().find(|p| p.is_file()).unwrap();
                crate::image_io::load_png16(&p)? / 256.0
            }
        };
        maps.push(Some(map));
    }
    bar.finish();
    Ok((GroundTruth { maps, fingerprint: fingerprint(entries) }, skipped))
}

/// Ground truth made elsewhere: `dir/000000.npy`, `000001.npy`, … one `H×W` depth map in metres
/// per split entry, in split order (0 = no depth), such as monodepth2's `gt_depths.npz` unpacked by
/// `scripts/import_monodepth2_gt.py`. The folder must hold exactly one map per entry.
pub fn import_npy_dir(dir: &Path, entries: &[SplitEntry]) -> Result<GroundTruth> {
    let count = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read ground-truth folder {}", dir.display()))?
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "npy"))
        .count();
    if count != entries.len() {
        bail!(
            "ground-truth folder {} holds {count} .npy maps but the split has {} frames (000000.npy … in split order)",
            dir.display(),
            entries.len()
        );
    }
    let maps = (0..entries.len())
        .map(|i| {
            let path = dir.join(format!("{i:06}.npy"));
            crate::image_io::require_file(&path, &format!("ground truth of {}", entries[i].name()))?;
            let t =
                crate::image_io::read_npy(&path).with_context(|| format!("cannot read {} as .npy", path.display()))?;
            if t.dim() != 2 || !t.is_floating_point() {
                bail!("{} is {:?} {:?}; expected an H×W float depth map", path.display(), t.kind(), t.size());
            }
            Ok(Some(t.to_kind(Kind::Float)))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(GroundTruth { maps, fingerprint: fingerprint(entries) })
}

impl GroundTruth {
    /// Writes the cache atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let empty = Tensor::zeros([0, 0], (Kind::Float, tch::Device::Cpu));
        let mut named: Vec<(String, Tensor)> = self
            .maps
            .iter()
            .enumerate()
            .map(|(i, m)| {
                (format!("{i:06}"), m.as_ref().map(|t| t.shallow_clone()).unwrap_or_else(|| empty.shallow_clone()))
            })
            .collect();
        let fp = Tensor::from_slice(&[self.fingerprint as i64]);
        named.push(("fingerprint".into(), fp));
        let refs: Vec<(&str, &Tensor)> = named.iter().map(|(n, t)| (n.as_str(), t)).collect();
        crate::image_io::write_atomic(path, |tmp| Ok(Tensor::write_safetensors(&refs, tmp)?))
    }

    /// Reads a cache and checks that it was made for exactly `entries`.
    pub fn load(path: &Path, entries: &[SplitEntry]) -> Result<Self> {
        let named = Tensor::read_safetensors(path)
            .with_context(|| format!("cannot read ground-truth cache {}", path.display()))?;
        let mut fp = None;
        let mut maps: Vec<Option<Tensor>> = (0..entries.len()).map(|_| None).collect();
        let mut seen = 0;
        for (name, t) in named {
            if name == "fingerprint" {
                fp = Some(t.int64_value(&[0]) as u64);
                continue;
            }
            let i: usize = name
                .parse()
                .with_context(|| format!("ground-truth cache {}: unexpected entry {name:?}", path.display()))?;
            if i >= entries.len() {
                bail!(
                    "ground-truth cache {} has {} or more maps but the split has {} frames; re-run `hnet export-gt`",
                    path.display(),
                    i + 1,
                    entries.len()
                );
            }
            seen += 1;
            if t.numel() > 0 {
                maps[i] = Some(t.to_kind(Kind::Float));
            }
        }
        let want = fingerprint(entries);
        if fp != Some(want) || seen != entries.len() {
            bail!(
                "ground-truth cache {} was made for a different split ({} maps, split has {}); re-run `hnet export-gt` or delete it",
                path.display(),
                seen,
                entries.len()
            );
        }
        Ok(GroundTruth { maps, fingerprint: want })
    }
}

/// Default cache location: `<root>/gt_depths_<label>.safetensors`, label = split name or file stem.
pub fn default_cache_path(root: &Path, split: &str) -> PathBuf {
    let label = if super::split::builtin_split(split).is_some() {
        split.to_string()
    } else {
        Path::new(split).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "custom".into())
    };
    root.join(format!("gt_depths_{label}.safetensors"))
}
