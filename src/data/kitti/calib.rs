//! KITTI raw calibration text files (`key: v1 v2 ...` per line): `calib_cam_to_cam.txt` gives the
//! rectified projections P_rect_0i, the rectifying rotation R_rect_00 and image sizes S_rect_0i;
//! `calib_velo_to_cam.txt` gives the velodyne→camera-0 rigid motion R, T (Geiger et al. 2013).
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A parsed calibration file: its keys with their raw value text, and its path for errors.
pub struct CalibFile {
    path: PathBuf,
    values: HashMap<String, String>,
}

impl CalibFile {
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read calibration file {}", path.display()))?;
        let mut values = HashMap::new();
        for line in text.lines() {
            if let Some((k, v)) = line.split_once(':') {
                values.insert(k.trim().to_string(), v.trim().to_string());
            }
        }
        Ok(CalibFile { path: path.to_path_buf(), values })
    }

    /// The `n` numbers stored under `key`; errors name the file and key.
    pub fn numbers(&self, key: &str, n: usize) -> Result<Vec<f64>> {
        let Some(raw) = self.values.get(key) else {
            bail!("calibration file {} has no key {key}", self.path.display());
        };
        let v: Vec<f64> =
            raw.split_whitespace().map(|s| s.parse::<f64>()).collect::<std::result::Result<_, _>>().with_context(
                || format!("calibration file {}: key {key} has a non-numeric value {raw:?}", self.path.display()),
            )?;
        if v.len() != n {
            bail!("calibration file {}: key {key} has {} values, expected {n}", self.path.display(), v.len());
        }
        Ok(v)
    }
}

/// What the protocol needs from one date's calibration, for one colour camera (2 or 3).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalib {
    /// 3×4 rectified projection P_rect_0c, row-major.
    pub p_rect: [[f64; 4]; 3],
    /// 3×3 rectifying rotation R_rect_00, row-major.
    pub r_rect: [[f64; 3]; 3],
    /// Velodyne → (unrectified) camera-0 rotation R and translation T.
    pub velo_r: [[f64; 3]; 3],
    pub velo_t: [f64; 3],
    /// Rectified image size from S_rect_0c: (width, height).
    pub width: usize,
    pub height: usize,
}

fn mat<const R: usize, const C: usize>(v: &[f64]) -> [[f64; C]; R] {
    let mut m = [[0.0; C]; R];
    for r in 0..R {
        for c in 0..C {
            m[r][c] = v[r * C + c];
        }
    }
    m
}

impl CameraCalib {
    /// Reads `<date_dir>/calib_cam_to_cam.txt` and `<date_dir>/calib_velo_to_cam.txt` for camera `cam`.
    pub fn read(date_dir: &Path, cam: u8) -> Result<Self> {
        let c2c = CalibFile::read(&date_dir.join("calib_cam_to_cam.txt"))?;
        let v2c = CalibFile::read(&date_dir.join("calib_velo_to_cam.txt"))?;
        let p = c2c.numbers(&format!("P_rect_0{cam}"), 12)?;
        let r = c2c.numbers("R_rect_00", 9)?;
        let s = c2c.numbers(&format!("S_rect_0{cam}"), 2)?;
        if s[0] < 1.0 || s[1] < 1.0 {
            bail!(
                "calibration file {}: S_rect_0{cam} {s:?} is not an image size",
                date_dir.join("calib_cam_to_cam.txt").display()
            );
        }
        let vr = v2c.numbers("R", 9)?;
        let vt = v2c.numbers("T", 3)?;
        Ok(CameraCalib {
            p_rect: mat::<3, 4>(&p),
            r_rect: mat::<3, 3>(&r),
            velo_r: mat::<3, 3>(&vr),
            velo_t: [vt[0], vt[1], vt[2]],
            width: s[0].round() as usize,
            height: s[1].round() as usize,
        })
    }

    /// Horizontal focal length in pixels (P_rect[0][0]).
    pub fn fx(&self) -> f64 {
        self.p_rect[0][0]
    }

    /// The 3×4 velodyne → image projection P_rect · R_rect_00 · [R|T] (homogeneous).
    #[allow(clippy::needless_range_loop)] // index form mirrors the matrix product
    pub fn velo_to_image(&self) -> [[f64; 4]; 3] {
        // rigid = R_rect · [R | T] (3×4); then P_rect · [rigid; 0 0 0 1].
        let mut rigid = [[0.0; 4]; 3];
        for i in 0..3 {
            for j in 0..4 {
                rigid[i][j] =
                    (0..3).map(|k| self.r_rect[i][k] * if j < 3 { self.velo_r[k][j] } else { self.velo_t[k] }).sum();
            }
        }
        let mut out = [[0.0; 4]; 3];
        for i in 0..3 {
            for j in 0..4 {
                let last = if j == 3 { self.p_rect[i][3] } else { 0.0 };
                out[i][j] = (0..3).map(|k| self.p_rect[i][k] * rigid[k][j]).sum::<f64>() + last;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::kitti::fixture::write_realistic_calib;

    #[test]
    fn reads_realistic_calibration() {
        let dir = tempfile::tempdir().unwrap();
        write_realistic_calib(dir.path(), 1242, 375).unwrap();
        let c = CameraCalib::read(dir.path(), 2).unwrap();
        assert_eq!((c.width, c.height), (1242, 375));
        assert!((c.fx() - 721.5377).abs() < 1e-9);
        assert!((c.p_rect[0][3] - 44.85728).abs() < 1e-9);
        assert!((c.velo_t[2] + 0.2717806).abs() < 1e-12);
        let c3 = CameraCalib::read(dir.path(), 3).unwrap();
        assert!((c3.p_rect[0][3] + 339.5242).abs() < 1e-9);
    }

    #[test]
    fn missing_key_names_file_and_key() {
        let dir = tempfile::tempdir().unwrap();
        write_realistic_calib(dir.path(), 1242, 375).unwrap();
        let p = dir.path().join("calib_velo_to_cam.txt");
        let text = std::fs::read_to_string(&p).unwrap().replace("T: ", "X: ");
        std::fs::write(&p, text).unwrap();
        let msg = format!("{:#}", CameraCalib::read(dir.path(), 2).unwrap_err());
        assert!(msg.contains("calib_velo_to_cam.txt") && msg.contains("key T"), "{msg}");
        let p = dir.path().join("calib_cam_to_cam.txt");
        let text = std::fs::read_to_string(&p).unwrap().replace("P_rect_02: 7.215377e+02 ", "P_rect_02: ");
        std::fs::write(&p, text).unwrap();
        let msg = format!("{:#}", CameraCalib::read(dir.path(), 2).unwrap_err());
        assert!(
            msg.contains("calib_cam_to_cam.txt") && msg.contains("P_rect_02") && msg.contains("11 values"),
            "{msg}"
        );
        let msg = format!("{:#}", CameraCalib::read(Path::new("/no/such/date"), 2).unwrap_err());
        assert!(msg.contains("/no/such/date/calib_cam_to_cam.txt"), "{msg}");
    }
}
