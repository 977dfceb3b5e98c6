//! A depth map as `predict` and `adapt` write it: a colour picture, KITTI's 16-bit PNG and a float
//! `.npy` in metres.
use super::{colorize_inverse, save_npy, save_png16, save_rgb};
use anyhow::Result;
use std::path::Path;
use tch::Tensor;

/// Writes `<stem>_depth.png` (magma of inverse depth), `<stem>_depth16.png` (round(256 · depth),
/// KITTI's format) and `<stem>_depth.npy` (metres) under `out`.
pub fn write_depth_maps(out: &Path, stem: &str, depth: &Tensor) -> Result<()> {
    save_rgb(&out.join(format!("{stem}_depth.png")), &colorize_inverse(&depth.clamp_min(1e-3).reciprocal())?)?;
    save_png16(&out.join(format!("{stem}_depth16.png")), depth, 256.0)?;
    save_npy(&out.join(format!("{stem}_depth.npy")), depth)
}
