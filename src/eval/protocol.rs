//! The depth evaluation protocol shared by KITTI and Cityscapes (Eigen et al. 2014; Garg et al.
//! 2016 crop; monodepth2's stereo scale): disparity resized (bilinear) to the GT size, turned
//! into metric depth, optionally median-scaled, GT masked and cropped, predictions clamped,
//! the 7 metrics per image, then averaged over images.
use super::metrics::{valid_pairs, DepthMetrics};
use crate::image_io::to_vec_f32;
use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::Path;
use tch::{Kind, Tensor};

/// 0.54 m KITTI baseline over the network's 0.1 virtual baseline: depth = 5.4 / d on KITTI.
pub const KITTI_STEREO_SCALE: f64 = 5.4;
/// The protocol's depth range: GT in (MIN, MAX) is valid, predictions clamped to [MIN, MAX].
pub const MIN_DEPTH: f32 = 1e-3;
pub const MAX_DEPTH: f32 = 80.0;
/// Garg et al.'s crop as fractions of the image: rows [top, bottom), cols [left, right).
pub const GARG_CROP: [f64; 4] = [0.40810811, 0.99189189, 0.03594771, 0.96405229];

/// Which pixels count and how predictions are post-processed.
#[derive(Clone, Debug, PartialEq)]
pub struct Protocol {
    /// Keep only Garg et al.'s crop (KITTI Eigen split).
    pub garg_crop: bool,
    /// Keep only the top fraction of rows (Cityscapes: 0.75 drops the car bonnet).
    pub keep_top_rows: Option<f64>,
    /// Scale each prediction by median(gt)/median(pred) over its valid pixels.
    pub median_scaling: bool,
}

impl Protocol {
    /// KITTI Eigen split: velodyne GT, Garg crop.
    pub fn eigen() -> Self {
        Protocol { garg_crop: true, keep_top_rows: None, median_scaling: false }
    }
    /// KITTI improved GT (Uhrig et al. 2017): annotated maps are evaluated without the Garg crop.
    pub fn eigen_benchmark() -> Self {
        Protocol { garg_crop: false, keep_top_rows: None, median_scaling: false }
    }
    /// Cityscapes: drop the bottom 25% of rows (car bonnet), the customary protocol.
    pub fn cityscapes() -> Self {
        Protocol { garg_crop: false, keep_top_rows: Some(0.75), median_scaling: false }
    }
}

/// How network disparity becomes metric depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DispToDepth {
    /// depth = scale / d (KITTI: [`KITTI_STEREO_SCALE`]).
    StereoScale(f64),
    /// The rig's own focal (px, at the GT width) and baseline, via `disp_to_metric_depth`.
    Rig { fx: f64, baseline: f64 },
}

/// One evaluated image.
#[derive(Clone, Debug, Serialize)]
pub struct FrameResult {
    pub index: usize,
    pub name: String,
    #[serde(flatten)]
    pub metrics: DepthMetrics,
    /// The median-scaling ratio, when median scaling is on.
    pub ratio: Option<f64>,
    /// Valid GT pixels used.
    pub pixels: usize,
}

/// Averages over images plus what was skipped.
#[derive(Debug)]
pub struct EvalReport {
    pub mean: DepthMetrics,
    pub frames: Vec<FrameResult>,
    /// Names of frames not evaluated (missing files under `--skip-missing`).
    pub skipped: Vec<String>,
    /// Mean and standard deviation of the median-scaling ratios.
    pub ratio_mean_std: Option<(f64, f64)>,
    /// With `keep`, every frame's predicted disparity as evaluated (its index, the map), for
    /// `eval --save-pred-disps`; empty otherwise.
    pub disparities: Vec<(usize, Tensor)>,
}

/// numpy-style median (mean of the two middle values for an even count).
pub fn median(v: &[f32]) -> f64 {
    let mut s: Vec<f32> = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let n = s.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        s[n / 2] as f64
    } else {
        (s[n / 2 - 1] as f64 + s[n / 2] as f64) / 2.0
    }
}

/// Row and column ranges the protocol keeps for an image of `h`×`w`.
pub fn eval_window(p: &Protocol, h: usize, w: usize) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
    let (mut rows, mut cols) = (0..h, 0..w);
    if p.garg_crop {
        let [t, b, l, r] = GARG_CROP;
        rows = (t * h as f64) as usize..(b * h as f64) as usize;
        cols = (l * w as f64) as usize..(r * w as f64) as usize;
    }
    if let Some(f) = p.keep_top_rows {
        rows = rows.start..rows.end.min((f * h as f64) as usize);
    }
    (rows, cols)
}

/// Evaluates one disparity map `[H', W']` (any size) against a GT depth map `[H, W]`.
/// Returns None when the GT has no valid pixel inside the window.
pub fn evaluate_frame(
    gt: &Tensor,
    disp: &Tensor,
    conv: DispToDepth,
    p: &Protocol,
) -> Result<Option<(DepthMetrics, Option<f64>, usize)>> {
    let (h, w) = gt.size2().context("ground truth must be [H, W]")?;
    let disp = match disp.dim() {
        2 => disp.shallow_clone(),
        3 if disp.size()[0] == 1 => disp.squeeze_dim(0),
        _ => bail!("predicted disparity must be [H, W], got {:?}", disp.size()),
    };
    let disp = crate::image_io::resize_bilinear(&disp, h, w);
    let depth = match conv {
        DispToDepth::StereoScale(s) => disp.reciprocal() * s,
        DispToDepth::Rig { fx, baseline } => crate::model::depth::disp_to_metric_depth(&disp, w, fx, baseline, 0.0),
    };
    let (gt_v, pred_v) = (to_vec_f32(gt)?, to_vec_f32(&depth)?);
    let (rows, cols) = eval_window(p, h as usize, w as usize);
    let (mut g, mut d) = (Vec::new(), Vec::new());
    for r in rows {
        for c in cols.clone() {
            let i = r * w as usize + c;
            if gt_v[i] > MIN_DEPTH && gt_v[i] < MAX_DEPTH {
                g.push(gt_v[i]);
                d.push(pred_v[i]);
            }
        }
    }
    if g.is_empty() {
        return Ok(None);
    }
    let mut ratio = None;
    if p.median_scaling {
        let r = median(&g) / median(&d);
        d.iter_mut().for_each(|x| *x = (*x as f64 * r) as f32);
        ratio = Some(r);
    }
    let (g, d) = valid_pairs(&g, &d, MIN_DEPTH, MAX_DEPTH);
    let n = g.len();
    Ok(DepthMetrics::compute(&g, &d).map(|m| (m, ratio, n)))
}

/// Evaluates every frame that has GT: `disp_for(i)` supplies frame i's disparity, `conv_for(i)`
/// its depth conversion. Frames with `gts[i] == None` are reported as skipped. `keep` keeps the
/// disparities in the report.
pub fn evaluate_frames(
    gts: &[Option<Tensor>],
    names: &[String],
    disp_for: &mut dyn FnMut(usize) -> Result<Tensor>,
    conv_for: &dyn Fn(usize) -> DispToDepth,
    p: &Protocol,
    keep: bool,
) -> Result<EvalReport> {
    let mut frames = Vec::new();
    let mut skipped = Vec::new();
    let mut disparities = Vec::new();
    for (i, gt) in gts.iter().enumerate() {
        let Some(gt) = gt else {
            skipped.push(names[i].clone());
            continue;
        };
        let disp = disp_for(i).with_context(|| format!("prediction for {}", names[i]))?;
        let result = evaluate_frame(gt, &disp, conv_for(i), p).with_context(|| format!("evaluating {}", names[i]))?;
        if keep {
            disparities.push((i, disp));
        }
        match result {
            Some((metrics, ratio, pixels)) => {
                frames.push(FrameResult { index: i, name: names[i].clone(), metrics, ratio, pixels })
            }
            None => tracing::warn!("{}: no valid ground-truth pixel in the evaluation window; left out", names[i]),
        }
    }
    let per: Vec<DepthMetrics> = frames.iter().map(|f| f.metrics).collect();
    let mean = DepthMetrics::mean(&per).context("no frame could be evaluated")?;
    let ratios: Vec<f64> = frames.iter().filter_map(|f| f.ratio).collect();
    let ratio_mean_std = (!ratios.is_empty()).then(|| {
        let m = ratios.iter().sum::<f64>() / ratios.len() as f64;
        let var = ratios.iter().map(|r| (r - m) * (r - m)).sum::<f64>() / ratios.len() as f64;
        (m, var.sqrt())
    });
    Ok(EvalReport { mean, frames, skipped, ratio_mean_std, disparities })
}

/// Reads an `N×H×W` float `.npy` of disparities and checks N.
pub fn load_pred_disps(path: &Path, expected: usize) -> Result<Tensor> {
    crate::image_io::require_file(path, "predicted disparities")?;
    let t = crate::image_io::read_npy(path)
        .with_context(|| format!("cannot read predicted disparities {} as .npy", path.display()))?;
    if t.dim() != 3 {
        bail!("predicted disparities {} have shape {:?}; expected N×H×W", path.display(), t.size());
    }
    if !matches!(t.kind(), Kind::Float | Kind::Double | Kind::Half) {
        bail!("predicted disparities {} are {:?}; expected float32", path.display(), t.kind());
    }
    let n = t.size()[0] as usize;
    if n != expected {
        bail!(
            "predicted disparities {} hold {n} maps but the split has {expected} frames (they must be in split order)",
            path.display()
        );
    }
    let t = t.to_kind(Kind::Float);
    let finite = t.isfinite().view([n as i64, -1]).all_dim(1, false);
    if let Some(i) = (0..n as i64).find(|&i| finite.int64_value(&[i]) == 0) {
        bail!("predicted disparities {}: map {i} holds NaN or infinite values", path.display());
    }
    Ok(t)
}
