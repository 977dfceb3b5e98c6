//! Test-time adaptation on one textured synthetic pair lowers its photometric loss and its
//! disparity error, and the attention picture's peak at the first encoder attention level lands
//! near the true match.
mod common;
use common::{arg, hnet, hnet_logged, text, true_disparity};
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor};

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// One synthetic pair (seed 7) of `width`×`height` in `dir/pair`, and its left view's true
/// disparity in pixels, also written to `dir/gt.npy`: (left, right, that file, the disparity).
fn pair_with_truth(dir: &Path, width: i64, height: i64) -> (PathBuf, PathBuf, PathBuf, Tensor) {
    let pair = dir.join("pair");
    let (w, h) = (width.to_string(), height.to_string());
    let o = hnet(&["synth", "--out", arg(&pair), "--count", "1", "--seed", "7", "--width", &w, "--height", &h]);
    assert!(o.status.success(), "{}", text(&o));
    let gt = true_disparity(&pair, 0);
    let gt_path = dir.join("gt.npy");
    gt.write_npy(&gt_path).unwrap();
    (pair.join("left/000000.png"), pair.join("right/000000.png"), gt_path, gt)
}

#[test]
fn adaptation_improves_the_pair_and_attention_finds_the_match() {
    let dir = tempfile::tempdir().unwrap();
    let (l, r, gt_path, gt) = pair_with_truth(dir.path(), 128, 64);
    let run = dir.path().join("adapted");
    let o = hnet_logged(&[
        "adapt",
        "--from-scratch",
        "--variant",
        "hnet",
        "--left",
        arg(&l),
        "--right",
        arg(&r),
        "--steps",
        "30",
        "--crop-height",
        "64",
        "--crop-width",
        "96",
        "--gt-disp-file",
        arg(&gt_path),
        "--out",
        arg(&run),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    // Off a terminal, progress comes as log lines: every third step of 30, and the last.
    let progress = text(&o).lines().filter(|l| l.contains("adapting") && l.contains("/30 steps")).count();
    assert_eq!(progress, 10, "{}", text(&o));
    let m = json(&run.join("adapt_metrics.json"));
    let (pb, pa) = (m["photometric_before"].as_f64().unwrap(), m["photometric_after"].as_f64().unwrap());
    assert!(pa < 0.8 * pb, "photometric loss {pb} -> {pa}");
    let (eb, ea) = (m["before"]["epe"].as_f64().unwrap(), m["after"]["epe"].as_f64().unwrap());
    assert!(ea < 0.7 * eb, "EPE {eb} -> {ea}");
    assert!(run.join("000000_depth.png").is_file());

    // Attention at textured road pixels: the first encoder level's peak near x − d.
    let mut near = 0;
    let pixels = [(30, 55), (50, 58), (64, 58), (80, 50), (100, 55), (110, 60), (40, 45), (70, 40)];
    for (x, y) in pixels {
        let out = dir.path().join(format!("att_{x}_{y}"));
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
            "--attention",
            &format!("{x},{y}"),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        assert!(out.join("000000_attention.png").is_file());
        let levels = json(&out.join("000000_attention.json"))["levels"].clone();
        assert_eq!(levels.as_array().unwrap().len(), 6, "three encoder and three decoder blocks");
        let first = &levels[0];
        assert!(first["place"].as_str().unwrap().starts_with("encoder level 2"));
        let sum: f64 = first["weights"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).sum();
        assert!((sum - 1.0).abs() < 1e-3);
        let truth = x as f64 - gt.double_value(&[y, x]);
        if (first["peak_x"].as_f64().unwrap() - truth).abs() <= 6.0 {
            near += 1;
        }
    }
    assert!(near >= 6, "only {near} of {} attention peaks within 6 px of the true match", pixels.len());
}

#[test]
fn adapt_rejects_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let pair = dir.path().join("pair");
    assert!(hnet(&["synth", "--out", arg(&pair), "--count", "1", "--width", "64", "--height", "32"]).status.success());
    let (l, r) = (pair.join("left/000000.png"), pair.join("right/000000.png"));
    let out = dir.path().join("out");
    let small = dir.path().join("small.png");
    image::RgbImage::new(40, 32).save(&small).unwrap();
    let run = |extra: &[&str]| {
        let mut a = vec!["adapt", "--out", arg(&out), "--steps", "1"];
        a.extend_from_slice(extra);
        hnet(&a)
    };
    let o = run(&["--from-scratch", "--left", arg(&l), "--right", arg(&small)]);
    assert!(!o.status.success() && text(&o).contains("small.png"), "{}", text(&o));
    let o = run(&["--from-scratch", "--left", arg(&l), "--right", arg(&r), "--gt-disp", "/no/gt.pfm"]);
    assert!(!o.status.success() && text(&o).contains("/no/gt.pfm"), "{}", text(&o));
    let wrong = dir.path().join("wrong.npy");
    tch::Tensor::zeros([8, 8], (Kind::Float, tch::Device::Cpu)).write_npy(&wrong).unwrap();
    let o = run(&["--from-scratch", "--left", arg(&l), "--right", arg(&r), "--gt-disp", arg(&wrong)]);
    assert!(!o.status.success() && text(&o).contains("wrong.npy"), "{}", text(&o));
    let o = run(&["--left", arg(&l), "--right", arg(&r)]);
    assert!(!o.status.success() && text(&o).contains("--checkpoint"), "{}", text(&o));
    assert!(!out.exists(), "nothing written on bad input");
}

/// `adapt --from-scratch --config`: the fresh network and the loss are the config's, a network
/// with post-processing is scored alone too, before and after, and the band keeps its width in
/// the pair's pixels on crops narrower than the pair.
#[test]
fn adapt_from_a_config_scores_the_network_alone_too() {
    let dir = tempfile::tempdir().unwrap();
    let (l, r, gt_path, _) = pair_with_truth(dir.path(), 96, 64);
    let cfg = dir.path().join("cfg.json");
    std::fs::write(&cfg, r#"{"variant": "hnet-plan", "train": {"proxy_weight": 0.5, "lr_consistency": 0.1}}"#).unwrap();
    let run = dir.path().join("adapted");
    let adapt_from = |start: &[&str], out: &Path| {
        let mut args = vec!["adapt"];
        args.extend_from_slice(start);
        args.extend_from_slice(&[
            "--left",
            arg(&l),
            "--right",
            arg(&r),
            "--steps",
            "2",
            "--crop-height",
            "64",
            "--crop-width",
            "64",
            "--gt-disp-file",
            arg(&gt_path),
            "--out",
            arg(out),
        ]);
        hnet_logged(&args)
    };
    let adapt = |cfg: &Path, out: &Path| adapt_from(&["--from-scratch", "--config", arg(cfg)], out);
    let o = adapt(&cfg, &run);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("network alone, after"), "{}", text(&o));
    let m = json(&run.join("adapt_metrics.json"));
    for key in ["before", "after", "before_network_only", "after_network_only"] {
        assert!(m[key]["bad3"].as_f64().is_some(), "{key} missing: {m}");
    }
    // Untrained, the post-processing is what matches: the network alone reads otherwise.
    assert_ne!(m["before"]["epe"], m["before_network_only"]["epe"], "{m}");
    let saved = json(&run.join("checkpoints/step-00000002/checkpoint.json"));
    assert_eq!(saved["config"]["train"]["proxy_weight"].as_f64(), Some(0.5), "{saved}");
    assert_eq!(saved["config"]["train"]["lr_consistency"].as_f64(), Some(0.1), "{saved}");
    // The preset's band, 0.2 of a 64-px crop, is 0.2 · 64 / 96 of the 96-px pair; adapting that
    // checkpoint again on the same crops trains it with 0.2 of a crop and keeps it.
    let band = |run: &Path| {
        json(&run.join("checkpoints/step-00000002/checkpoint.json"))["config"]["model"]["disparity_band"]
            .as_f64()
            .unwrap()
    };
    assert!((band(&run) - 0.2 * 64.0 / 96.0).abs() < 1e-9, "{saved}");
    let again = dir.path().join("again");
    let o = adapt_from(&["--checkpoint", arg(&run)], &again);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("band: 13 px, model.disparity_band 0.1333 of the pair, 0.2000 of a crop"),
        "{}",
        text(&o)
    );
    assert!((band(&again) - band(&run)).abs() < 1e-12);

    // A bad key in the config is named, and nothing is written.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, r#"{"variant": "hnet-plan", "train": {"proxy_wieght": 0.5}}"#).unwrap();
    let out = dir.path().join("never");
    let o = adapt(&bad, &out);
    assert!(!o.status.success() && text(&o).contains("proxy_wieght"), "{}", text(&o));
    assert!(!out.exists());
    // --config is for a fresh network only.
    let o = hnet(&["adapt", "--checkpoint", arg(&run), "--config", arg(&cfg)]);
    assert!(!o.status.success() && text(&o).contains("--config"), "{}", text(&o));
}
