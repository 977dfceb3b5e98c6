//! Does a network use the second view? Three probes on each pair, at the model's input size:
//! - right = left: the true disparity becomes 0 everywhere, so a stereo network's median
//!   disparity falls towards 0 while a monocular prior's stays where it was;
//! - right shifted by k px (its content moved k px to the left): every true disparity grows by
//!   k, so a stereo network's disparity grows by about k and a monocular prior's not at all;
//! - right shifted back by k px (moved k px to the right): every true disparity falls by k, which a
//!   network can follow only by matching, never by a prior that reads a floor from the image row.
use crate::data::augmentation::shift_left;
use crate::data::StereoDataset;
use crate::inference::LoadedModel;
use crate::model::depth::disp_to_pixels;
use anyhow::{bail, Result};
use serde::Serialize;
use tch::{Kind, Tensor};

/// The probes' results, averaged over pairs (disparities in pixels of the model's input).
#[derive(Debug, Clone, Serialize)]
pub struct CrossView {
    pub pairs: usize,
    /// Median disparity of the left view on the real pair.
    pub median_px: f64,
    /// The same with the right image replaced by the left one (a stereo network reads about 0).
    pub same_view_median_px: f64,
    /// (median − same-view median) / median: 1 for stereo, 0 for a monocular prior.
    pub same_view_drop: f64,
    /// How far the right image was shifted.
    pub shift_px: i64,
    /// Mean change of the disparity under that shift, away from the image sides (stereo: ≈ shift).
    pub shift_response_px: f64,
    /// Mean change under the shift back, on pixels the network reads at 2 × shift or more on the
    /// real pair, so their disparity stays positive (stereo: ≈ −shift); averaged over the pairs
    /// that have such pixels, and `None` when no pair has one.
    pub shift_back_response_px: Option<f64>,
    /// How many pairs had a pixel read at 2 × shift or more.
    pub shift_back_pairs: usize,
}

/// Runs the probes on every pair of `data` (at the model's input size).
pub fn cross_view(model: &LoadedModel, data: &dyn StereoDataset, shift: i64) -> Result<CrossView> {
    if data.is_empty() {
        bail!("cross-view probe: no pairs");
    }
    let w = model.meta.width;
    if !(1..w / 4).contains(&shift) {
        bail!("the cross-view shift must be in 1..{} px for a {w} px wide model, got {shift}", w / 4);
    }
    let left_px = |l: &Tensor, r: &Tensor| -> Result<Tensor> {
        Ok(disp_to_pixels(&model.predict_pair_at_input_size(l, r)?.0, w))
    };
    let median = |t: &Tensor| t.median().double_value(&[]);
    let (mut med, mut same, mut drop, mut response, mut back) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut back_pairs = 0;
    for i in 0..data.len() {
        let pair = data.get(i)?;
        let prep = |t: &Tensor| crate::image_io::resize_bilinear(t, model.meta.height, w);
        let (l, r) = (prep(&pair.left), prep(&pair.right));
        let d = left_px(&l, &r)?;
        let (m, m_same) = (median(&d), median(&left_px(&l, &l)?));
        med += m;
        same += m_same;
        drop += (m - m_same) / m.max(1e-6);
        // Left columns past the first quarter, whose shifted match stays inside the right image.
        let moved = left_px(&l, &shift_left(&r, shift))? - &d;
        response += moved.narrow(1, w / 4, w - w / 4).mean(Kind::Float).double_value(&[]);
        let moved_back = left_px(&l, &shift_left(&r, -shift))? - &d;
        let far_enough = d.ge(2.0 * shift as f64).to_kind(Kind::Float);
        let count = far_enough.sum(Kind::Float).double_value(&[]);
        if count > 0.0 {
            back += (moved_back * &far_enough).sum(Kind::Float).double_value(&[]) / count;
            back_pairs += 1;
        }
    }
    let n = data.len() as f64;
    Ok(CrossView {
        pairs: data.len(),
        median_px: med / n,
        same_view_median_px: same / n,
        same_view_drop: drop / n,
        shift_px: shift,
        shift_response_px: response / n,
        shift_back_response_px: (back_pairs > 0).then(|| back / back_pairs as f64),
        shift_back_pairs: back_pairs,
    })
}

impl CrossView {
    /// The lines `hnet diagnose` prints.
    pub fn report(&self) -> String {
        let k = self.shift_px;
        let back = match self.shift_back_response_px {
            Some(v) if self.shift_back_pairs == self.pairs => format!("{v:+.2} px (stereo ≈ {:+})", -k),
            Some(v) => format!("{v:+.2} px on {} of the pairs (stereo ≈ {:+})", self.shift_back_pairs, -k),
            None => format!("not measured, no pixel is read at {} px or more", 2 * k),
        };
        format!(
            "cross-view ({} pairs): median disparity {:.2} px; right = left: {:.2} px (drop {:.0} %, stereo ≈ 100 %, monocular 0 %); right shifted {k} px: disparity {:+.2} px (stereo ≈ {k:+}, monocular 0); shifted back {k} px: {back}\n",
            self.pairs, self.median_px, self.same_view_median_px, 100.0 * self.same_view_drop, self.shift_response_px,
        )
    }
}
