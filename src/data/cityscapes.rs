//! Cityscapes (Cordts et al. 2016) stereo: `leftImg8bit/<subset>/<city>/<name>_leftImg8bit.png`,
//! `rightImg8bit/.../<name>_rightImg8bit.png`, `disparity/.../<name>_disparity.png` (16-bit,
//! disparity = (p − 1)/256 for p > 0, else invalid) and `camera/.../<name>_camera.json`.
use crate::data::{StereoDataset, StereoPair};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use tch::Tensor;

/// One frame: its city folder and name stem (`<city>_<seq>_<frame>`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CityFrame {
    pub city: String,
    pub name: String,
}

/// A Cityscapes subset (`train`, `val`, `test`), frames sorted by city then name.
pub struct Cityscapes {
    root: PathBuf,
    subset: String,
    frames: Vec<CityFrame>,
}

/// The camera's focal length (px) and stereo baseline (m) from `<name>_camera.json`.
pub fn read_camera(path: &Path) -> Result<(f64, f64)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read camera file {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("camera file {} is not JSON", path.display()))?;
    let get = |a: &str, b: &str| -> Result<f64> {
        v.get(a)
            .and_then(|x| x.get(b))
            .and_then(|x| x.as_f64())
            .with_context(|| format!("camera file {} has no number {a}.{b}", path.display()))
    };
    let (fx, baseline) = (get("intrinsic", "fx")?, get("extrinsic", "baseline")?);
    if !(fx > 0.0 && baseline > 0.0) {
        bail!("camera file {}: fx {fx} and baseline {baseline} must be positive", path.display());
    }
    Ok((fx, baseline))
}

/// Depth `[H, W]` from a raw disparity PNG: baseline·fx / ((p − 1)/256) where p > 1, else 0.
pub fn disparity_png_to_depth(raw: &Tensor, fx: f64, baseline: f64) -> Tensor {
    let disp = (raw - 1.0) / 256.0;
    let valid = raw.gt(1.0);
    let depth = disp.clamp_min(1e-6).reciprocal() * (fx * baseline);
    depth.where_self(&valid, &depth.zeros_like())
}

impl Cityscapes {
    /// Lists `leftImg8bit/<subset>/*/*_leftImg8bit.png` under `root`.
    pub fn open(root: &Path, subset: &str) -> Result<Self> {
        let dir = root.join("leftImg8bit").join(subset);
        let cities =
            std::fs::read_dir(&dir).with_context(|| format!("cannot list Cityscapes folder {}", dir.display()))?;
        let mut frames = Vec::new();
        for city in cities {
            let city = city.with_context(|| format!("cannot list {}", dir.display()))?;
            if !city.path().is_dir() {
                continue;
            }
            let cname = city.file_name().to_string_lossy().into_owned();
            for f in std::fs::read_dir(city.path()).with_context(|| format!("cannot list {}", city.path().display()))? {
                let f = f.with_context(|| format!("cannot list {}", city.path().display()))?;
                let fname = f.file_name().to_string_lossy().into_owned();
                if let Some(stem) = fname.strip_suffix("_leftImg8bit.png") {
                    frames.push(CityFrame { city: cname.clone(), name: stem.to_string() });
                }
            }
        }
        frames.sort_by(|a, b| (&a.city, &a.name).cmp(&(&b.city, &b.name)));
        if frames.is_empty() {
            bail!("no *_leftImg8bit.png images under {}", dir.display());
        }
        Ok(Cityscapes { root: root.to_path_buf(), subset: subset.to_string(), frames })
    }

    pub fn frames(&self) -> &[CityFrame] {
        &self.frames
    }

    /// `<root>/<kind>/<subset>/<city>/<name>_<suffix>`.
    pub fn path(&self, f: &CityFrame, kind: &str, suffix: &str) -> PathBuf {
        self.root.join(kind).join(&self.subset).join(&f.city).join(format!("{}_{suffix}", f.name))
    }

    /// Files frame `f` lacks: the right image if `images`, and its disparity and camera files.
    pub fn missing_files(&self, f: &CityFrame, images: bool) -> Vec<PathBuf> {
        let mut want = vec![self.path(f, "disparity", "disparity.png"), self.path(f, "camera", "camera.json")];
        if images {
            want.push(self.path(f, "rightImg8bit", "rightImg8bit.png"));
        }
        want.into_iter().filter(|p| !p.is_file()).collect()
    }

    /// Frame i's metric depth `[H, W]` (0 = invalid), fx and baseline.
    pub fn depth(&self, i: usize) -> Result<(Tensor, f64, f64)> {
        let f = &self.frames[i];
        let (fx, baseline) = read_camera(&self.path(f, "camera", "camera.json"))?;
        let raw = crate::image_io::load_png16(&self.path(f, "disparity", "disparity.png"))?;
        Ok((disparity_png_to_depth(&raw, fx, baseline), fx, baseline))
    }
}

impl StereoDataset for Cityscapes {
    fn len(&self) -> usize {
        self.frames.len()
    }

    fn get(&self, index: usize) -> Result<StereoPair> {
        let f = self
            .frames
            .get(index)
            .with_context(|| format!("Cityscapes index {index} out of range ({} frames)", self.frames.len()))?;
        let left = crate::image_io::load_rgb(&self.path(f, "leftImg8bit", "leftImg8bit.png"))?;
        let right = crate::image_io::load_rgb(&self.path(f, "rightImg8bit", "rightImg8bit.png"))?;
        if left.size() != right.size() {
            bail!("Cityscapes frame {}: left and right images differ in size", f.name);
        }
        let (depth, fx, baseline) = self.depth(index)?;
        Ok(StereoPair { left, right, depth_left: Some(depth), depth_right: None, fx, baseline, name: f.name.clone() })
    }

    fn describe(&self) -> String {
        format!("Cityscapes {} at {}, {} frames", self.subset, self.root.display(), self.frames.len())
    }
}

/// Writes a tiny Cityscapes-format tree (for tests): `frames` (city, name, wall depth m) at `w`×`h`,
/// with real-looking camera values (fx 2262.52 px, baseline 0.209313 m).
#[cfg(any(test, feature = "fixtures"))]
pub fn write_fixture(root: &Path, subset: &str, frames: &[(&str, &str, f64)], w: u32, h: u32) -> Result<()> {
    let (fx, baseline) = (2262.52, 0.209313);
    for (city, name, depth) in frames {
        let p = |kind: &str, suffix: &str| root.join(kind).join(subset).join(city).join(format!("{name}_{suffix}"));
        let shift = fx * baseline / depth * w as f64 / 2048.0;
        let tex = |u: f64, v: u32| {
            let a = (u * 0.37).sin() + (u * 0.061).sin() + (u * u * 0.0013).sin();
            image::Rgb([(a * 40.0 + 128.0) as u8, (v * 7 % 255) as u8, 90])
        };
        for (kind, suffix, s) in [("leftImg8bit", "leftImg8bit.png", 0.0), ("rightImg8bit", "rightImg8bit.png", shift)]
        {
            let img = image::RgbImage::from_fn(w, h, |u, v| tex(u as f64 + s, v));
            let path = p(kind, suffix);
            std::fs::create_dir_all(path.parent().unwrap())
                .with_context(|| format!("cannot create {}", path.display()))?;
            img.save(&path).with_context(|| format!("cannot write {}", path.display()))?;
        }
        // GT disparity is at the camera's resolution (fx is for 2048 px); the fixture scales fx to w.
        let fx_w = fx * w as f64 / 2048.0;
        let raw = Tensor::full([h as i64, w as i64], fx_w * baseline / depth, (tch::Kind::Float, tch::Device::Cpu))
            * 256.0
            + 1.0;
        crate::image_io::save_png16(&p("disparity", "disparity.png"), &raw, 1.0)?;
        let cam = serde_json::json!({"extrinsic": {"baseline": baseline, "pitch": 0.05, "roll": 0.0, "x": 1.7, "y": 0.1, "yaw": 0.007, "z": 1.18},
                                      "intrinsic": {"fx": fx_w, "fy": fx_w, "u0": w as f64 / 2.0, "v0": h as f64 / 2.0}});
        let cp = p("camera", "camera.json");
        std::fs::create_dir_all(cp.parent().unwrap()).with_context(|| format!("cannot create {}", cp.display()))?;
        std::fs::write(&cp, cam.to_string()).with_context(|| format!("cannot write {}", cp.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loads_pairs_with_depth_from_disparity_and_camera() {
        let dir = tempfile::tempdir().unwrap();
        write_fixture(
            dir.path(),
            "test",
            &[("bonn", "bonn_000001_000019", 12.0), ("aachen", "aachen_000000_000019", 30.0)],
            64,
            32,
        )
        .unwrap();
        let ds = Cityscapes::open(dir.path(), "test").unwrap();
        assert_eq!(ds.len(), 2);
        assert_eq!(ds.frames()[0].city, "aachen");
        let p = ds.get(1).unwrap();
        assert_eq!(p.left.size(), vec![3, 32, 64]);
        let d = p.depth_left.unwrap();
        // 16-bit quantisation of the disparity (1/256 px) bounds the depth error.
        assert!((d.double_value(&[5, 5]) - 12.0).abs() < 0.2, "{}", d.double_value(&[5, 5]));
        assert!((p.fx - 2262.52 * 64.0 / 2048.0).abs() < 1e-9);
        assert!((p.baseline - 0.209313).abs() < 1e-12);
    }

    #[test]
    fn invalid_disparity_is_zero_depth_and_bad_camera_files_are_named() {
        let raw = Tensor::from_slice(&[0.0f32, 1.0, 257.0]);
        let d = disparity_png_to_depth(&raw, 1000.0, 0.2);
        assert_eq!(Vec::<f32>::try_from(&d).unwrap(), vec![0.0, 0.0, 200.0]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x_camera.json");
        std::fs::write(&p, r#"{"intrinsic": {"fx": 2262.5}, "extrinsic": {}}"#).unwrap();
        let msg = format!("{:#}", read_camera(&p).unwrap_err());
        assert!(msg.contains("x_camera.json") && msg.contains("extrinsic.baseline"), "{msg}");
        assert!(Cityscapes::open(dir.path(), "val").is_err());
    }
}
