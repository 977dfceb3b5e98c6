//! Bad input fails cleanly: a clear message that names the thing, a non-zero exit, nothing written.
use super::*;

#[test]
fn bad_inputs_fail_cleanly_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (run, pairs) = trained_run(dir.path());
    let out = dir.path().join("never");
    let predict_pair = |l: &Path, r: &Path| predict(arg(&run), arg(l), arg(r), arg(&out), &[]);
    let left = pairs.join("left/000000.png");
    let o = predict_pair(&left, &dir.path().join("missing_right.png"));
    assert!(!o.status.success() && text(&o).contains("missing_right.png"), "{}", text(&o));
    // Mismatched sizes.
    let small = dir.path().join("small.png");
    image::RgbImage::new(40, 30).save(&small).unwrap();
    let o = predict_pair(&left, &small);
    assert!(!o.status.success() && text(&o).contains("small.png") && text(&o).contains("differ"), "{}", text(&o));
    // Corrupt image.
    let corrupt = dir.path().join("corrupt.png");
    std::fs::write(&corrupt, b"\x89PNG\r\n garbage").unwrap();
    let o = predict_pair(&corrupt, &left);
    assert!(!o.status.success() && text(&o).contains("corrupt.png"), "{}", text(&o));
    // A left image without a partner in folder mode.
    std::fs::copy(&left, pairs.join("left/lonely.png")).unwrap();
    let o = predict_pair(&pairs.join("left"), &pairs.join("right"));
    assert!(!o.status.success() && text(&o).contains("lonely.png"), "{}", text(&o));
    assert!(files_in(&out).is_empty(), "nothing may be written on bad input");
    // Missing checkpoint.
    let o = predict("/no/such/run", arg(&left), arg(&left), arg(&out), &[]);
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
fn too_small_training_size_is_rejected_before_any_work() {
    let o = hnet(&["train", "--variant", "hnet", "--height", "32", "--width", "64", "--max-steps", "1"]);
    assert!(!o.status.success() && text(&o).contains("at least 64") && !text(&o).contains("panicked"), "{}", text(&o));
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
    let train_on = |folder: &Path, extra: &[&str]| {
        let data = format!("pairs:{}", folder.display());
        let size = ["--height", "64", "--width", "96", "--no-progress", "--run-dir", arg(&run)];
        hnet(&[&["train", "--variant", "backbone", "--data", &data][..], extra, &size].concat())
    };
    let o = train_on(&empty, &[]);
    let t = text(&o);
    assert!(!o.status.success() && t.contains("empty") && !t.contains("panicked"), "{t}");
    // Every pair broken: a left image without a partner and a corrupt pair.
    let bad = dir.path().join("bad");
    std::fs::create_dir_all(bad.join("left")).unwrap();
    std::fs::create_dir_all(bad.join("right")).unwrap();
    std::fs::write(bad.join("left/a.png"), b"not a png").unwrap();
    std::fs::write(bad.join("right/a.png"), b"not a png either").unwrap();
    std::fs::write(bad.join("left/b.png"), b"alone").unwrap();
    let o = train_on(&bad, &["--skip-bad"]);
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
