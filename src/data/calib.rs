//! A stereo rig's calibration as read from a folder's `calib.json`: the focal length in pixels at
//! the stored image size, the baseline in metres and Middlebury's `doffs` (depth = fx·B/(d+doffs)).
use anyhow::{bail, Context, Result};
use std::path::Path;

/// Keys `calib.json` may hold besides `fx`, `baseline`, `doffs`; the synthetic world writes them
/// and they are accepted and ignored.
const IGNORED_KEYS: [&str; 5] = ["fy", "cx", "cy", "width", "height"];

/// The network's KITTI convention used when a rig has no calibration (src/model/depth.rs):
/// fx = 0.58 · width and a 0.54 m baseline.
pub const DEFAULT_BASELINE: f64 = crate::model::depth::KITTI_BASELINE;

/// Rig calibration. `None` means "not given"; [`RigCalib::fx_or_default`] and
/// [`RigCalib::baseline_or_default`] fill the KITTI convention in.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RigCalib {
    /// Horizontal focal length in pixels at the stored image size.
    pub fx: Option<f64>,
    /// Baseline in metres.
    pub baseline: Option<f64>,
    /// Difference of the principal points' x in pixels (Middlebury); 0 for rectified rigs that share cx.
    pub doffs: f64,
}

impl RigCalib {
    /// Reads `calib.json`: a JSON object with numeric `fx`, `baseline`, optional `doffs`; the keys
    /// `fy`, `cx`, `cy`, `width`, `height` are ignored and any other key is an error naming it.
    pub fn load(path: &Path) -> Result<RigCalib> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("cannot read calibration {}", path.display()))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("calibration {} is not valid JSON", path.display()))?;
        let Some(obj) = value.as_object() else {
            bail!("calibration {} must be a JSON object like {{\"fx\": 721.5, \"baseline\": 0.54}}", path.display());
        };
        let mut calib = RigCalib::default();
        for (key, v) in obj {
            let number = || -> Result<f64> {
                let x = v.as_f64().with_context(|| {
                    format!("key \"{key}\" in calibration {} must be a number, got {v}", path.display())
                })?;
                if !x.is_finite() {
                    bail!("key \"{key}\" in calibration {} must be finite", path.display());
                }
                Ok(x)
            };
            match key.as_str() {
                "fx" => calib.fx = Some(number()?),
                "baseline" => calib.baseline = Some(number()?),
                "doffs" => calib.doffs = number()?,
                k if IGNORED_KEYS.contains(&k) => {}
                other => {
                    bail!(
                        "unknown key \"{other}\" in calibration {} (allowed: fx, baseline, doffs; ignored: {})",
                        path.display(),
                        IGNORED_KEYS.join(", ")
                    )
                }
            }
        }
        if let Some(fx) = calib.fx {
            if fx <= 0.0 {
                bail!("key \"fx\" in calibration {} must be positive, got {fx}", path.display());
            }
        }
        if let Some(b) = calib.baseline {
            if b <= 0.0 {
                bail!("key \"baseline\" in calibration {} must be positive, got {b}", path.display());
            }
        }
        Ok(calib)
    }

    /// fx in pixels for an image `width` pixels wide: the calibrated value or 0.58 · width.
    pub fn fx_or_default(&self, width: i64) -> f64 {
        self.fx.unwrap_or(crate::model::depth::FOCAL_NORM * width as f64)
    }

    /// Baseline in metres: the calibrated value or 0.54 (KITTI).
    pub fn baseline_or_default(&self) -> f64 {
        self.baseline.unwrap_or(DEFAULT_BASELINE)
    }

    /// The metric depth `[…]` of network disparities `disp` for an image `width` pixels wide:
    /// fx·B/(d + doffs), with the defaults where fx or the baseline was not calibrated.
    pub fn metric_depth(&self, disp: &tch::Tensor, width: i64) -> tch::Tensor {
        crate::model::depth::disp_to_metric_depth(
            disp,
            width,
            self.fx_or_default(width),
            self.baseline_or_default(),
            self.doffs,
        )
    }

    /// `fx · baseline` when both were calibrated: what metric depth from disparity needs.
    pub fn focal_baseline(&self) -> Option<f64> {
        Some(self.fx? * self.baseline?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, text: &str) -> std::path::PathBuf {
        let p = dir.join("calib.json");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn reads_known_keys_and_ignores_synthetic_extras() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            dir.path(),
            r#"{"fx": 994.978, "baseline": 0.193001, "doffs": 31.086, "fy": 1.0, "cx": 2, "cy": 3, "width": 741, "height": 500}"#,
        );
        let c = RigCalib::load(&p).unwrap();
        assert_eq!(c, RigCalib { fx: Some(994.978), baseline: Some(0.193001), doffs: 31.086 });
        assert!((c.focal_baseline().unwrap() - 994.978 * 0.193001).abs() < 1e-12);
        let p = write(dir.path(), r#"{"fx": 500}"#);
        let c = RigCalib::load(&p).unwrap();
        assert_eq!(c.focal_baseline(), None);
        assert_eq!(c.baseline_or_default(), 0.54);
        assert_eq!(RigCalib::default().fx_or_default(1000), 580.0);
    }

    #[test]
    fn unknown_key_and_bad_values_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), r#"{"fx": 500, "baseline": 0.1, "focal": 3}"#);
        let err = format!("{:#}", RigCalib::load(&p).unwrap_err());
        assert!(err.contains("\"focal\"") && err.contains("calib.json"), "{err}");
        let p = write(dir.path(), r#"{"fx": "500"}"#);
        let err = format!("{:#}", RigCalib::load(&p).unwrap_err());
        assert!(err.contains("\"fx\"") && err.contains("number"), "{err}");
        let p = write(dir.path(), r#"{"baseline": -1}"#);
        assert!(format!("{:#}", RigCalib::load(&p).unwrap_err()).contains("positive"));
        let p = write(dir.path(), "[1, 2]");
        assert!(RigCalib::load(&p).is_err());
        let p = write(dir.path(), "{oops");
        assert!(format!("{:#}", RigCalib::load(&p).unwrap_err()).contains("not valid JSON"));
    }
}
