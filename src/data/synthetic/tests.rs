//! Tests of the synthetic world: determinism, stereo geometry, photometry, ranges, files on disk.
use super::writer::Calibration;
use super::*;
use crate::image_io::{load_png16, load_rgb, to_vec_f32};

fn config(seed: u64, width: i64, height: i64) -> SyntheticConfig {
    SyntheticConfig { width, height, seed, count: 8 }
}

/// Inverse-depth interpolation of a depth row at fractional column `x` (exact for planes).
fn depth_at(depth: &[f32], w: usize, y: usize, x: f64) -> f64 {
    let x0 = x.floor() as usize;
    let x1 = (x0 + 1).min(w - 1);
    let f = x - x0 as f64;
    let inv = (1.0 - f) / depth[y * w + x0] as f64 + f / depth[y * w + x1] as f64;
    1.0 / inv
}

/// Bilinear (along x) sample of channel `c` of an image `[3, H, W]`.
fn colour_at(img: &[f32], w: usize, h: usize, c: usize, y: usize, x: f64) -> f64 {
    let x0 = x.floor() as usize;
    let x1 = (x0 + 1).min(w - 1);
    let f = x - x0 as f64;
    let row = &img[c * w * h + y * w..];
    (1.0 - f) * row[x0] as f64 + f * row[x1] as f64
}

#[test]
fn same_seed_renders_identical_bits_other_seeds_and_items_differ() {
    let c = config(3, 96, 40);
    let (a, b) = (render_raw(&c, 2), render_raw(&c, 2));
    assert!(a.left.iter().zip(&b.left).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(a.right.iter().zip(&b.right).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert_eq!(a.depth_left, b.depth_left);
    assert_eq!(a.depth_right, b.depth_right);
    let other_seed = render_raw(&config(4, 96, 40), 2);
    let other_item = render_raw(&c, 3);
    let differ = |p: &[f32], q: &[f32]| p.iter().zip(q).filter(|(x, y)| (*x - *y).abs() > 0.05).count() > p.len() / 10;
    assert!(differ(&a.left, &other_seed.left), "another seed should give another scene");
    assert!(differ(&a.left, &other_item.left), "another index should give another scene");
    assert!(differ(&a.depth_left, &other_item.depth_left));
}

#[test]
fn right_view_sees_left_points_at_their_disparity() {
    let c = config(7, 320, 96);
    assert_right_view_sees_left_points(&c, &[BASELINE; 4]);
}

#[test]
fn a_world_of_many_rigs_keeps_the_scene_and_scales_the_disparity() {
    let c = config(7, 320, 96);
    let world = SyntheticWorld::new(c.clone()).with_baseline_scale_min(0.25);
    let baselines: Vec<f64> = (0..4).map(|i| world.baseline(i)).collect();
    assert!(baselines.iter().all(|b| (0.25 * BASELINE..BASELINE).contains(b)), "{baselines:?}");
    assert!(baselines.windows(2).all(|b| b[0] != b[1]), "each pair has its own rig: {baselines:?}");
    assert_eq!(baselines, (0..4).map(|i| world.baseline(i)).collect::<Vec<_>>(), "a pure function of the pair");
    assert_right_view_sees_left_points(&c, &baselines);
    // The left view and its depth are the fixed rig's: only the right camera moved.
    let (pair, fixed) = (world.get(2).unwrap(), render_raw(&c, 2));
    assert_eq!(to_vec_f32(&pair.left).unwrap(), fixed.left);
    assert_eq!(to_vec_f32(pair.depth_left.as_ref().unwrap()).unwrap(), fixed.depth_left);
    assert_eq!(pair.baseline, baselines[2]);
    assert!(world.describe().contains("baselines"), "{}", world.describe());
    let one_rig = SyntheticWorld::new(c);
    assert!((0..4).all(|i| one_rig.baseline(i) == BASELINE));
}

/// Pairs `0..baselines.len()` of `c`, pair i rendered with the right camera at `baselines[i]`:
/// most left pixels reappear in the right view at fx · baseline / z, with a texture that tells the
/// true match from a wrong one.
fn assert_right_view_sees_left_points(c: &SyntheticConfig, baselines: &[f64]) {
    let (w, h) = (c.width as usize, c.height as usize);
    let (mut total, mut consistent, mut farther) = (0usize, 0usize, 0usize);
    let (mut err_true, mut err_shift, mut n_photo) = (0.0f64, 0.0f64, 0usize);
    for (index, &baseline) in baselines.iter().enumerate() {
        let p = render_raw_with_baseline(c, index, baseline);
        let k = &p.intrinsics;
        for y in (0..h).step_by(2) {
            for x in 0..w {
                let z = p.depth_left[y * w + x] as f64;
                let xr = x as f64 - k.fx * baseline / z;
                if xr < 0.0 || xr > (w - 1) as f64 {
                    continue;
                }
                total += 1;
                let zr = depth_at(&p.depth_right, w, y, xr);
                if ((zr - z) / z).abs() < 0.01 {
                    consistent += 1;
                    // Compare with the right image at the true match and at a wrong shift.
                    let wrong = xr + 4.0 + ((x * 7 + y * 3) % 9) as f64;
                    if wrong <= (w - 1) as f64 {
                        for ch in 0..3 {
                            let l = p.left[ch * w * h + y * w + x] as f64;
                            err_true += (l - colour_at(&p.right, w, h, ch, y, xr)).abs();
                            err_shift += (l - colour_at(&p.right, w, h, ch, y, wrong)).abs();
                        }
                        n_photo += 1;
                    }
                } else if zr > z {
                    farther += 1;
                }
            }
        }
    }
    let (consistent_frac, farther_frac) = (consistent as f64 / total as f64, farther as f64 / total as f64);
    assert!(consistent_frac > 0.85, "only {consistent_frac:.3} of left pixels reappear at their disparity");
    // The right view can only see a left point or something nearer; farther = depth-edge pixels only.
    assert!(farther_frac < 0.04, "{farther_frac:.3} of pixels see farther than the true surface");
    let (err_true, err_shift) = (err_true / (3 * n_photo) as f64, err_shift / (3 * n_photo) as f64);
    eprintln!("consistent {consistent_frac:.3} farther {farther_frac:.3} photometric error true {err_true:.4} shifted {err_shift:.4}");
    assert!(err_true < 0.04, "photometric error at the true match {err_true:.4}");
    assert!(err_shift > 0.06, "texture too weak for matching: error at a wrong shift {err_shift:.4}");
    assert!(err_true < 0.4 * err_shift, "true match {err_true:.4} not clearly better than wrong {err_shift:.4}");
}

#[test]
fn bottom_rows_are_ground_at_camera_height_or_nearer_objects() {
    let c = config(21, 320, 96);
    let (w, h) = (320usize, 96usize);
    let (mut on_ground, mut total) = (0usize, 0usize);
    for index in 0..6 {
        let p = render_raw(&c, index);
        let k = &p.intrinsics;
        for v in h - 8..h {
            let ground_z = k.fy * 1.65 / (v as f64 - k.cy);
            for u in 0..w {
                for depth in [&p.depth_left, &p.depth_right] {
                    let z = depth[v * w + u] as f64;
                    assert!(
                        z <= ground_z * (1.0 + 1e-5),
                        "pixel ({u}, {v}) at {z} m is below the ground ({ground_z} m)"
                    );
                    on_ground += usize::from(((z - ground_z) / ground_z).abs() < 1e-5);
                    total += 1;
                }
            }
        }
    }
    assert!(on_ground as f64 > 0.5 * total as f64, "only {on_ground}/{total} bottom pixels are ground");
}

#[test]
fn depths_and_colours_are_in_range_and_background_is_far() {
    let c = config(5, 128, 48);
    for index in 0..8 {
        let p = render_raw(&c, index);
        for depth in [&p.depth_left, &p.depth_right] {
            assert!(depth.iter().all(|&z| z.is_finite() && (3.0..=300.0).contains(&z)), "depth out of 3-300 m");
            let far = depth.iter().cloned().fold(0.0f32, f32::max);
            assert!(far >= 150.0, "no background in pair {index} (max depth {far})");
        }
        for img in [&p.left, &p.right] {
            assert!(img.iter().all(|&x| (0.0..=1.0).contains(&x)));
            let mean = img.iter().map(|&x| x as f64).sum::<f64>() / img.len() as f64;
            let var = img.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / img.len() as f64;
            assert!(var.sqrt() > 0.08, "pair {index} is nearly flat (std {})", var.sqrt());
        }
    }
}

#[test]
fn render_pair_and_world_agree_and_report_the_rig() {
    let c = SyntheticConfig { width: 64, height: 32, seed: 1, count: 3 };
    let world = SyntheticWorld::new(c.clone());
    assert_eq!(world.len(), 3);
    assert!(world.describe().contains("3 pairs"));
    let pair = world.get(1).unwrap();
    assert_eq!(pair.left.size(), vec![3, 32, 64]);
    assert_eq!(pair.depth_right.as_ref().unwrap().size(), vec![32, 64]);
    assert!((pair.fx - 721.5377 * 64.0 / 1242.0).abs() < 1e-9 && pair.baseline == BASELINE);
    let raw = render_raw(&c, 1);
    assert_eq!(to_vec_f32(&pair.left).unwrap(), raw.left);
    assert_eq!(to_vec_f32(pair.depth_left.as_ref().unwrap()).unwrap(), raw.depth_left);
    assert_eq!(world.preload().len(), 3);
    let err = world.get(3).err().expect("index past the end");
    assert!(format!("{err:#}").contains("out of range"));
}

#[test]
fn bad_configs_are_rejected_with_the_setting_named() {
    let bad_count = SyntheticConfig { width: 64, height: 32, seed: 0, count: 0 };
    assert!(format!("{:#}", bad_count.validate().unwrap_err()).contains("count"));
    let small = SyntheticConfig { width: 16, height: 32, seed: 0, count: 1 };
    assert!(format!("{:#}", small.validate().unwrap_err()).contains("width"));
    assert!(SyntheticWorld::new(small).get(0).is_err());
}

#[test]
fn written_dataset_round_trips_within_png_precision() {
    let dir = tempfile::tempdir().unwrap();
    let c = SyntheticConfig { width: 64, height: 32, seed: 9, count: 2 };
    write_dataset(dir.path(), &c).unwrap();
    let calib: Calibration =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("calib.json")).unwrap()).unwrap();
    let k = kitti_intrinsics(64, 32);
    assert_eq!((calib.fx, calib.fy, calib.cx, calib.cy, calib.baseline), (k.fx, k.fy, k.cx, k.cy, BASELINE));
    assert_eq!((calib.width, calib.height), (64, 32));
    for i in 0..2 {
        let raw = render_raw(&c, i);
        let name = format!("{i:06}.png");
        for (sub, img) in [("left", &raw.left), ("right", &raw.right)] {
            let back = to_vec_f32(&load_rgb(&dir.path().join(sub).join(&name)).unwrap()).unwrap();
            assert_eq!(back.len(), img.len());
            assert!(back.iter().zip(img.iter()).all(|(a, b)| (a - b).abs() <= 0.5 / 255.0 + 1e-6), "{sub} {name}");
        }
        for (sub, depth) in [("depth_left", &raw.depth_left), ("depth_right", &raw.depth_right)] {
            let stored = to_vec_f32(&load_png16(&dir.path().join(sub).join(&name)).unwrap()).unwrap();
            for (s, &z) in stored.iter().zip(depth.iter()) {
                if z < 255.99 {
                    assert!((s / 256.0 - z).abs() <= 1.0 / 256.0, "{sub} {name}: stored {s} for {z} m");
                } else {
                    assert_eq!(*s, 0.0, "{sub} {name}: depth {z} m >= 256 must be invalid (0)");
                }
            }
        }
    }
    let leftovers: Vec<_> = walk(dir.path()).into_iter().filter(|p| p.to_string_lossy().ends_with(".tmp")).collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// Render time per pair (run with `--ignored --nocapture`); a loose bound guards against regressions.
#[test]
#[ignore]
fn render_timing() {
    for (w, h) in [(320, 96), (640, 192)] {
        let c = config(0, w, h);
        let start = std::time::Instant::now();
        let n = 10;
        for i in 0..n {
            std::hint::black_box(render_raw(&c, i));
        }
        let ms = start.elapsed().as_secs_f64() * 1000.0 / n as f64;
        eprintln!("render_raw {w}x{h}: {ms:.1} ms per pair");
        assert!(ms < 50.0 * (w * h) as f64 / (320.0 * 96.0), "{w}x{h} took {ms:.1} ms per pair");
    }
}
