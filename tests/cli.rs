//! End-to-end command-line behaviour: `hnet train` writes a run, `hnet predict` writes depth maps
//! a person can open, `hnet eval --split pairs` scores them, and bad input fails cleanly.
mod common;
use common::{arg, backbone_run, hnet, hnet_logged, text};
use std::path::{Path, PathBuf};
use std::process::Command;
use tch::{Device, Kind, Tensor};

fn files_in(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir).map(|r| r.flatten().map(|e| e.path()).collect()).unwrap_or_default()
}

/// A one-step `backbone` run at 64×96 on the synthetic world, and a synthetic folder of pairs.
fn trained_run(dir: &Path) -> (PathBuf, PathBuf) {
    let run = dir.join("run");
    let o = hnet(&backbone_run(&run, "1"));
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("validation"), "{}", text(&o));
    let pairs = dir.join("pairs");
    let o = hnet(&["synth", "--out", arg(&pairs), "--count", "2", "--width", "80", "--height", "48"]);
    assert!(o.status.success(), "{}", text(&o));
    (run, pairs)
}

#[test]
fn train_predict_and_eval_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let (run, pairs) = trained_run(dir.path());
    assert!(run.join("checkpoints/latest").is_file() && run.join("metrics.jsonl").is_file());
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(hnet::checkpoint::resolve(&run).unwrap().join("checkpoint.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(meta["step"], 1);
    assert_eq!(meta["variant"], "backbone");

    // One pair, both views.
    let out = dir.path().join("out");
    let (l, r) = (pairs.join("left/000000.png"), pairs.join("right/000000.png"));
    let o = hnet(&[
        "predict",
        "--checkpoint",
        arg(&run),
        "--left",
        arg(&l),
        "--right",
        arg(&r),
        "--out",
        arg(&out),
        "--both",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    for name in ["000000_depth.png", "000000_depth16.png", "000000_depth.npy", "000000_right_depth.png"] {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    let colour = image::open(out.join("000000_depth.png")).unwrap();
    assert_eq!((colour.width(), colour.height()), (80, 48), "resized back to the input size");
    let depth = Tensor::read_npy(out.join("000000_depth.npy")).unwrap();
    assert_eq!(depth.size(), vec![48, 80]);
    assert!(depth.min().double_value(&[]) > 0.0 && depth.isfinite().all().int64_value(&[]) == 1);
    // depth16 is KITTI's format: round(256 · depth) in 16 bits.
    let depth16 = hnet::image_io::load_png16(&out.join("000000_depth16.png")).unwrap();
    let expected16 = (&depth * 256.0).round().clamp(0.0, 65535.0);
    assert!((depth16 - expected16).abs().max().double_value(&[]) <= 1.0, "depth16 is not round(256·depth)");
    // --both: the right view's depth, from the network's right disparity, is a map of its own.
    let right_depth = Tensor::read_npy(out.join("000000_right_depth.npy")).unwrap();
    assert_eq!(right_depth.size(), vec![48, 80]);
    assert!(right_depth.min().double_value(&[]) > 0.0 && !right_depth.equal(&depth));

    // A Middlebury-style calib.json: depth = fx·B/(d + doffs), --fx overriding the file's fx. The
    // run above used KITTI's convention (fx = 0.58 · 80 px, B = 0.54 m), which gives d back.
    let rig = dir.path().join("rig.json");
    std::fs::write(&rig, r#"{"fx": 100.0, "baseline": 0.2, "doffs": 5.0}"#).unwrap();
    let out_rig = dir.path().join("out_rig");
    let o = hnet(&[
        "predict",
        "--checkpoint",
        arg(&run),
        "--left",
        arg(&l),
        "--right",
        arg(&r),
        "--out",
        arg(&out_rig),
        "--calib",
        arg(&rig),
        "--fx",
        "50",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let disp_px = depth.reciprocal() * (0.58 * 80.0 * 0.54);
    let expected = (disp_px + 5.0).reciprocal() * (50.0 * 0.2);
    let with_rig = Tensor::read_npy(out_rig.join("000000_depth.npy")).unwrap();
    assert!(
        with_rig.allclose(&expected, 1e-4, 1e-6, false),
        "depth with doffs: max error {}",
        (&with_rig - &expected).abs().max().double_value(&[])
    );
    let o = hnet(&[
        "predict",
        "--checkpoint",
        arg(&run),
        "--left",
        arg(&l),
        "--right",
        arg(&r),
        "--out",
        arg(&out_rig),
        "--baseline=-1",
    ]);
    assert!(!o.status.success() && text(&o).contains("--baseline"), "{}", text(&o));

    // Two folders of pairs.
    let out2 = dir.path().join("out2");
    let o = hnet(&[
        "predict",
        "--checkpoint",
        arg(&run),
        "--left",
        arg(&pairs.join("left")),
        "--right",
        arg(&pairs.join("right")),
        "--out",
        arg(&out2),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(files_in(&out2).len(), 6);

    // Ground-truth disparity from the rendered depth: d = fx·B/Z.
    let calib: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(pairs.join("calib.json")).unwrap()).unwrap();
    let fxb = calib["fx"].as_f64().unwrap() * calib["baseline"].as_f64().unwrap();
    let gt = dir.path().join("gt");
    std::fs::create_dir_all(&gt).unwrap();
    for i in 0..2 {
        let raw = hnet::image_io::load_png16(&pairs.join(format!("depth_left/{i:06}.png"))).unwrap() / 256.0;
        let disp = (raw.clamp_min(1e-3).reciprocal() * fxb) * raw.gt(0.0).to_kind(Kind::Float);
        disp.to_kind(Kind::Float).write_npy(gt.join(format!("{i:06}.npy"))).unwrap();
    }
    let json = dir.path().join("pairs.json");
    let o = hnet(&[
        "eval",
        "--split",
        "pairs",
        "--data-path",
        arg(&pairs),
        "--gt-disp-dir",
        arg(&gt),
        "--checkpoint",
        arg(&run),
        "--json",
        arg(&json),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["n"], 2);
    // The same EPE by hand from predict's depth maps of the same pairs: d = fx·B/depth with
    // predict's default rig (fx = 0.58·W, B = 0.54 m), averaged over valid pixels, then images.
    let mut by_hand = 0.0;
    for i in 0..2 {
        let depth = Tensor::read_npy(out2.join(format!("{i:06}_depth.npy"))).unwrap();
        let d = depth.reciprocal() * (0.58 * 80.0 * 0.54);
        let g = Tensor::read_npy(gt.join(format!("{i:06}.npy"))).unwrap();
        let valid = g.gt(0.0);
        by_hand += (d - &g).abs().masked_select(&valid).mean(Kind::Double).double_value(&[]) / 2.0;
    }
    let epe = report["epe"].as_f64().unwrap();
    assert!(epe > 0.0 && (epe - by_hand).abs() < 1e-3 * by_hand, "eval EPE {epe}, by hand {by_hand}");
    assert!(report["depth"]["abs_rel"].as_f64().is_some(), "{report}");
    let _ = Device::Cpu;
}

#[test]
fn bad_inputs_fail_cleanly_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (run, pairs) = trained_run(dir.path());
    let out = dir.path().join("never");
    let predict = |l: &Path, r: &Path| {
        hnet(&["predict", "--checkpoint", arg(&run), "--left", arg(l), "--right", arg(r), "--out", arg(&out)])
    };
    let left = pairs.join("left/000000.png");
    let o = predict(&left, &dir.path().join("missing_right.png"));
    assert!(!o.status.success() && text(&o).contains("missing_right.png"), "{}", text(&o));
    // Mismatched sizes.
    let small = dir.path().join("small.png");
    image::RgbImage::new(40, 30).save(&small).unwrap();
    let o = predict(&left, &small);
    assert!(!o.status.success() && text(&o).contains("small.png") && text(&o).contains("differ"), "{}", text(&o));
    // Corrupt image.
    let corrupt = dir.path().join("corrupt.png");
    std::fs::write(&corrupt, b"\x89PNG\r\n garbage").unwrap();
    let o = predict(&corrupt, &left);
    assert!(!o.status.success() && text(&o).contains("corrupt.png"), "{}", text(&o));
    // A left image without a partner in folder mode.
    std::fs::copy(&left, pairs.join("left/lonely.png")).unwrap();
    let o = predict(&pairs.join("left"), &pairs.join("right"));
    assert!(!o.status.success() && text(&o).contains("lonely.png"), "{}", text(&o));
    assert!(files_in(&out).is_empty(), "nothing may be written on bad input");
    // Missing checkpoint.
    let o = hnet(&[
        "predict",
        "--checkpoint",
        "/no/such/run",
        "--left",
        arg(&left),
        "--right",
        arg(&left),
        "--out",
        arg(&out),
    ]);
    assert!(!o.status.success() && text(&o).contains("/no/such/run"), "{}", text(&o));

    // Bad configs name the key and the file; exit non-zero without a panic.
    let cfg = dir.path().join("bad.json");
    for (body, needle) in [
        (r#"{"variant":"hnet","model":{"sinkhorn_iterations":5}}"#, "sinkhorn_iterations"),
        (r#"{"variant":"hnet","model":{"sinkhorn_iters":-1}}"#, "sinkhorn_iters"),
        (r#"{"variant":"bogus"}"#, "bogus"),
        (r#"{"variant":"hnet","train":{"batch_size":0}}"#, "batch_size"),
        ("{not json", "bad.json"),
    ] {
        std::fs::write(&cfg, body).unwrap();
        let o = hnet(&["train", "--config", arg(&cfg), "--run-dir", arg(&dir.path().join("r"))]);
        assert!(
            !o.status.success() && text(&o).contains(needle) && text(&o).contains("bad.json"),
            "{body}: {}",
            text(&o)
        );
        assert!(!text(&o).contains("panicked"));
    }
    let o = hnet(&["train", "--data", "nowhere:/x", "--max-steps", "1"]);
    assert!(!o.status.success() && text(&o).contains("nowhere"), "{}", text(&o));
    // Variants are a closed set: a typo is refused before any work, and --help lists them.
    let o = hnet(&["train", "--variant", "hnet-pln", "--max-steps", "1"]);
    assert!(!o.status.success() && text(&o).contains("hnet-pln") && text(&o).contains("hnet-plan"), "{}", text(&o));
    let help = text(&hnet(&["bench", "--help"]));
    assert!(["backbone", "se-sd-ot-mnl", "hnet-plan"].iter().all(|v| help.contains(v)), "{help}");
    assert!(!dir.path().join("r").exists(), "no run folder for a rejected config");
}

#[test]
fn trains_on_a_folder_of_pairs_and_lists_bad_ones() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = dir.path().join("rig");
    assert!(hnet(&["synth", "--out", arg(&pairs), "--count", "3", "--width", "80", "--height", "48"]).status.success());
    let data = format!("pairs:{}", pairs.display());
    let runs = std::cell::Cell::new(0);
    let train = |extra: &[&str]| {
        // A run folder each: a fresh run may not start where another left its checkpoints.
        runs.set(runs.get() + 1);
        let run = dir.path().join(format!("run{}", runs.get()));
        let mut a = backbone_run(&run, "1");
        a.extend_from_slice(&["--data", &data]);
        a.extend_from_slice(extra);
        hnet(&a)
    };
    let o = train(&[]);
    assert!(o.status.success(), "{}", text(&o));
    std::fs::copy(pairs.join("left/000000.png"), pairs.join("left/lonely.png")).unwrap();
    let o = train(&[]);
    assert!(!o.status.success() && text(&o).contains("1 bad pair(s)") && text(&o).contains("lonely"), "{}", text(&o));
    let o = train(&["--skip-bad"]);
    // The good pairs train; the one without a partner is counted and named, not used.
    assert!(
        o.status.success()
            && text(&o).contains("skipping 1 bad pair(s)")
            && text(&o).contains("lonely.png has no partner"),
        "{}",
        text(&o)
    );
}

#[test]
fn too_small_training_size_is_rejected_before_any_work() {
    let o = hnet(&["train", "--variant", "hnet", "--height", "32", "--width", "64", "--max-steps", "1"]);
    assert!(!o.status.success() && text(&o).contains("at least 64") && !text(&o).contains("panicked"), "{}", text(&o));
}

#[test]
fn ctrl_c_saves_a_checkpoint_and_exits_130() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hnet"))
        .args(backbone_run(&run, "100000"))
        .env("HNET_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let log = run.join("metrics.jsonl");
    let start = std::time::Instant::now();
    let steps_logged =
        || std::fs::read_to_string(&log).map_or(0, |t| t.lines().filter(|l| l.contains("\"loss\"")).count());
    while steps_logged() < 3 {
        assert!(start.elapsed().as_secs() < 120, "training never started");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert!(Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap().success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let ckpt = hnet::checkpoint::resolve(&run).unwrap();
    let meta = hnet::checkpoint::load_meta(&ckpt).unwrap();
    assert!(meta.step >= 3, "the interrupt checkpoint holds the steps taken: {}", meta.step);
    assert!(hnet::inference::load_model(&run, tch::Device::Cpu).is_ok());
}

#[test]
fn diagnose_scores_the_plans_and_tells_stereo_from_a_monocular_prior() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("d.json");
    // `hnet diagnose --from-scratch` of `variant` at 96×64 on `count` pairs; its JSON report.
    let diagnose = |variant: &str, count: &str, more: &[&str]| -> serde_json::Value {
        let size = ["--width", "96", "--height", "64", "--count", count];
        let args = [&["diagnose", "--from-scratch", "--variant", variant][..], &size, more, &["--json", arg(&json)]];
        let o = hnet(&args.concat());
        assert!(o.status.success(), "{}", text(&o));
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
    };
    // 2 px: at 96 wide the scenes' disparities reach about 10 px, and the shift back is read
    // where the network sees at least twice the shift.
    let report = diagnose("hnet-plan", "2", &["--shift", "2"]);
    let blocks = report["blocks"].as_array().unwrap();
    assert_eq!(blocks.len(), 3, "hnet-plan has three encoder MEA blocks: {blocks:?}");
    for b in blocks {
        assert!(b["pixels"].as_u64().unwrap() > 0, "{b}");
        for k in ["peak_within_1px", "output_within_1px", "output_agrees_with_peak", "output_within_1_image_px"] {
            let v = b[k].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{k} = {v}");
        }
    }
    // A fresh band-limited plan already finds most matches at 1/8 on textured synthetic scenes.
    assert!(blocks[0]["peak_within_1px"].as_f64().unwrap() > 0.5, "{}", blocks[0]);
    // ... and it is a matcher: with right = left its disparity collapses, and a right image
    // shifted either way moves it by about the shift.
    let cross = &report["cross_view"];
    assert!(cross["same_view_drop"].as_f64().unwrap() > 0.7, "{cross}");
    assert!(cross["shift_response_px"].as_f64().unwrap() > 1.5, "{cross}");
    assert!(cross["shift_back_response_px"].as_f64().unwrap() < -1.5, "{cross}");
    assert_eq!(cross["shift_back_pairs"], cross["pairs"], "{cross}");
    // The post-processing started from the true disparity, scored beside the full inference.
    let floor = &report["post_floor"];
    assert_eq!(floor["pairs"].as_u64(), Some(2), "{floor}");
    for k in ["from_truth", "full_inference"] {
        let abs_rel = floor[k]["abs_rel"].as_f64().unwrap();
        assert!((0.0..1.0).contains(&abs_rel), "{k}: {floor}");
    }
    // With --network-only nothing post-processes, so there is no floor to report.
    let report = diagnose("hnet-plan", "1", &["--network-only"]);
    assert!(report["post_floor"].is_null(), "{report}");
    // The backbone sees one view: no probe moves it at all.
    let report = diagnose("backbone", "1", &[]);
    assert_eq!(report["cross_view"]["same_view_drop"].as_f64(), Some(0.0), "{report}");
    assert_eq!(report["cross_view"]["shift_response_px"].as_f64(), Some(0.0), "{report}");
    // A fresh backbone reads under 2 px everywhere at this size, so no pixel is far enough for
    // the shift back: it says so rather than report a 0 that would look monocular.
    assert!(report["cross_view"]["shift_back_response_px"].is_null(), "{report}");
    assert_eq!(report["cross_view"]["shift_back_pairs"].as_u64(), Some(0), "{report}");
    assert!(report["blocks"].as_array().unwrap().is_empty());
    assert!(report["post_floor"].is_null(), "{report}");
}

#[test]
fn a_size_that_cannot_fit_in_memory_is_refused_with_the_number() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("huge");
    let o = hnet(&[
        "train",
        "--variant",
        "se-sd-ot-mnl",
        "--height",
        "2048",
        "--width",
        "4096",
        "--batch-size",
        "1",
        "--no-progress",
        "--run-dir",
        arg(&run),
    ]);
    let t = text(&o);
    assert!(!o.status.success() && t.contains("GiB") && t.contains("4096×2048") && !t.contains("panicked"), "{t}");
    assert!(!run.exists(), "a refused run must not leave a folder");
    let o = hnet(&["bench", "--variant", "se-sd-ot-mnl", "--height", "2048", "--width", "4096", "--batch", "1"]);
    assert!(!o.status.success() && text(&o).contains("GiB"), "{}", text(&o));
}

#[test]
fn empty_or_all_bad_pair_folders_and_non_utf8_paths_are_clear_errors() {
    use std::os::unix::ffi::OsStrExt;
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(empty.join("left")).unwrap();
    std::fs::create_dir_all(empty.join("right")).unwrap();
    let run = dir.path().join("run");
    let data = format!("pairs:{}", empty.display());
    let o = hnet(&[
        "train",
        "--variant",
        "backbone",
        "--data",
        &data,
        "--height",
        "64",
        "--width",
        "96",
        "--no-progress",
        "--run-dir",
        arg(&run),
    ]);
    let t = text(&o);
    assert!(!o.status.success() && t.contains("empty") && !t.contains("panicked"), "{t}");
    // Every pair broken: a left image without a partner and a corrupt pair.
    let bad = dir.path().join("bad");
    std::fs::create_dir_all(bad.join("left")).unwrap();
    std::fs::create_dir_all(bad.join("right")).unwrap();
    std::fs::write(bad.join("left/a.png"), b"not a png").unwrap();
    std::fs::write(bad.join("right/a.png"), b"not a png either").unwrap();
    std::fs::write(bad.join("left/b.png"), b"alone").unwrap();
    let data = format!("pairs:{}", bad.display());
    let o = hnet(&[
        "train",
        "--variant",
        "backbone",
        "--data",
        &data,
        "--skip-bad",
        "--height",
        "64",
        "--width",
        "96",
        "--no-progress",
        "--run-dir",
        arg(&run),
    ]);
    let t = text(&o);
    assert!(!o.status.success() && t.contains("a.png") && !t.contains("panicked"), "{t}");
    // A file name that is not UTF-8.
    let odd = dir.path().join(std::ffi::OsStr::from_bytes(b"l\xffeft.png"));
    std::fs::write(&odd, b"not a png").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_hnet"))
        .args(["adapt", "--from-scratch", "--steps", "1", "--left"])
        .arg(&odd)
        .arg("--right")
        .arg(&odd)
        .arg("--out")
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    let t = text(&o);
    assert!(!o.status.success() && t.contains("eft.png") && !t.contains("panicked"), "{t}");
}

/// abs_rel of a predicted depth map against a synthetic ground truth (KITTI's 16-bit PNG, /256).
fn abs_rel(pred: &Path, gt: &Path) -> f64 {
    let p = Tensor::read_npy(pred).unwrap();
    let g = hnet::image_io::load_png16(gt).unwrap() / 256.0;
    assert_eq!(p.size(), g.size(), "the prediction has the ground truth's size");
    let valid = g.gt(1e-3).logical_and(&g.lt(80.0));
    let (p, g) = (p.masked_select(&valid), g.masked_select(&valid));
    ((p.clamp(1e-3, 80.0) - &g).abs() / &g).mean(Kind::Float).double_value(&[])
}

#[test]
fn predict_runs_at_the_pairs_own_size_and_beats_the_squashed_prediction() {
    let dir = tempfile::tempdir().unwrap();
    // A fresh hnet-plan (a stereo matcher before any training) saved at 320×96.
    let cfg = dir.path().join("plan.json");
    std::fs::write(
        &cfg,
        r#"{"variant": "hnet-plan", "train": {"height": 96, "width": 320, "synthetic_train": 2, "synthetic_val": 1}}"#,
    )
    .unwrap();
    let run = dir.path().join("run");
    let o = hnet(&["train", "--config", arg(&cfg), "--max-steps", "0", "--no-progress", "--run-dir", arg(&run)]);
    assert!(o.status.success(), "{}", text(&o));
    // One 640×480 pair: 4:3 at five times the rows the checkpoint was trained on.
    let pairs = dir.path().join("pairs");
    let o = hnet(&["synth", "--out", arg(&pairs), "--count", "1", "--width", "640", "--height", "480", "--seed", "31"]);
    assert!(o.status.success(), "{}", text(&o));
    let calib: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(pairs.join("calib.json")).unwrap()).unwrap();
    let (fx, baseline) = (calib["fx"].to_string(), calib["baseline"].to_string());
    let score = |size: &str| {
        let out = dir.path().join(format!("out-{size}"));
        let o = hnet(&[
            "predict",
            "--checkpoint",
            arg(&run),
            "--left",
            arg(&pairs.join("left/000000.png")),
            "--right",
            arg(&pairs.join("right/000000.png")),
            "--out",
            arg(&out),
            "--fx",
            &fx,
            "--baseline",
            &baseline,
            "--size",
            size,
        ]);
        assert!(o.status.success(), "--size {size}: {}", text(&o));
        abs_rel(&out.join("000000_depth.npy"), &pairs.join("depth_left/000000.png"))
    };
    let (native, squashed) = (score("native"), score("train"));
    assert!(native < squashed, "native abs_rel {native:.4} is not below the squashed prediction's {squashed:.4}");
    let o = hnet(&[
        "predict",
        "--checkpoint",
        arg(&run),
        "--left",
        "x.png",
        "--right",
        "y.png",
        "--out",
        "o",
        "--size",
        "12x9000",
    ]);
    assert!(!o.status.success() && text(&o).contains("--size") && !text(&o).contains("panicked"), "{}", text(&o));
}

#[test]
fn a_run_starts_from_another_run_s_weights_with_a_fresh_step_count() {
    let dir = tempfile::tempdir().unwrap();
    let (run, _) = trained_run(dir.path());
    let next = dir.path().join("next");
    let mut args = vec!["train", "--variant", "backbone", "--height", "64", "--width", "96", "--batch-size", "1"];
    args.extend(["--max-steps", "0", "--no-progress", "--run-dir", arg(&next)]);
    let o = hnet_logged(&[&args[..], &["--init-from", arg(&run)]].concat());
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("tensors copied"), "{}", text(&o));
    let load = |run: &Path| {
        let file = hnet::checkpoint::resolve(run).unwrap().join("model.safetensors");
        Tensor::read_safetensors(file).unwrap().into_iter().collect::<std::collections::HashMap<_, _>>()
    };
    let (a, b) = (load(&run), load(&next));
    assert_eq!(a.len(), b.len());
    assert!(a.iter().all(|(name, t)| t.equal(&b[name])), "weights differ from the run started from");
    let meta = std::fs::read_to_string(hnet::checkpoint::resolve(&next).unwrap().join("checkpoint.json")).unwrap();
    assert_eq!(serde_json::from_str::<serde_json::Value>(&meta).unwrap()["step"], 0);

    let (missing, other) = (dir.path().join("no-such-run"), dir.path().join("other"));
    args.pop();
    args.push(arg(&other));
    let o = hnet(&[&args[..], &["--init-from", arg(&missing)]].concat());
    assert!(!o.status.success() && text(&o).contains("no-such-run"), "{}", text(&o));
    assert!(!text(&o).contains("panicked") && !other.join("checkpoints").exists(), "{}", text(&o));
}

#[test]
fn a_resumed_run_may_change_its_post_processing_but_not_its_network() {
    let dir = tempfile::tempdir().unwrap();
    let config = |name: &str, model: &str| {
        let path = dir.path().join(name);
        let train = r#""height": 96, "width": 320, "synthetic_train": 2, "synthetic_val": 1"#;
        std::fs::write(&path, format!(r#"{{"variant": "hnet-plan", "train": {{{train}}}, "model": {{{model}}}}}"#))
            .unwrap();
        path
    };
    let run = dir.path().join("run");
    let train = |cfg: &Path, resume: bool| {
        let run = arg(&run);
        let start = if resume { ["--resume", run] } else { ["--run-dir", run] };
        hnet_logged(&[&["train", "--config", arg(cfg), "--max-steps", "0", "--no-progress"], &start[..]].concat())
    };
    let o = train(&config("plan.json", ""), false);
    assert!(o.status.success(), "{}", text(&o));
    // The texture gate and the median have no weights: they may change, and the log says so.
    let o = train(&config("gated.json", r#""window_min_texture": 0.005, "median_filter": 3"#), true);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("resume: model.window_min_texture 0.0 → 0.005"), "{}", text(&o));
    assert!(text(&o).contains("resume: model.median_filter 5 → 3"), "{}", text(&o));
    // Attention of another width is another network.
    let o = train(&config("wider.json", r#""attention_reduction": 4"#), true);
    assert!(!o.status.success() && text(&o).contains("model config differs"), "{}", text(&o));
    assert!(!text(&o).contains("panicked"), "{}", text(&o));
}
