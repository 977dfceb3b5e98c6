//! Velodyne scans (`float32 x, y, z, reflectance` records) and the Eigen-protocol ground truth:
//! forward points (x >= 0) projected by P_rect · R_rect_00 · [R|T], depth = velodyne x
//! (`vel_depth`), pixel = (round(u) − 1, round(v) − 1), nearest depth kept on collisions.
use super::calib::CameraCalib;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// Reads a velodyne `.bin` as `[x, y, z, reflectance]` points; a size that is not a multiple of
/// 16 bytes is a corrupt file.
pub fn read_velodyne(path: &Path) -> Result<Vec<[f32; 4]>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read velodyne scan {}", path.display()))?;
    if bytes.len() % 16 != 0 {
        bail!(
            "velodyne scan {} is corrupt: {} bytes is not a multiple of 16 (4 float32 per point)",
            path.display(),
            bytes.len()
        );
    }
    Ok(bytes
        .chunks_exact(16)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            [f(0), f(4), f(8), f(12)]
        })
        .collect())
}

/// Writes points in the velodyne `.bin` format (for fixtures and tools).
pub fn write_velodyne(path: &Path, points: &[[f32; 4]]) -> Result<()> {
    let bytes: Vec<u8> = points.iter().flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes())).collect();
    crate::image_io::write_bytes_atomic(path, &bytes)
}

/// A sparse depth map `[height][width]` row-major, 0 where no point landed.
#[derive(Clone, Debug, PartialEq)]
pub struct SparseDepth {
    pub width: usize,
    pub height: usize,
    pub depth: Vec<f32>,
}

/// Projects a scan into the calibrated camera's image (size S_rect) as the Eigen protocol does.
pub fn project_to_depth(points: &[[f32; 4]], calib: &CameraCalib) -> SparseDepth {
    let m = calib.velo_to_image();
    let (w, h) = (calib.width, calib.height);
    let mut depth = vec![0f32; w * h];
    for p in points {
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        if x.is_nan() || x < 0.0 {
            continue;
        }
        let row = |i: usize| m[i][0] * x + m[i][1] * y + m[i][2] * z + m[i][3];
        let s = row(2);
        // numpy's round (ties to even), then the protocol's 1-based → 0-based shift.
        let u = (row(0) / s).round_ties_even() - 1.0;
        let v = (row(1) / s).round_ties_even() - 1.0;
        if !(u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64) {
            continue;
        }
        let idx = v as usize * w + u as usize;
        let d = x as f32;
        if depth[idx] == 0.0 || d < depth[idx] {
            depth[idx] = d;
        }
    }
    SparseDepth { width: w, height: h, depth }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::kitti::fixture::write_realistic_calib;

    fn simple_calib() -> CameraCalib {
        // Velodyne axes (x fwd, y left, z up) → camera axes (x right, y down, z fwd); identity rectification.
        CameraCalib {
            p_rect: [[100.0, 0.0, 50.0, 0.0], [0.0, 100.0, 20.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
            r_rect: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            velo_r: [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]],
            velo_t: [0.0, 0.0, 0.0],
            width: 100,
            height: 40,
        }
    }

    #[test]
    fn known_point_lands_at_the_expected_pixel() {
        // (10, -2, 1) velo → camera (2, -1, 10) → u = 100·0.2 + 50 = 70, v = 100·(−0.1) + 20 = 10.
        let d = project_to_depth(&[[10.0, -2.0, 1.0, 0.3]], &simple_calib());
        let hits: Vec<(usize, f32)> =
            d.depth.iter().enumerate().filter(|(_, &v)| v > 0.0).map(|(i, &v)| (i, v)).collect();
        assert_eq!(hits, vec![(9 * 100 + 69, 10.0)]);
    }

    #[test]
    fn nearest_duplicate_wins_and_rear_and_outside_points_drop() {
        let pts = [
            [20.0, -4.0, 2.0, 0.0],  // same ray as (10, -2, 1): pixel (69, 9), depth 20
            [10.0, -2.0, 1.0, 0.0],  // depth 10, nearer
            [30.0, -6.0, 3.0, 0.0],  // farther again
            [-10.0, 2.0, -1.0, 0.0], // behind: x < 0 (would project to the same pixel)
            [10.0, -20.0, 0.0, 0.0], // u = 250: outside
        ];
        let d = project_to_depth(&pts, &simple_calib());
        assert_eq!(d.depth[9 * 100 + 69], 10.0);
        assert_eq!(d.depth.iter().filter(|&&v| v > 0.0).count(), 1);
    }

    #[test]
    fn realistic_calibration_agrees_with_the_inverse_mapping() {
        // Choose a point in the rectified camera-0 frame, map it back to the velodyne frame by the
        // inverse rotations, and check that projection lands where P_rect_02 alone says.
        let dir = tempfile::tempdir().unwrap();
        write_realistic_calib(dir.path(), 1242, 375).unwrap();
        let c = CameraCalib::read(dir.path(), 2).unwrap();
        let rect = [1.5f64, 0.8, 12.0];
        let cam0: Vec<f64> = (0..3).map(|j| (0..3).map(|i| c.r_rect[i][j] * rect[i]).sum()).collect();
        let diff: Vec<f64> = (0..3).map(|i| cam0[i] - c.velo_t[i]).collect();
        let velo: Vec<f64> = (0..3).map(|j| (0..3).map(|i| c.velo_r[i][j] * diff[i]).sum()).collect();
        let p = &c.p_rect;
        let s = p[2][0] * rect[0] + p[2][1] * rect[1] + p[2][2] * rect[2] + p[2][3];
        let u = (p[0][0] * rect[0] + p[0][1] * rect[1] + p[0][2] * rect[2] + p[0][3]) / s;
        let v = (p[1][0] * rect[0] + p[1][1] * rect[1] + p[1][2] * rect[2] + p[1][3]) / s;
        let (eu, ev) = (u.round() as usize - 1, v.round() as usize - 1);
        let d = project_to_depth(&[[velo[0] as f32, velo[1] as f32, velo[2] as f32, 1.0]], &c);
        let got = d.depth[ev * c.width + eu];
        assert!((got as f64 - velo[0]).abs() < 1e-5, "depth {got} vs velodyne x {}", velo[0]);
        assert!(velo[0] > 12.0, "velodyne sits behind the camera, so x > rectified z");
    }

    #[test]
    fn corrupt_scan_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("0000000001.bin");
        write_velodyne(&p, &[[1.0, 2.0, 3.0, 0.5], [4.0, 5.0, 6.0, 0.1]]).unwrap();
        assert_eq!(read_velodyne(&p).unwrap()[1], [4.0, 5.0, 6.0, 0.1]);
        std::fs::write(&p, [0u8; 20]).unwrap();
        let msg = format!("{:#}", read_velodyne(&p).unwrap_err());
        assert!(msg.contains("0000000001.bin") && msg.contains("multiple of 16"), "{msg}");
    }
}
