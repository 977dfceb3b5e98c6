//! The 7 standard depth metrics of Eigen et al. (2014) as computed by the KITTI/monodepth2
//! protocol: per image over valid pixels, then averaged over images.
use serde::{Deserialize, Serialize};

/// abs_rel, sq_rel, rmse, rmse_log (lower is better) and δ<1.25, δ<1.25², δ<1.25³ (higher is better).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DepthMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    pub rmse: f64,
    pub rmse_log: f64,
    pub a1: f64,
    pub a2: f64,
    pub a3: f64,
}

impl DepthMetrics {
    /// Column names in the paper's Table 1 order.
    pub const NAMES: [&'static str; 7] = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"];

    /// Metrics over matched valid pixels (`gt[i]` and `pred[i]` > 0). Returns None if empty.
    pub fn compute(gt: &[f32], pred: &[f32]) -> Option<Self> {
        assert_eq!(gt.len(), pred.len(), "gt and pred must have the same length");
        if gt.is_empty() {
            return None;
        }
        let n = gt.len() as f64;
        let mut m = DepthMetrics::default();
        let (mut se, mut sle) = (0.0, 0.0);
        for (&g, &p) in gt.iter().zip(pred) {
            let (g, p) = (g as f64, p as f64);
            let thresh = (g / p).max(p / g);
            m.a1 += (thresh < 1.25) as u8 as f64;
            m.a2 += (thresh < 1.25 * 1.25) as u8 as f64;
            m.a3 += (thresh < 1.25 * 1.25 * 1.25) as u8 as f64;
            let d = g - p;
            se += d * d;
            let dl = g.ln() - p.ln();
            sle += dl * dl;
            m.abs_rel += d.abs() / g;
            m.sq_rel += d * d / g;
        }
        m.a1 /= n;
        m.a2 /= n;
        m.a3 /= n;
        m.abs_rel /= n;
        m.sq_rel /= n;
        m.rmse = (se / n).sqrt();
        m.rmse_log = (sle / n).sqrt();
        Some(m)
    }

    pub fn values(&self) -> [f64; 7] {
        [self.abs_rel, self.sq_rel, self.rmse, self.rmse_log, self.a1, self.a2, self.a3]
    }

    /// Mean of per-image metrics (the protocol averages images, not pixels).
    pub fn mean(items: &[DepthMetrics]) -> Option<DepthMetrics> {
        if items.is_empty() {
            return None;
        }
        let n = items.len() as f64;
        let mut s = [0.0; 7];
        for m in items {
            for (acc, v) in s.iter_mut().zip(m.values()) {
                *acc += v;
            }
        }
        Some(DepthMetrics {
            abs_rel: s[0] / n,
            sq_rel: s[1] / n,
            rmse: s[2] / n,
            rmse_log: s[3] / n,
            a1: s[4] / n,
            a2: s[5] / n,
            a3: s[6] / n,
        })
    }

    /// A two-line table: header and values, in the paper's column order.
    pub fn table(&self) -> String {
        let head: Vec<String> = Self::NAMES.iter().map(|n| format!("{n:>9}")).collect();
        let vals: Vec<String> = self.values().iter().map(|v| format!("{v:>9.4}")).collect();
        format!("{}\n{}", head.join(" "), vals.join(" "))
    }
}

/// Keeps pixels with `min < gt < max`, clamps predictions to [min, max] (the KITTI protocol's
/// 1e-3 / 80 m), and returns the matched (gt, pred) lists.
pub fn valid_pairs(gt: &[f32], pred: &[f32], min: f32, max: f32) -> (Vec<f32>, Vec<f32>) {
    let mut g = Vec::new();
    let mut p = Vec::new();
    for (&a, &b) in gt.iter().zip(pred) {
        if a > min && a < max && a.is_finite() {
            g.push(a);
            p.push(if b.is_finite() { b.clamp(min, max) } else { max });
        }
    }
    (g, p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_prediction() {
        let gt = [1.0f32, 5.0, 20.0, 70.0];
        let m = DepthMetrics::compute(&gt, &gt).unwrap();
        assert_eq!(m.abs_rel, 0.0);
        assert_eq!(m.rmse, 0.0);
        assert_eq!((m.a1, m.a2, m.a3), (1.0, 1.0, 1.0));
    }

    #[test]
    fn scaled_prediction_matches_closed_form() {
        let gt = [2.0f32, 4.0, 8.0];
        let pred: Vec<f32> = gt.iter().map(|g| g * 1.1).collect();
        let m = DepthMetrics::compute(&gt, &pred).unwrap();
        assert!((m.abs_rel - 0.1).abs() < 1e-6);
        // sq_rel = mean(0.01 g), rmse = 0.1 sqrt(mean g²), rmse_log = ln 1.1
        assert!((m.sq_rel - 0.01 * 14.0 / 3.0).abs() < 1e-6);
        assert!((m.rmse - 0.1 * ((4.0 + 16.0 + 64.0) / 3.0f64).sqrt()).abs() < 1e-5);
        assert!((m.rmse_log - 1.1f64.ln()).abs() < 1e-6);
        assert_eq!(m.a1, 1.0);
        let far: Vec<f32> = gt.iter().map(|g| g * 1.3).collect();
        let m = DepthMetrics::compute(&gt, &far).unwrap();
        assert_eq!((m.a1, m.a2), (0.0, 1.0));
    }

    #[test]
    fn valid_pairs_masks_and_clamps() {
        let (g, p) = valid_pairs(&[0.0, 10.0, 90.0, 5.0], &[3.0, 200.0, 1.0, 0.0], 1e-3, 80.0);
        assert_eq!(g, vec![10.0, 5.0]);
        assert_eq!(p, vec![80.0, 1e-3]);
    }
}
