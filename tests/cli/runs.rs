//! Runs on a folder of pairs, a run stopped by Ctrl-C, a run started from another's weights, and a
//! resumed run that changes its post-processing.
use super::*;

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
