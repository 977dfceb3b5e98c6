//! A small synthetic KITTI-raw tree for tests and demos: real-format calibration (2011_09_26
//! values), a flat wall in front of the car seen by the velodyne and by both colour cameras.
use super::calib::CameraCalib;
use super::split::{parse_split, SplitEntry};
use super::velodyne::write_velodyne;
use super::KITTI_BASELINE;
use anyhow::{Context, Result};
use std::path::Path;

/// A 2011_09_26-style calibration (values as published with KITTI raw), written in its text format.
pub fn write_realistic_calib(date_dir: &Path, width: usize, height: usize) -> Result<()> {
    std::fs::create_dir_all(date_dir).with_context(|| format!("cannot create {}", date_dir.display()))?;
    let c2c = format!(
        "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n\
         S_00: 1.392000e+03 5.120000e+02\n\
         R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01\n\
         P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n\
         S_rect_02: {w:e} {h:e}\n\
         P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n\
         S_rect_03: {w:e} {h:e}\n\
         P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03\n",
        w = width as f64,
        h = height as f64
    );
    let v2c = "calib_time: 15-Mar-2012 11:37:16\n\
         R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02\n\
         T: -4.069766e-03 -7.631618e-02 -2.717806e-01\n\
         delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n";
    for (name, text) in [("calib_cam_to_cam.txt", c2c.as_str()), ("calib_velo_to_cam.txt", v2c)] {
        let p = date_dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

/// Velodyne x of the fixture's wall for frame `frame` (a different depth per frame).
pub fn wall_depth(frame: u32) -> f32 {
    8.0 + 3.0 * (frame % 10) as f32
}

/// Writes one frame of `folder` (`<date>/<drive>_sync`): a wall at velodyne x = [`wall_depth`],
/// a grid of scan points on it, and left/right images whose texture is shifted by the wall's disparity.
pub fn write_frame(root: &Path, folder: &str, frame: u32) -> Result<()> {
    let date = folder.split('/').next().unwrap_or(folder);
    let calib = CameraCalib::read(&root.join(date), 2)?;
    let x = wall_depth(frame);
    let mut points = Vec::new();
    for iy in 0..160 {
        for iz in 0..40 {
            let y = x * (-0.9 + 1.8 * iy as f32 / 159.0);
            let z = -1.7 + 2.0 * iz as f32 / 39.0;
            points.push([x, y, z, 0.5]);
        }
    }
    points.push([-5.0, 0.0, 0.0, 0.5]); // behind the car: dropped by the protocol
    let drive = root.join(folder);
    let stem = format!("{frame:010}");
    write_velodyne(&drive.join("velodyne_points/data").join(format!("{stem}.bin")), &points)?;
    let (w, h) = (calib.width as u32, calib.height as u32);
    let shift = calib.fx() * KITTI_BASELINE / (x as f64 - 0.27);
    let texture = |u: f64, v: u32| -> [u8; 3] {
        let a = (u * 0.31).sin() * 0.5 + 0.5;
        let b = (v as f64 * 0.17 + u * 0.05).cos() * 0.5 + 0.5;
        [(a * 255.0) as u8, (b * 255.0) as u8, ((a * b) * 255.0) as u8]
    };
    let left = image::RgbImage::from_fn(w, h, |u, v| image::Rgb(texture(u as f64, v)));
    let right = image::RgbImage::from_fn(w, h, |u, v| image::Rgb(texture(u as f64 + shift, v)));
    for (cam, img) in [("image_02", left), ("image_03", right)] {
        let p = drive.join(cam).join("data").join(format!("{stem}.png"));
        std::fs::create_dir_all(p.parent().unwrap()).with_context(|| format!("cannot create {}", p.display()))?;
        img.save(&p).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

/// Writes a calibration per date (image size `sizes[date]`) and every frame of `split_text`;
/// returns the parsed split.
pub fn write_fixture(root: &Path, split_text: &str, sizes: &[(&str, usize, usize)]) -> Result<Vec<SplitEntry>> {
    for (date, w, h) in sizes {
        write_realistic_calib(&root.join(date), *w, *h)?;
    }
    let entries = parse_split(split_text, "fixture split")?;
    for e in &entries {
        write_frame(root, &e.folder, e.frame)?;
    }
    Ok(entries)
}
