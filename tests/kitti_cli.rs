//! End-to-end `hnet export-gt` and `hnet eval` on a small synthetic KITTI-format tree.
mod common;
use common::{arg, backbone_run, hnet, text};
use hnet::data::kitti::fixture::{wall_depth, write_fixture};
use std::path::Path;
use std::process::Output;
use tch::{Device, Kind, Tensor};

const SPLIT: &str = "2011_09_26/2011_09_26_drive_0002_sync 0000000001 l\n\
                     2011_09_26/2011_09_26_drive_0002_sync 5 l\n\
                     2011_10_03/2011_10_03_drive_0047_sync 0000000002 l\n";
const FRAMES: [u32; 3] = [1, 5, 2];

/// The fixture tree, its split file, and `.npy` disparities 5.4 / (factor · wall depth) at 64×200.
fn setup(factor: f64) -> (tempfile::TempDir, String, String) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("kitti");
    write_fixture(&root, SPLIT, &[("2011_09_26", 1242, 375), ("2011_10_03", 1241, 376)]).unwrap();
    let split = dir.path().join("test_files.txt");
    std::fs::write(&split, SPLIT).unwrap();
    let maps: Vec<Tensor> = FRAMES
        .iter()
        .map(|&f| Tensor::full([64, 200], 5.4 / (factor * wall_depth(f) as f64), (Kind::Float, Device::Cpu)))
        .collect();
    let npy = dir.path().join("disps.npy");
    Tensor::stack(&maps, 0).write_npy(&npy).unwrap();
    (dir, split.display().to_string(), root.display().to_string())
}

/// `hnet eval --split SPLIT --data-path ROOT ARGS…`.
fn eval(split: &str, root: &str, args: &[&str]) -> Output {
    hnet(&[&["eval", "--split", split, "--data-path", root][..], args].concat())
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn export_gt_then_eval_uses_the_cache_and_writes_results() {
    let (dir, split, root) = setup(1.1);
    let o = hnet(&["export-gt", "--split", &split, "--data-path", &root]);
    assert!(o.status.success(), "{}", text(&o));
    let cache = Path::new(&root).join("gt_depths_test_files.safetensors");
    assert!(cache.is_file(), "{}", text(&o));
    // With the cache in place eval needs no velodyne scans.
    for f in FRAMES {
        let drive =
            if f == 2 { "2011_10_03/2011_10_03_drive_0047_sync" } else { "2011_09_26/2011_09_26_drive_0002_sync" };
        std::fs::remove_file(Path::new(&root).join(drive).join(format!("velodyne_points/data/{f:010}.bin"))).unwrap();
    }
    let (json, per) = (dir.path().join("m.json"), dir.path().join("per.jsonl"));
    let npy = dir.path().join("disps.npy");
    let o = eval(&split, &root, &["--pred-disps", arg(&npy), "--json", arg(&json), "--per-image", arg(&per)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("abs_rel") && text(&o).contains("3 images"), "{}", text(&o));
    let v = read_json(&json);
    assert!((v["abs_rel"].as_f64().unwrap() - 0.1).abs() < 1e-5, "{v}");
    assert_eq!(v["a1"].as_f64().unwrap(), 1.0);
    assert_eq!(v["n"].as_u64().unwrap(), 3);
    for k in ["sq_rel", "rmse", "rmse_log", "a2", "a3"] {
        assert!(v[k].is_number(), "{k}");
    }
    let lines: Vec<serde_json::Value> =
        std::fs::read_to_string(&per).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 3);
    assert!(lines[2]["name"].as_str().unwrap().contains("2011_10_03_drive_0047_sync 0000000002"));
    // Median scaling undoes the 1.1 and reports the ratio; CSV per-image output.
    let csv = dir.path().join("per.csv");
    let o = eval(
        &split,
        &root,
        &["--pred-disps", arg(&npy), "--median-scaling", "--json", arg(&json), "--per-image", arg(&csv)],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("median scaling ratio: mean 0.909"), "{}", text(&o));
    assert!(read_json(&json)["abs_rel"].as_f64().unwrap() < 1e-5);
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 4);
    // monodepth2's names: --eval-mono scales as --median-scaling does, --eval-stereo does not scale,
    // and asking for both is refused.
    let scored = ["--pred-disps", arg(&npy), "--json", arg(&json)];
    let o = eval(&split, &root, &[&scored[..], &["--eval-mono"]].concat());
    assert!(o.status.success() && read_json(&json)["abs_rel"].as_f64().unwrap() < 1e-5, "{}", text(&o));
    let o = eval(&split, &root, &[&scored[..], &["--eval-stereo"]].concat());
    assert!(o.status.success() && (read_json(&json)["abs_rel"].as_f64().unwrap() - 0.1).abs() < 1e-5, "{}", text(&o));
    // `--json` alone: the same JSON on standard output, instead of the table.
    let o = eval(&split, &root, &["--pred-disps", arg(&npy), "--json"]);
    let stdout: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&o)));
    assert!(o.status.success() && (stdout["abs_rel"].as_f64().unwrap() - 0.1).abs() < 1e-5, "{}", text(&o));
    let o = eval(&split, &root, &[&scored[..], &["--eval-stereo", "--eval-mono"]].concat());
    assert!(!o.status.success() && text(&o).contains("--eval-stereo"), "{}", text(&o));
}

#[test]
fn ground_truth_made_elsewhere_is_imported_in_split_order() {
    // Dense maps at twice the wall's depth: predictions at 1.1 × the wall then score
    // |1.1 − 2| / 2 = 0.45, which only the imported maps give (the velodyne GT gives 0.1).
    let (dir, split, root) = setup(1.1);
    let maps = dir.path().join("gt_npy");
    std::fs::create_dir_all(&maps).unwrap();
    for (i, f) in FRAMES.iter().enumerate() {
        Tensor::full([375, 1242], 2.0 * wall_depth(*f) as f64, (Kind::Float, Device::Cpu))
            .write_npy(maps.join(format!("{i:06}.npy")))
            .unwrap();
    }
    let o = hnet(&["export-gt", "--split", &split, "--data-path", &root, "--from-npy", arg(&maps)]);
    assert!(o.status.success(), "{}", text(&o));
    let json = dir.path().join("m.json");
    let npy = dir.path().join("disps.npy");
    let o = eval(&split, &root, &["--pred-disps", arg(&npy), "--json", arg(&json)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!((read_json(&json)["abs_rel"].as_f64().unwrap() - 0.45).abs() < 1e-4, "{}", read_json(&json));
    // One map too many, or a missing one, is refused with the folder or the file named.
    Tensor::zeros([4, 4], (Kind::Float, Device::Cpu)).write_npy(maps.join("000003.npy")).unwrap();
    let o = hnet(&["export-gt", "--split", &split, "--data-path", &root, "--from-npy", arg(&maps)]);
    assert!(!o.status.success() && text(&o).contains("holds 4 .npy maps but the split has 3"), "{}", text(&o));
    std::fs::rename(maps.join("000001.npy"), maps.join("extra.npy")).unwrap();
    std::fs::remove_file(maps.join("000003.npy")).unwrap();
    let o = hnet(&["export-gt", "--split", &split, "--data-path", &root, "--from-npy", arg(&maps)]);
    assert!(!o.status.success() && text(&o).contains("000001.npy"), "{}", text(&o));
}

#[test]
fn a_checkpoints_saved_disparities_score_as_the_checkpoint_does() {
    let (dir, split, root) = setup(1.0);
    let run = dir.path().join("run");
    let o = hnet(&backbone_run(&run, "1"));
    assert!(o.status.success(), "{}", text(&o));
    let (saved, a, b) = (dir.path().join("pred.npy"), dir.path().join("a.json"), dir.path().join("b.json"));
    let o = eval(&split, &root, &["--checkpoint", arg(&run), "--save-pred-disps", arg(&saved), "--json", arg(&a)]);
    assert!(o.status.success(), "{}", text(&o));
    // monodepth2's layout: N×H×W at the network's input size, in split order.
    assert_eq!(Tensor::read_npy(&saved).unwrap().size(), vec![3, 64, 96]);
    let o = eval(&split, &root, &["--pred-disps", arg(&saved), "--json", arg(&b)]);
    assert!(o.status.success(), "{}", text(&o));
    for k in ["abs_rel", "sq_rel", "rmse", "a1"] {
        let (x, y) = (read_json(&a)[k].as_f64().unwrap(), read_json(&b)[k].as_f64().unwrap());
        assert!(
            (x - y).abs() <= 1e-6 * x.abs().max(1.0),
            "{k}: {x} from the checkpoint, {y} from its saved disparities"
        );
    }
    // --post-process: the last 5 % of the columns keep the direct estimate, the first ones take
    // the mirrored pair's, which differs.
    let pp = dir.path().join("pp.npy");
    let o = eval(&split, &root, &["--checkpoint", arg(&run), "--post-process", "--save-pred-disps", arg(&pp)]);
    assert!(o.status.success(), "{}", text(&o));
    let (plain, pp) = (Tensor::read_npy(&saved).unwrap(), Tensor::read_npy(&pp).unwrap());
    let cols = |t: &Tensor, from: i64, n: i64| t.narrow(2, from, n);
    let right_side = (cols(&plain, 91, 5) - cols(&pp, 91, 5)).abs().max().double_value(&[]);
    let left_side = (cols(&plain, 0, 5) - cols(&pp, 0, 5)).abs().max().double_value(&[]);
    assert!(
        right_side < 1e-6 && left_side > 1e-6,
        "post-processing changed the right side by {right_side}, the left by {left_side}"
    );
    // Saving needs a checkpoint to predict with.
    let o = eval(&split, &root, &["--pred-disps", arg(&saved), "--save-pred-disps", arg(&saved)]);
    assert!(!o.status.success() && text(&o).contains("--save-pred-disps"), "{}", text(&o));
}

#[test]
fn missing_frames_fail_with_a_list_or_are_skipped() {
    let (dir, split, root) = setup(1.0);
    std::fs::remove_file(
        Path::new(&root).join("2011_09_26/2011_09_26_drive_0002_sync/velodyne_points/data/0000000005.bin"),
    )
    .unwrap();
    let npy = dir.path().join("disps.npy");
    let o = eval(&split, &root, &["--pred-disps", arg(&npy)]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("1 of 3 test frames") && text(&o).contains("velodyne_points/data/0000000005.bin"),
        "{}",
        text(&o)
    );
    let json = dir.path().join("m.json");
    let o = eval(&split, &root, &["--pred-disps", arg(&npy), "--skip-missing", "--json", arg(&json)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("skipped 1 frames"), "{}", text(&o));
    let v = read_json(&json);
    assert_eq!((v["n"].as_u64(), v["skipped"].as_u64()), (Some(2), Some(1)));
    assert!(v["abs_rel"].as_f64().unwrap() < 1e-5);
    // The built-in Eigen split against a tree that lacks almost all of it.
    let o = eval("eigen", &root, &["--pred-disps", arg(&npy)]);
    assert!(!o.status.success() && text(&o).contains("697 of 697 test frames"), "{}", text(&o));
    // export-gt with --skip-missing records the gap; eval then needs --skip-missing too.
    let o = hnet(&["export-gt", "--split", &split, "--data-path", &root, "--skip-missing"]);
    assert!(o.status.success() && text(&o).contains("skipped 1"), "{}", text(&o));
    let o = eval(&split, &root, &["--pred-disps", arg(&npy)]);
    assert!(!o.status.success() && text(&o).contains("records 1 frames as missing"), "{}", text(&o));
}

#[test]
fn bad_inputs_fail_cleanly() {
    let (dir, split, root) = setup(1.0);
    let npy = dir.path().join("disps.npy");
    let out = dir.path().join("m.json");
    let score = |pred: &Path| eval(&split, &root, &["--pred-disps", arg(pred), "--json", arg(&out)]);
    // Wrong count and wrong rank of the .npy.
    let two = dir.path().join("two.npy");
    Tensor::ones([2, 8, 8], (Kind::Float, Device::Cpu)).write_npy(&two).unwrap();
    let o = score(&two);
    assert!(!o.status.success() && text(&o).contains("hold 2 maps") && text(&o).contains("3 frames"), "{}", text(&o));
    let flat = dir.path().join("flat.npy");
    Tensor::ones([3, 8], (Kind::Float, Device::Cpu)).write_npy(&flat).unwrap();
    let o = score(&flat);
    assert!(!o.status.success() && text(&o).contains("N×H×W"), "{}", text(&o));
    assert!(!out.exists(), "no output after a failure");
    // Corrupt velodyne scan.
    let scan = Path::new(&root).join("2011_09_26/2011_09_26_drive_0002_sync/velodyne_points/data/0000000001.bin");
    let good = std::fs::read(&scan).unwrap();
    std::fs::write(&scan, &good[..good.len() - 3]).unwrap();
    let o = score(&npy);
    assert!(
        !o.status.success() && text(&o).contains("0000000001.bin") && text(&o).contains("multiple of 16"),
        "{}",
        text(&o)
    );
    let o = hnet(&["export-gt", "--split", &split, "--data-path", &root]);
    assert!(!o.status.success() && text(&o).contains("multiple of 16"), "{}", text(&o));
    assert!(!Path::new(&root).join("gt_depths_test_files.safetensors").exists());
    std::fs::write(&scan, &good).unwrap();
    // Calibration without a key.
    let calib = Path::new(&root).join("2011_10_03/calib_velo_to_cam.txt");
    let t = std::fs::read_to_string(&calib).unwrap();
    std::fs::write(&calib, t.replace("R: ", "Q: ")).unwrap();
    let o = score(&npy);
    assert!(!o.status.success() && text(&o).contains("2011_10_03/calib_velo_to_cam.txt has no key R"), "{}", text(&o));
    std::fs::write(&calib, t).unwrap();
    assert!(score(&npy).status.success());
    // A missing checkpoint is named; the pairs split wants its own inputs; unknown split.
    let o = eval(&split, &root, &["--checkpoint", "no/such/run"]);
    assert!(!o.status.success() && text(&o).contains("no/such/run"), "{}", text(&o));
    let o = hnet(&["eval", "--split", "pairs", "--pred-disps", "x.npy"]);
    assert!(!o.status.success() && text(&o).contains("--data-path"), "{}", text(&o));
    let o = hnet(&["eval", "--split", "nonsense", "--pred-disps", "x.npy"]);
    assert!(!o.status.success() && text(&o).contains("nonsense"), "{}", text(&o));
}

#[test]
fn cityscapes_eval_from_npy() {
    let dir = tempfile::tempdir().unwrap();
    hnet::data::cityscapes::write_fixture(
        dir.path(),
        "test",
        &[("bonn", "bonn_000001_000019", 12.0), ("mainz", "mainz_000000_000093", 40.0)],
        64,
        32,
    )
    .unwrap();
    // Network disparity for depth D at width 64: d = fx·B / (0.058 · 64 · D), fx scaled to 64 px.
    let fxb = 2262.52 * 64.0 / 2048.0 * 0.209313;
    let maps: Vec<Tensor> = [12.0, 40.0]
        .iter()
        .map(|d| Tensor::full([16, 32], fxb / (0.058 * 64.0 * d), (Kind::Float, Device::Cpu)))
        .collect();
    let npy = dir.path().join("c.npy");
    Tensor::stack(&maps, 0).write_npy(&npy).unwrap();
    let json = dir.path().join("c.json");
    let root = dir.path().display().to_string();
    let o = eval("cityscapes", &root, &["--pred-disps", arg(&npy), "--json", arg(&json)]);
    assert!(o.status.success(), "{}", text(&o));
    let v = read_json(&json);
    // 16-bit disparity quantisation leaves a tiny error.
    assert!(v["abs_rel"].as_f64().unwrap() < 5e-3 && v["a1"].as_f64().unwrap() == 1.0, "{v}");
    assert_eq!(v["n"].as_u64(), Some(2));
}

#[test]
fn a_missing_calibration_file_or_nan_predictions_fail_cleanly() {
    let (dir, split, root) = setup(1.0);
    let out = dir.path().join("m.json");
    let good = dir.path().join("good.npy");
    Tensor::ones([3, 8, 8], (Kind::Float, Device::Cpu)).write_npy(&good).unwrap();
    let score = |pred: &Path| eval(&split, &root, &["--pred-disps", arg(pred), "--json", arg(&out)]);
    let nan = dir.path().join("nan.npy");
    let t = Tensor::ones([3, 8, 8], (Kind::Float, Device::Cpu));
    let _ = t.get(2).get(0).get(0).fill_(f64::NAN);
    t.write_npy(&nan).unwrap();
    let o = score(&nan);
    assert!(
        !o.status.success()
            && text(&o).contains("map 2")
            && text(&o).contains("nan.npy")
            && !text(&o).contains("panicked"),
        "{}",
        text(&o)
    );
    let calib = Path::new(&root).join("2011_09_26/calib_cam_to_cam.txt");
    std::fs::remove_file(&calib).unwrap();
    let o = score(&good);
    assert!(
        !o.status.success() && text(&o).contains("calib_cam_to_cam.txt") && !text(&o).contains("panicked"),
        "{}",
        text(&o)
    );
    assert!(!out.exists(), "no output after a failure");
}
