//! Writes the synthetic world to disk in the "folder of pairs" layout: `left/`, `right/` (8-bit RGB
//! PNG), `depth_left/`, `depth_right/` (16-bit PNG of depth x 256 as KITTI stores it, 0 = invalid)
//! and `calib.json` with the rig (fx, fy, cx, cy, baseline, width, height).
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::Tensor;

use super::{kitti_intrinsics, render_raw, SyntheticConfig, BASELINE};
use crate::image_io::{save_png16, save_rgb, write_bytes_atomic};

/// KITTI's depth PNG scale: stored value = depth x 256; values that would not fit are invalid (0).
pub const DEPTH_PNG_SCALE: f64 = 256.0;

/// The rig description stored beside the pairs as `calib.json`.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct Calibration {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub baseline: f64,
    pub width: i64,
    pub height: i64,
}

/// Depth in metres to what the 16-bit PNG holds: depths of 256 m or more (unrepresentable) become 0.
fn depth_for_png(depth: &[f32]) -> Vec<f32> {
    depth.iter().map(|&z| if (z as f64) * DEPTH_PNG_SCALE < 65535.5 && z > 0.0 { z } else { 0.0 }).collect()
}

/// Renders `cfg.count` pairs into `dir` (created if needed) with a progress bar; every file is atomic.
pub fn write_dataset(dir: &Path, cfg: &SyntheticConfig) -> Result<()> {
    cfg.validate()?;
    for sub in ["left", "right", "depth_left", "depth_right"] {
        let d = dir.join(sub);
        std::fs::create_dir_all(&d).with_context(|| format!("cannot create output folder {}", d.display()))?;
    }
    let k = kitti_intrinsics(cfg.width, cfg.height);
    let calib = Calibration {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        baseline: BASELINE,
        width: cfg.width,
        height: cfg.height,
    };
    let calib_path = dir.join("calib.json");
    let json = serde_json::to_string_pretty(&calib).context("cannot encode calib.json")?;
    write_bytes_atomic(&calib_path, &json)?;

    let bar = crate::progress::Progress::new("rendering", cfg.count, "pairs");
    let (h, w) = (cfg.height, cfg.width);
    for i in 0..cfg.count {
        let raw = render_raw(cfg, i);
        let name = format!("{i:06}.png");
        save_rgb(&dir.join("left").join(&name), &Tensor::from_slice(&raw.left).view([3, h, w]))?;
        save_rgb(&dir.join("right").join(&name), &Tensor::from_slice(&raw.right).view([3, h, w]))?;
        let dl = Tensor::from_slice(&depth_for_png(&raw.depth_left)).view([h, w]);
        save_png16(&dir.join("depth_left").join(&name), &dl, DEPTH_PNG_SCALE)?;
        let dr = Tensor::from_slice(&depth_for_png(&raw.depth_right)).view([h, w]);
        save_png16(&dir.join("depth_right").join(&name), &dr, DEPTH_PNG_SCALE)?;
        bar.inc(String::new);
    }
    bar.finish();
    Ok(())
}
