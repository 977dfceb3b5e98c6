//! Train, predict, eval and diagnose on the synthetic world, and predictions at a pair's own size.
use super::*;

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
    let o = predict(arg(&run), arg(&l), arg(&r), arg(&out), &["--both"]);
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
    let o = predict(arg(&run), arg(&l), arg(&r), arg(&out_rig), &["--calib", arg(&rig), "--fx", "50"]);
    assert!(o.status.success(), "{}", text(&o));
    let disp_px = depth.reciprocal() * (0.58 * 80.0 * 0.54);
    let expected = (disp_px + 5.0).reciprocal() * (50.0 * 0.2);
    let with_rig = Tensor::read_npy(out_rig.join("000000_depth.npy")).unwrap();
    assert!(
        with_rig.allclose(&expected, 1e-4, 1e-6, false),
        "depth with doffs: max error {}",
        (&with_rig - &expected).abs().max().double_value(&[])
    );
    let o = predict(arg(&run), arg(&l), arg(&r), arg(&out_rig), &["--baseline=-1"]);
    assert!(!o.status.success() && text(&o).contains("--baseline"), "{}", text(&o));

    // Two folders of pairs.
    let out2 = dir.path().join("out2");
    let o = predict(arg(&run), arg(&pairs.join("left")), arg(&pairs.join("right")), arg(&out2), &[]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(files_in(&out2).len(), 6);

    // Ground-truth disparity from the rendered depth: d = fx·B/Z.
    let gt = dir.path().join("gt");
    std::fs::create_dir_all(&gt).unwrap();
    for i in 0..2 {
        true_disparity(&pairs, i).write_npy(gt.join(format!("{i:06}.npy"))).unwrap();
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
        let o = predict(
            arg(&run),
            arg(&pairs.join("left/000000.png")),
            arg(&pairs.join("right/000000.png")),
            arg(&out),
            &["--fx", &fx, "--baseline", &baseline, "--size", size],
        );
        assert!(o.status.success(), "--size {size}: {}", text(&o));
        abs_rel(&out.join("000000_depth.npy"), &pairs.join("depth_left/000000.png"))
    };
    let (native, squashed) = (score("native"), score("train"));
    assert!(native < squashed, "native abs_rel {native:.4} is not below the squashed prediction's {squashed:.4}");
    let o = predict(arg(&run), "x.png", "y.png", "o", &["--size", "12x9000"]);
    assert!(!o.status.success() && text(&o).contains("--size") && !text(&o).contains("panicked"), "{}", text(&o));
}
