//! Does the matching find the match, and does the disparity use it? For
//! pairs with ground-truth depth, each MEA block's plan (l→r, per row) is compared with the true
//! match: the fraction of pixels whose plan peaks within one feature pixel of it, how well the
//! plan meets its row and column sums (Sinkhorn's marginals, Eq. 5), and how often the network's
//! final disparity, sampled on the block's grid, is within one feature pixel of the truth and of
//! the plan's peak.
use crate::config::Scope;
use crate::data::StereoDataset;
use crate::image_io::to_vec_f32;
use crate::inference::LoadedModel;
use crate::model::depth::disp_to_pixels;
use anyhow::{bail, Result};
use serde::Serialize;
use tch::Kind;

/// One attention block's findings, accumulated over pairs.
#[derive(Debug, Default, Clone, Serialize)]
pub struct BlockMatching {
    pub place: String,
    /// Valid pixels scored (ground truth known, true match inside the image).
    pub pixels: usize,
    /// Fraction whose plan row peaks within 1 feature pixel of the true match.
    pub peak_within_1px: f64,
    /// Fraction where the network's disparity is within 1 feature pixel of the truth.
    pub output_within_1px: f64,
    /// Fraction where the network's disparity is within 1 feature pixel of the plan's peak.
    pub output_agrees_with_peak: f64,
    /// Fraction where the network's disparity is within 1 image pixel of the truth (a feature
    /// pixel at 1/8 spans 8 image pixels, too coarse to tell a ground prior from a match).
    pub output_within_1_image_px: f64,
    /// Largest relative deviation of a row's / column's sum from the mean row / column sum.
    pub row_sum_error: f64,
    pub col_sum_error: f64,
}

/// Scores `model` on every pair of `data` that has `depth_left` (MEA blocks only).
pub fn diagnose(model: &LoadedModel, data: &dyn StereoDataset) -> Result<Vec<BlockMatching>> {
    let mut blocks: Vec<BlockMatching> = Vec::new();
    let mut counts: Vec<[usize; 4]> = Vec::new();
    for i in 0..data.len() {
        let pair = data.get(i)?;
        let Some(gt) = &pair.depth_left else { continue };
        let (h, w) = gt.size2()?;
        if (h, w) != (model.meta.height, model.meta.width) {
            bail!(
                "pair {} is {w}x{h}; diagnose needs pairs at the model's size {}x{}",
                pair.name,
                model.meta.width,
                model.meta.height
            );
        }
        let records = model.attention_for_pair(&pair.left, &pair.right)?;
        let (disp, _) = model.predict_pair(&pair.left, &pair.right)?;
        let pred_px = to_vec_f32(&disp_to_pixels(&disp, w))?;
        let depth = to_vec_f32(gt)?;
        for (b, rec) in records.iter().filter(|r| r.scope == Scope::Mea).enumerate() {
            if blocks.len() <= b {
                blocks.push(BlockMatching { place: rec.place.clone(), ..Default::default() });
                counts.push([0; 4]);
            }
            let (fh, fw) = (rec.height, rec.width);
            let m = rec.matching.to_kind(Kind::Float).to_device(tch::Device::Cpu); // [fh, fw, fw]
            let peaks = Vec::<i64>::try_from(&m.argmax(2, false).view([-1]))?;
            let rel_spread = |sums: tch::Tensor| {
                let mean = sums.mean(Kind::Float);
                ((&sums - &mean).abs() / mean.clamp_min(1e-30)).max().double_value(&[])
            };
            let block = &mut blocks[b];
            block.row_sum_error = block.row_sum_error.max(rel_spread(m.sum_dim_intlist(2i64, false, Kind::Float)));
            block.col_sum_error = block.col_sum_error.max(rel_spread(m.sum_dim_intlist(1i64, false, Kind::Float)));
            let scale = fw as f64 / w as f64;
            for y in 0..fh {
                let gy = (((y as f64 + 0.5) * h as f64 / fh as f64) as i64).min(h - 1);
                for x in 0..fw {
                    let gx = (((x as f64 + 0.5) / scale) as i64).min(w - 1);
                    let z = depth[(gy * w + gx) as usize] as f64;
                    if !(z > 0.0 && z.is_finite()) {
                        continue;
                    }
                    let true_d = pair.fx * pair.baseline / z * scale; // feature pixels
                    if (x as f64) - true_d < 0.0 {
                        continue; // the match lies outside the right image
                    }
                    let peak_d = (x - peaks[(y * fw + x) as usize]) as f64;
                    let out_d = pred_px[(gy * w + gx) as usize] as f64 * scale;
                    let c = &mut counts[b];
                    c[0] += ((peak_d - true_d).abs() <= 1.0) as usize;
                    c[1] += ((out_d - true_d).abs() <= 1.0) as usize;
                    c[2] += ((out_d - peak_d).abs() <= 1.0) as usize;
                    c[3] += ((out_d - true_d).abs() <= scale) as usize;
                    block.pixels += 1;
                }
            }
        }
    }
    for (block, c) in blocks.iter_mut().zip(&counts) {
        let n = block.pixels.max(1) as f64;
        block.peak_within_1px = c[0] as f64 / n;
        block.output_within_1px = c[1] as f64 / n;
        block.output_agrees_with_peak = c[2] as f64 / n;
        block.output_within_1_image_px = c[3] as f64 / n;
    }
    Ok(blocks)
}

/// The table `hnet diagnose` prints.
pub fn table(blocks: &[BlockMatching]) -> String {
    let mut s = format!(
        "{:<28} {:>8} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9}\n",
        "block (MEA, l→r)", "pixels", "peak ±1", "output ±1", "out≈peak", "out ±1 px", "row err", "col err"
    );
    for b in blocks {
        s += &format!(
            "{:<28} {:>8} {:>9.1}% {:>9.1}% {:>9.1}% {:>9.1}% {:>9.4} {:>9.4}\n",
            b.place,
            b.pixels,
            100.0 * b.peak_within_1px,
            100.0 * b.output_within_1px,
            100.0 * b.output_agrees_with_peak,
            100.0 * b.output_within_1_image_px,
            b.row_sum_error,
            b.col_sum_error
        );
    }
    s
}
