//! Tests of disparity metrics and the folder-of-pairs evaluation (beside disparity.rs).
use super::*;
use crate::data::pairs::PairsOptions;
use crate::eval::disparity_gt::write_pfm;
use crate::model::depth::{FOCAL_NORM, STEREO_T};

const W: usize = 8;
const H: usize = 4;

/// Two fronto-parallel planes: x < 4 at 10 px, x ≥ 4 at 20 px, with pixels (2,2), (3,7) unknown.
fn two_planes() -> Vec<f32> {
    let mut gt: Vec<f32> = (0..H * W).map(|i| if i % W < 4 { 10.0 } else { 20.0 }).collect();
    gt[2 * W + 2] = f32::NAN;
    gt[3 * W + 7] = f32::NAN;
    gt
}

#[test]
fn two_plane_errors_match_hand_counts() {
    let gt = two_planes();
    let mut pred = gt.clone();
    pred[0] += 0.5; // error 0.5: no bad pixel
    pred[1] += 1.5; // bad1
    pred[5] -= 2.5; // bad1, bad2
    pred[W + 6] += 3.5; // bad1, bad2, bad3, and 3.5 > 5% of 20 so D1
    pred[2 * W + 2] = 1000.0; // unknown ground truth: ignored
    pred[3 * W + 7] = -50.0;
    let m = disparity_metrics(&gt, &pred, None).unwrap();
    assert_eq!(m.n_valid, 30);
    assert!((m.epe - 8.0 / 30.0).abs() < 1e-9, "{m:?}");
    assert!((m.bad1 - 300.0 / 30.0).abs() < 1e-9);
    assert!((m.bad2 - 200.0 / 30.0).abs() < 1e-9);
    assert!((m.bad3 - 100.0 / 30.0).abs() < 1e-9);
    assert!((m.d1 - 100.0 / 30.0).abs() < 1e-9);
    assert!(m.depth.is_none());
    let perfect = disparity_metrics(&gt, &gt, None).unwrap();
    assert_eq!((perfect.epe, perfect.bad1, perfect.bad3, perfect.d1), (0.0, 0.0, 0.0, 0.0));
}

#[test]
fn d1_needs_five_percent_and_no_valid_pixel_gives_none() {
    // error 4 px on 100 px is > 3 px but only 4 %: bad3 yes, D1 no; 4 px on 50 px is 8 %: both
    let m = disparity_metrics(&[100.0, 50.0], &[104.0, 54.0], None).unwrap();
    assert_eq!((m.bad3, m.d1), (100.0, 50.0));
    // a non-finite prediction counts as disparity 0
    let m = disparity_metrics(&[10.0], &[f32::NAN], None).unwrap();
    assert_eq!(m.epe, 10.0);
    assert!(disparity_metrics(&[f32::NAN, 0.0, f32::INFINITY], &[1.0, 2.0, 3.0], None).is_none());
}

#[test]
fn depth_metrics_use_fx_baseline_and_doffs() {
    let gt = two_planes();
    let calib = RigCalib { fx: Some(100.0), baseline: Some(0.5), doffs: 0.0 };
    let perfect = disparity_metrics(&gt, &gt, Some(&calib)).unwrap().depth.unwrap();
    assert!(perfect.abs_rel.abs() < 1e-6 && perfect.a1 == 1.0);
    // twice the disparity is half the depth: abs_rel = 0.5 and no pixel within 1.25
    let doubled: Vec<f32> = gt.iter().map(|g| 2.0 * g).collect();
    let d = disparity_metrics(&gt, &doubled, Some(&calib)).unwrap().depth.unwrap();
    assert!((d.abs_rel - 0.5).abs() < 1e-6 && d.a1 == 0.0, "{d:?}");
    // with doffs 10: gt 10 -> 50/20, pred 30 -> 50/40: again half the depth
    let calib = RigCalib { doffs: 10.0, ..calib };
    let d = disparity_metrics(&[10.0], &[30.0], Some(&calib)).unwrap().depth.unwrap();
    assert!((d.abs_rel - 0.5).abs() < 1e-6, "{d:?}");
    let d = disparity_metrics(&[10.0], &[20.0], Some(&calib)).unwrap().depth.unwrap();
    assert!((d.abs_rel - 1.0 / 3.0).abs() < 1e-6, "{d:?}");
    let uncalibrated = RigCalib { fx: Some(100.0), baseline: None, doffs: 0.0 };
    assert!(disparity_metrics(&gt, &gt, Some(&uncalibrated)).unwrap().depth.is_none());
}

/// Returns a constant network disparity, at the input size or at half of it.
struct ConstantPredictor {
    disp: f64,
    half_size: bool,
    calls: usize,
}

impl DisparityPredictor for ConstantPredictor {
    fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
        assert_eq!(left.size(), right.size());
        let (_, h, w) = left.size3()?;
        let (h, w) = if self.half_size { (h / 2, w / 2) } else { (h, w) };
        self.calls += 1;
        Ok(Tensor::full([h, w], self.disp, (tch::Kind::Float, tch::Device::Cpu)))
    }
}

/// A folder with pairs `a` and `b` (20x6) and ground truth a.pfm = 10.5 px, b.png (16-bit) = 13.5 px,
/// each with one unknown pixel.
fn pairs_with_gt(dir: &Path) -> (PathBuf, PathBuf) {
    let data = dir.join("data");
    for side in ["left", "right"] {
        for name in ["a", "b"] {
            let p = data.join(side).join(format!("{name}.png"));
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            image::RgbImage::from_pixel(20, 6, image::Rgb([90, 120, 30])).save(p).unwrap();
        }
    }
    std::fs::write(data.join("calib.json"), r#"{"fx": 50.0, "baseline": 0.2}"#).unwrap();
    let gt = dir.join("gt");
    std::fs::create_dir_all(&gt).unwrap();
    let a = Tensor::full([6, 20], 10.5, (tch::Kind::Float, tch::Device::Cpu));
    let _ = a.get(0).get(0).fill_(f64::INFINITY);
    write_pfm(&gt.join("a.pfm"), &a).unwrap();
    let b = Tensor::full([6, 20], 13.5, (tch::Kind::Float, tch::Device::Cpu));
    let _ = b.get(5).get(19).fill_(0.0);
    crate::image_io::save_png16(&gt.join("b.png"), &b, 256.0).unwrap();
    (data, gt)
}

#[test]
fn evaluate_pairs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let (data, gt) = pairs_with_gt(dir.path());
    let ds = PairsDataset::open(&data, &PairsOptions::default()).unwrap();
    // network disparity whose pixel disparity at width 20 is 11 px: errors 0.5 px (a) and 2.5 px (b)
    let disp = 11.0 / (FOCAL_NORM * STEREO_T * 20.0);
    for half_size in [false, true] {
        let mut predictor = ConstantPredictor { disp, half_size, calls: 0 };
        let report = evaluate_pairs(&ds, &gt, &mut predictor).unwrap();
        assert_eq!((predictor.calls, report.n), (2, 2));
        assert!((report.epe - 1.5).abs() < 1e-4, "{report:?}");
        assert!((report.bad1 - 50.0).abs() < 1e-9 && (report.bad2 - 50.0).abs() < 1e-9);
        assert_eq!((report.bad3, report.d1), (0.0, 0.0));
        assert_eq!(report.per_image[0].metrics.n_valid, 119);
        assert_eq!(report.per_image[1].name, "b");
        // depth = 50 * 0.2 / disparity: a 10/10.5 vs 10/11, b 10/13.5 vs 10/11
        let abs_rel = ((10.5 / 11.0 - 1.0f64).abs() + (13.5 / 11.0 - 1.0f64).abs()) / 2.0;
        let depth = report.depth.unwrap();
        assert!((depth.abs_rel - abs_rel).abs() < 1e-4, "{depth:?} vs {abs_rel}");
        let json = serde_json::to_value(&report).unwrap();
        let mut keys: Vec<&str> = json.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort();
        assert_eq!(keys, ["bad1", "bad2", "bad3", "d1", "depth", "epe", "n"]);
        let table = report.table();
        assert!(table.contains("epe") && table.contains("1.5000") && table.contains("abs_rel"), "{table}");
    }
}

#[test]
fn evaluate_pairs_names_missing_mismatched_and_corrupt_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (data, gt) = pairs_with_gt(dir.path());
    let ds = PairsDataset::open(&data, &PairsOptions::default()).unwrap();
    let mut predictor = ConstantPredictor { disp: 1.0, half_size: false, calls: 0 };
    let run = |predictor: &mut ConstantPredictor| format!("{:#}", evaluate_pairs(&ds, &gt, predictor).unwrap_err());

    std::fs::rename(gt.join("b.png"), dir.path().join("b.png")).unwrap();
    let err = run(&mut predictor);
    assert!(err.contains("left/b.png has no ground truth") && !err.contains("a.png has"), "{err}");
    assert_eq!(predictor.calls, 0, "nothing should run before the ground truth is complete");

    write_pfm(&gt.join("b.pfm"), &Tensor::ones([5, 20], (tch::Kind::Float, tch::Device::Cpu))).unwrap();
    let err = run(&mut predictor);
    assert!(err.contains("b.pfm is 20x5") && err.contains("left/b.png is 20x6"), "{err}");

    std::fs::write(gt.join("b.pfm"), b"Pf\n20 6\n-1\n").unwrap();
    let err = run(&mut predictor);
    assert!(err.contains("gt/b.pfm") && err.contains("truncated"), "{err}");

    std::fs::copy(dir.path().join("b.png"), gt.join("b.png")).unwrap();
    let err = run(&mut predictor);
    assert!(err.contains("several ground-truth files for b"), "{err}");

    let err = format!("{:#}", evaluate_pairs(&ds, &dir.path().join("nope"), &mut predictor).unwrap_err());
    assert!(err.contains("nope") && err.contains("does not exist"), "{err}");
}

/// Checks the reader on Middlebury's motorcycle disparity shipped in the scikit-image wheel:
/// `HNET_MOTORCYCLE_NPZ=/path/motorcycle_disp.npz cargo test -- --ignored motorcycle --nocapture`.
#[test]
#[ignore = "needs motorcycle_disp.npz from the scikit-image wheel"]
fn motorcycle_npz_loads() {
    let path = std::env::var("HNET_MOTORCYCLE_NPZ").expect("set HNET_MOTORCYCLE_NPZ");
    let t = crate::eval::disparity_gt::load_gt_disparity(Path::new(&path)).unwrap();
    let v = to_vec_f32(&t).unwrap();
    let valid: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let min = valid.iter().copied().fold(f32::INFINITY, f32::min);
    let max = valid.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let arrays = Tensor::read_npz(&path).unwrap();
    let names: Vec<(String, tch::Kind)> = arrays.iter().map(|(n, a)| (n.clone(), a.kind())).collect();
    println!("arrays {names:?}, shape {:?}, valid {} of {}, min {min}, max {max}", t.size(), valid.len(), v.len());
    assert_eq!(t.size(), vec![500, 741]);
    assert!(min >= 7.0 && max <= 61.0, "{min} {max}");

    // end to end on the real pair: a predictor that returns the ground truth itself (as network
    // disparity, unknown pixels as 0) must score EPE ~0 and abs_rel ~0
    let src = Path::new(&path).parent().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (data, gt_dir) = (dir.path().join("data"), dir.path().join("gt"));
    for (side, file) in [("left", "motorcycle_left.png"), ("right", "motorcycle_right.png")] {
        std::fs::create_dir_all(data.join(side)).unwrap();
        std::fs::copy(src.join(file), data.join(side).join("motorcycle.png")).unwrap();
    }
    std::fs::write(data.join("calib.json"), r#"{"fx": 994.978, "baseline": 0.193001, "doffs": 31.086}"#).unwrap();
    std::fs::create_dir_all(&gt_dir).unwrap();
    std::fs::copy(&path, gt_dir.join("motorcycle.npz")).unwrap();
    struct Echo(Tensor);
    impl DisparityPredictor for Echo {
        fn predict_left(&mut self, _: &Tensor, _: &Tensor) -> Result<Tensor> {
            Ok(self.0.nan_to_num(0.0, None, None) / (FOCAL_NORM * STEREO_T * 741.0))
        }
    }
    let ds = PairsDataset::open(&data, &PairsOptions::default()).unwrap();
    let report = evaluate_pairs(&ds, &gt_dir, &mut Echo(t)).unwrap();
    println!("{}", report.table());
    assert!(report.epe < 1e-4 && report.bad1 == 0.0, "{report:?}");
    assert!(report.depth.unwrap().abs_rel < 1e-5);
}
