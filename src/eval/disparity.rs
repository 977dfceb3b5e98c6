//! Disparity evaluation against ground truth (the KITTI 2015 / Middlebury protocol): end-point
//! error, bad-N and KITTI's D1 over valid ground-truth pixels at the ground truth's resolution,
//! per image then averaged over images, plus the 7 depth metrics when the rig is calibrated.
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::Tensor;

use super::disparity_gt::{load_gt_disparity, GT_EXTENSIONS};
use super::metrics::DepthMetrics;
use super::DisparityPredictor;
use crate::data::pairs::{problem_list, PairsDataset, RigCalib};
use crate::data::StereoDataset;
use crate::image_io::to_vec_f32;
use crate::model::depth::disp_to_pixels;

/// The smallest `disparity + doffs` (px) a predicted depth is computed from, so a predicted
/// disparity of zero gives a large finite depth instead of infinity.
const MIN_DISP_PLUS_DOFFS: f64 = 1e-3;

/// Disparity metrics of one image, or their mean over images. bad-N and D1 are percentages.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DisparityMetrics {
    /// Mean |pred − gt| in pixels.
    pub epe: f64,
    /// % of valid pixels with error > 1 px.
    pub bad1: f64,
    /// % with error > 2 px.
    pub bad2: f64,
    /// % with error > 3 px.
    pub bad3: f64,
    /// KITTI 2015's outliers: % with error > 3 px and > 5 % of the true disparity.
    pub d1: f64,
    /// Valid ground-truth pixels counted.
    pub n_valid: usize,
    /// Depth metrics with depth = fx·baseline/(disparity + doffs), when fx and baseline are known.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub depth: Option<DepthMetrics>,
}

/// Metrics over the pixels whose ground truth is valid (finite and > 0); a non-finite prediction
/// counts as disparity 0. Both slices are pixel disparities at the ground truth's resolution.
/// Returns None when no pixel is valid.
pub fn disparity_metrics(gt_px: &[f32], pred_px: &[f32], calib: Option<&RigCalib>) -> Option<DisparityMetrics> {
    assert_eq!(gt_px.len(), pred_px.len(), "ground truth and prediction must have the same size");
    let focal_baseline = calib.and_then(RigCalib::focal_baseline);
    let doffs = calib.map(|c| c.doffs).unwrap_or(0.0);
    let (mut sum, mut bad) = (0.0f64, [0usize; 4]);
    let (mut depth_gt, mut depth_pred) = (Vec::new(), Vec::new());
    let mut n = 0usize;
    for (&g, &p) in gt_px.iter().zip(pred_px) {
        if !(g.is_finite() && g > 0.0) {
            continue;
        }
        let (g, p) = (g as f64, if p.is_finite() { p as f64 } else { 0.0 });
        let err = (p - g).abs();
        n += 1;
        sum += err;
        bad[0] += (err > 1.0) as usize;
        bad[1] += (err > 2.0) as usize;
        bad[2] += (err > 3.0) as usize;
        bad[3] += (err > 3.0 && err > 0.05 * g) as usize;
        if let Some(fb) = focal_baseline {
            if g + doffs > 0.0 {
                depth_gt.push((fb / (g + doffs)) as f32);
                depth_pred.push((fb / (p + doffs).max(MIN_DISP_PLUS_DOFFS)) as f32);
            }
        }
    }
    if n == 0 {
        return None;
    }
    let pct = |k: usize| 100.0 * k as f64 / n as f64;
    Some(DisparityMetrics {
        epe: sum / n as f64,
        bad1: pct(bad[0]),
        bad2: pct(bad[1]),
        bad3: pct(bad[2]),
        d1: pct(bad[3]),
        n_valid: n,
        depth: DepthMetrics::compute(&depth_gt, &depth_pred),
    })
}

/// One evaluated pair.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageResult {
    pub name: String,
    pub gt_path: PathBuf,
    pub metrics: DisparityMetrics,
}

/// Means over images; serialises to `{epe, bad1, bad2, bad3, d1, n, depth?}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairsReport {
    pub epe: f64,
    pub bad1: f64,
    pub bad2: f64,
    pub bad3: f64,
    pub d1: f64,
    /// Images averaged.
    pub n: usize,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub depth: Option<DepthMetrics>,
    /// Per-image results, in dataset order (not serialised).
    #[serde(skip)]
    pub per_image: Vec<ImageResult>,
}

impl PairsReport {
    /// Averages per-image metrics (depth only if every image has it). None for no images.
    pub fn from_images(per_image: Vec<ImageResult>) -> Option<PairsReport> {
        if per_image.is_empty() {
            return None;
        }
        let k = per_image.len() as f64;
        let mean = |f: fn(&DisparityMetrics) -> f64| per_image.iter().map(|r| f(&r.metrics)).sum::<f64>() / k;
        let depths: Option<Vec<DepthMetrics>> = per_image.iter().map(|r| r.metrics.depth).collect();
        Some(PairsReport {
            epe: mean(|m| m.epe),
            bad1: mean(|m| m.bad1),
            bad2: mean(|m| m.bad2),
            bad3: mean(|m| m.bad3),
            d1: mean(|m| m.d1),
            n: per_image.len(),
            depth: depths.and_then(|d| DepthMetrics::mean(&d)),
            per_image,
        })
    }

    /// Header and values (bad-N and D1 in %), then the depth table when present.
    pub fn table(&self) -> String {
        let names = ["epe", "bad1", "bad2", "bad3", "d1", "n"];
        let head: Vec<String> = names.iter().map(|n| format!("{n:>9}")).collect();
        let vals = [self.epe, self.bad1, self.bad2, self.bad3, self.d1];
        let mut row: Vec<String> = vals.iter().map(|v| format!("{v:>9.4}")).collect();
        row.push(format!("{:>9}", self.n));
        let mut text = format!("{}\n{}", head.join(" "), row.join(" "));
        if let Some(d) = &self.depth {
            text.push('\n');
            text.push_str(&d.table());
        }
        text
    }
}

/// `gt_dir/STEM.EXT` for the one supported extension present; errors when several are.
pub fn find_gt_file(gt_dir: &Path, stem: &str) -> Result<Option<PathBuf>> {
    let found: Vec<PathBuf> =
        GT_EXTENSIONS.iter().map(|e| gt_dir.join(format!("{stem}.{e}"))).filter(|p| p.is_file()).collect();
    match found.len() {
        0 => Ok(None),
        1 => Ok(found.into_iter().next()),
        _ => bail!(
            "several ground-truth files for {stem}: {}",
            found.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        ),
    }
}

/// Runs `predictor` on every pair and scores its left disparity against `gt_dir/<left stem>.*`:
/// the network disparity is resized (bilinear) to the ground truth's size and converted to its
/// pixels with [`disp_to_pixels`]. Missing ground truth is reported for all pairs before any
/// prediction runs.
pub fn evaluate_pairs(
    data: &PairsDataset,
    gt_dir: &Path,
    predictor: &mut dyn DisparityPredictor,
) -> Result<PairsReport> {
    if !gt_dir.is_dir() {
        bail!("ground-truth folder {} does not exist or is not a folder", gt_dir.display());
    }
    let mut problems = Vec::new();
    let mut gt_paths = Vec::new();
    for files in data.files() {
        match find_gt_file(gt_dir, &files.stem()) {
            Ok(Some(p)) => gt_paths.push(p),
            Ok(None) => problems.push(format!(
                "{} has no ground truth {}/{}.{{{}}}",
                files.left.display(),
                gt_dir.display(),
                files.stem(),
                GT_EXTENSIONS.join(",")
            )),
            Err(e) => problems.push(format!("{e:#}")),
        }
    }
    if !problems.is_empty() {
        bail!(
            "{} pair(s) without usable ground truth in {}:\n{}",
            problems.len(),
            gt_dir.display(),
            problem_list(&problems)
        );
    }
    let mut per_image = Vec::new();
    for (index, gt_path) in gt_paths.into_iter().enumerate() {
        let pair = data.get(index)?;
        let gt = load_gt_disparity(&gt_path)?;
        let (_, h, w) = pair.left.size3()?;
        let (gh, gw) = gt.size2()?;
        if (gh, gw) != (h, w) {
            bail!(
                "ground truth {} is {gw}x{gh} but its left image {} is {w}x{h}",
                gt_path.display(),
                data.files()[index].left.display()
            );
        }
        let disp = predictor
            .predict_left(&pair.left, &pair.right)
            .with_context(|| format!("prediction failed for pair {}", pair.name))?;
        let scored = score_network_disparity(&disp, &gt, Some(data.calib()))
            .with_context(|| format!("prediction for pair {}", pair.name))?;
        match scored {
            Some(metrics) => per_image.push(ImageResult { name: pair.name, gt_path, metrics }),
            None => tracing::warn!("ground truth {} has no valid pixel; pair left out", gt_path.display()),
        }
    }
    PairsReport::from_images(per_image)
        .with_context(|| format!("no ground truth in {} has a valid pixel", gt_dir.display()))
}

/// Scores a network disparity (d = 1/D_net, any size) against a ground-truth disparity `[H, W]` in
/// pixels (NaN = invalid): resized to the GT size, converted with [`disp_to_pixels`], then
/// [`disparity_metrics`]. None when the GT has no valid pixel.
pub fn score_network_disparity(
    disp: &Tensor,
    gt: &Tensor,
    calib: Option<&RigCalib>,
) -> Result<Option<DisparityMetrics>> {
    let (gh, gw) = gt.size2().context("ground-truth disparity must be [H, W]")?;
    let disp = resize_bilinear(disp, gh, gw)?;
    Ok(disparity_metrics(&to_vec_f32(gt)?, &to_vec_f32(&disp_to_pixels(&disp, gw))?, calib))
}

/// `[H, W]` (or `[1, H, W]`) map → `[h, w]`, bilinear with half-pixel centres.
fn resize_bilinear(map: &Tensor, h: i64, w: i64) -> Result<Tensor> {
    let map = match map.size().as_slice() {
        [_, _] => map.shallow_clone(),
        [1, a, b] => map.reshape([*a, *b]),
        other => bail!("disparity must be [H, W], got {other:?}"),
    };
    Ok(crate::image_io::resize_bilinear(&map, h, w))
}

#[cfg(test)]
#[path = "disparity_tests.rs"]
mod tests;
