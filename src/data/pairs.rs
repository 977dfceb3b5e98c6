//! A folder of rectified stereo pairs from the user's own camera (`--data pairs:DIR`):
//! `DIR/left/NAME` and `DIR/right/NAME` with the same file names (PNG or JPEG, any size,
//! greyscale replicated to RGB), an optional `DIR/calib.json` (see [`RigCalib::load`]) and an
//! optional `DIR/depth_left/STEM.png` (16-bit, metres × 256, 0 = unknown, the KITTI encoding).
//!
//! Other layouts are named by two patterns relative to DIR with one `*` in the file name, e.g.
//! `left/*_L.png` and `right/*_R.png`: the text the `*` matches in a left name is put into the
//! right pattern to find its partner. Without `calib.json` the network's KITTI convention
//! (src/model/depth.rs) is used: fx = 0.58 · width and baseline = 0.54 m.
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tch::Tensor;

pub use super::calib::RigCalib;
use super::{StereoDataset, StereoPair};
use crate::image_io;
use crate::rng::Rng;

/// How many problems an error message lists before it gives only a count.
const MAX_LISTED_PROBLEMS: usize = 10;
/// File extensions taken as images (case-insensitive).
/// Image file extensions read as stereo images (case-insensitive).
pub const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// True for a path whose extension is one of [`IMAGE_EXTENSIONS`].
pub fn is_image(p: &Path) -> bool {
    p.extension().is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_string_lossy().to_ascii_lowercase().as_str()))
}

/// How to scan a folder of pairs.
#[derive(Clone, Debug, Default)]
pub struct PairsOptions {
    /// Skip pairs without a partner, with different sizes or unreadable headers (and count them)
    /// instead of failing with the list of them.
    pub skip_bad: bool,
    /// Left pattern relative to DIR, one `*` in the file name (default `left/*`).
    pub left_glob: Option<String>,
    /// Right pattern relative to DIR, one `*` in the file name (default `right/*`).
    pub right_glob: Option<String>,
}

/// The files of one pair and the size read from the left image's header.
#[derive(Clone, Debug, PartialEq)]
pub struct PairFiles {
    pub left: PathBuf,
    pub right: PathBuf,
    /// `DIR/depth_left/<left stem>.png` when that file exists.
    pub depth_left: Option<PathBuf>,
    pub width: u32,
    pub height: u32,
}

impl PairFiles {
    /// The left image's file stem: the pair's name, and the stem its ground truth is found by.
    pub fn stem(&self) -> String {
        self.left.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    }
}

/// A `sub/dir/PREFIX*SUFFIX` pattern relative to the dataset folder.
#[derive(Clone, Debug)]
struct NamePattern {
    dir: PathBuf,
    prefix: String,
    suffix: String,
}

impl NamePattern {
    fn parse(pattern: &str) -> Result<NamePattern> {
        let path = Path::new(pattern);
        let file = path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        if file.matches('*').count() != 1 || dir.to_string_lossy().contains('*') || pattern.contains(['?', '[']) {
            bail!("file pattern \"{pattern}\" must have exactly one `*`, in the file name (e.g. left/*_L.png)");
        }
        let (prefix, suffix) = file.split_once('*').unwrap();
        Ok(NamePattern { dir, prefix: prefix.to_owned(), suffix: suffix.to_owned() })
    }

    /// The text `*` matches in `file_name`, if it matches.
    fn key<'a>(&self, file_name: &'a str) -> Option<&'a str> {
        let rest = file_name.strip_prefix(self.prefix.as_str())?;
        let key = rest.strip_suffix(self.suffix.as_str())?;
        (!key.is_empty()).then_some(key)
    }

    fn path(&self, root: &Path, key: &str) -> PathBuf {
        root.join(&self.dir).join(format!("{}{key}{}", self.prefix, self.suffix))
    }

    /// key → path of every image file in the pattern's folder that matches.
    fn scan(&self, root: &Path) -> Result<BTreeMap<String, PathBuf>> {
        let dir = root.join(&self.dir);
        let entries = std::fs::read_dir(&dir).with_context(|| format!("cannot list image folder {}", dir.display()))?;
        let mut found = BTreeMap::new();
        for entry in entries {
            let entry = entry.with_context(|| format!("cannot list image folder {}", dir.display()))?;
            let path = entry.path();
            if !is_image(&path) || !path.is_file() {
                continue;
            }
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(key) = self.key(&name) {
                found.insert(key.to_owned(), path);
            }
        }
        Ok(found)
    }
}

/// Joins problem lines into one message: all of them, or the first ten and a count.
pub(crate) fn problem_list(problems: &[String]) -> String {
    let mut text: Vec<String> = problems.iter().take(MAX_LISTED_PROBLEMS).map(|p| format!("  - {p}")).collect();
    if problems.len() > MAX_LISTED_PROBLEMS {
        text.push(format!("  ... and {} more", problems.len() - MAX_LISTED_PROBLEMS));
    }
    text.join("\n")
}

/// A validated folder of stereo pairs, sorted by name.
#[derive(Clone, Debug)]
pub struct PairsDataset {
    root: PathBuf,
    pairs: Vec<PairFiles>,
    calib: RigCalib,
    has_calib_file: bool,
    skipped: usize,
}

impl PairsDataset {
    /// Scans `dir`, pairs left and right names, reads every image's header (not its pixels) to
    /// check that the two sizes agree, and loads `calib.json` if present. Problems fail with one
    /// error listing them, unless `opts.skip_bad` (then see [`PairsDataset::skipped`]).
    pub fn open(dir: &Path, opts: &PairsOptions) -> Result<PairsDataset> {
        if !dir.is_dir() {
            bail!("pairs folder {} does not exist or is not a folder", dir.display());
        }
        let (left_pat, right_pat) = match (&opts.left_glob, &opts.right_glob) {
            (None, None) => (NamePattern::parse("left/*")?, NamePattern::parse("right/*")?),
            (Some(l), Some(r)) => (NamePattern::parse(l)?, NamePattern::parse(r)?),
            _ => bail!("give both the left and the right file pattern, or neither (default left/* and right/*)"),
        };
        let lefts = left_pat.scan(dir)?;
        let rights = right_pat.scan(dir)?;
        let depth_dir = dir.join("depth_left");
        let mut problems = Vec::new();
        let mut pairs = Vec::new();
        for (key, left) in &lefts {
            let Some(right) = rights.get(key) else {
                problems.push(format!("{} has no partner {}", left.display(), right_pat.path(dir, key).display()));
                continue;
            };
            let header =
                |p: &Path| image::image_dimensions(p).map_err(|e| format!("cannot read image {}: {e}", p.display()));
            let (l, r) = match (header(left), header(right)) {
                (Ok(l), Ok(r)) => (l, r),
                (l, r) => {
                    problems.extend(l.err().into_iter().chain(r.err()));
                    continue;
                }
            };
            if l != r || l.0 == 0 || l.1 == 0 {
                problems.push(format!(
                    "{} is {}x{} but {} is {}x{}",
                    left.display(),
                    l.0,
                    l.1,
                    right.display(),
                    r.0,
                    r.1
                ));
                continue;
            }
            let mut files =
                PairFiles { left: left.clone(), right: right.clone(), depth_left: None, width: l.0, height: l.1 };
            let depth = depth_dir.join(format!("{}.png", files.stem()));
            files.depth_left = depth.is_file().then_some(depth);
            pairs.push(files);
        }
        for (key, right) in &rights {
            if !lefts.contains_key(key) {
                problems.push(format!("{} has no partner {}", right.display(), left_pat.path(dir, key).display()));
            }
        }
        if !problems.is_empty() {
            if !opts.skip_bad {
                bail!(
                    "{} bad pair(s) in {} (pass skip_bad to skip them):\n{}",
                    problems.len(),
                    dir.display(),
                    problem_list(&problems)
                );
            }
            tracing::warn!(
                "skipping {} bad pair(s) in {}:\n{}",
                problems.len(),
                dir.display(),
                problem_list(&problems)
            );
        }
        if pairs.is_empty() {
            bail!(
                "no stereo pairs in {} (expected {} and {}, PNG or JPEG)",
                dir.display(),
                left_pat.path(dir, "*").display(),
                right_pat.path(dir, "*").display()
            );
        }
        let calib_path = dir.join("calib.json");
        let has_calib_file = calib_path.is_file();
        let calib = if has_calib_file { RigCalib::load(&calib_path)? } else { RigCalib::default() };
        Ok(PairsDataset { root: dir.to_path_buf(), pairs, calib, has_calib_file, skipped: problems.len() })
    }

    /// How many problems `skip_bad` skipped (0 otherwise).
    pub fn skipped(&self) -> usize {
        self.skipped
    }

    pub fn calib(&self) -> &RigCalib {
        &self.calib
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn files(&self) -> &[PairFiles] {
        &self.pairs
    }

    /// A deterministic held-out split: `round(val_fraction · n)` pairs (at least one when the
    /// fraction is positive, and never all of them) chosen by a seeded shuffle go to validation.
    /// Both halves keep name order.
    pub fn split(&self, val_fraction: f64, seed: u64) -> Result<(PairsDataset, PairsDataset)> {
        if !(0.0..1.0).contains(&val_fraction) {
            bail!("validation fraction must be in [0, 1), got {val_fraction}");
        }
        let n = self.pairs.len();
        let mut n_val = (val_fraction * n as f64).round() as usize;
        if val_fraction > 0.0 {
            n_val = n_val.max(1);
        }
        n_val = n_val.min(n.saturating_sub(1));
        let mut order: Vec<usize> = (0..n).collect();
        let mut rng = Rng::new(seed);
        for i in (1..n).rev() {
            order.swap(i, rng.below(i + 1));
        }
        let mut val: Vec<usize> = order[..n_val].to_vec();
        let mut train: Vec<usize> = order[n_val..].to_vec();
        val.sort_unstable();
        train.sort_unstable();
        Ok((self.subset(&train), self.subset(&val)))
    }

    fn subset(&self, indices: &[usize]) -> PairsDataset {
        PairsDataset { pairs: indices.iter().map(|&i| self.pairs[i].clone()).collect(), ..self.clone() }
    }
}

impl StereoDataset for PairsDataset {
    fn len(&self) -> usize {
        self.pairs.len()
    }

    fn get(&self, index: usize) -> Result<StereoPair> {
        let files = self
            .pairs
            .get(index)
            .with_context(|| format!("pair index {index} out of range ({} pairs)", self.pairs.len()))?;
        let left = image_io::load_rgb(&files.left)?;
        let right = image_io::load_rgb(&files.right)?;
        let (h, w) = (files.height as i64, files.width as i64);
        for (t, p) in [(&left, &files.left), (&right, &files.right)] {
            if t.size() != [3, h, w] {
                bail!("image {} is {:?}, its header said {w}x{h}", p.display(), t.size());
            }
        }
        let depth_left = match &files.depth_left {
            Some(p) => {
                let d: Tensor = image_io::load_png16(p)? / 256.0;
                if d.size() != [h, w] {
                    bail!("depth {} is {:?} but its image {} is {w}x{h}", p.display(), d.size(), files.left.display());
                }
                Some(d)
            }
            None => None,
        };
        Ok(StereoPair {
            left,
            right,
            depth_left,
            depth_right: None,
            fx: self.calib.fx_or_default(w),
            baseline: self.calib.baseline_or_default(),
            name: files.stem(),
        })
    }

    fn describe(&self) -> String {
        let calib = if self.has_calib_file { "calib.json" } else { "no calib.json: fx = 0.58 width, baseline 0.54 m" };
        let skipped = if self.skipped > 0 { format!(", {} bad skipped", self.skipped) } else { String::new() };
        format!("folder of pairs {}, {} pairs{skipped} ({calib})", self.root.display(), self.pairs.len())
    }
}

#[cfg(test)]
#[path = "pairs_tests.rs"]
mod tests;
