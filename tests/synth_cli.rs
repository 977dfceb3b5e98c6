//! End-to-end tests of `hnet synth`: the folder-of-pairs layout, determinism, and clear errors.
use std::path::Path;
use std::process::Command;

fn hnet(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hnet")).args(args).output().expect("hnet runs")
}

fn synth(out: &Path, seed: &str) -> std::process::Output {
    hnet(&["synth", "--out", out.to_str().unwrap(), "--count", "3", "--seed", seed, "--width", "64", "--height", "32"])
}

#[test]
fn synth_writes_pairs_depths_and_calibration_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
    for (out, seed) in [(&a, "5"), (&b, "5"), (&c, "6")] {
        let run = synth(out, seed);
        assert!(run.status.success(), "hnet synth failed: {}", String::from_utf8_lossy(&run.stderr));
    }
    for sub in ["left", "right", "depth_left", "depth_right"] {
        let mut names: Vec<String> = std::fs::read_dir(a.join(sub))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["000000.png", "000001.png", "000002.png"], "files in {sub}");
    }
    let left = image::open(a.join("left/000002.png")).unwrap();
    assert_eq!((left.width(), left.height()), (64, 32));
    assert!(matches!(left.color(), image::ColorType::Rgb8), "left is {:?}", left.color());
    let depth = image::open(a.join("depth_right/000000.png")).unwrap();
    assert!(matches!(depth.color(), image::ColorType::L16), "depth is {:?}", depth.color());
    let d = depth.to_luma16();
    // Depth x 256: the bottom row is ground or a car, nearer than 30 m; some pixels are valid.
    let bottom_max = (0..64).map(|x| d.get_pixel(x, 31)[0]).max().unwrap();
    assert!(bottom_max > 0 && (bottom_max as f64) < 30.0 * 256.0, "bottom row depth x256 = {bottom_max}");

    let calib: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("calib.json")).unwrap()).unwrap();
    for key in ["fx", "fy", "cx", "cy", "baseline", "width", "height"] {
        assert!(calib.get(key).is_some(), "calib.json lacks {key}: {calib}");
    }
    assert!((calib["fx"].as_f64().unwrap() - 721.5377 * 64.0 / 1242.0).abs() < 1e-6);
    assert_eq!(calib["baseline"].as_f64().unwrap(), 0.54);
    assert_eq!((calib["width"].as_i64().unwrap(), calib["height"].as_i64().unwrap()), (64, 32));

    let bytes = |root: &Path, rel: &str| std::fs::read(root.join(rel)).unwrap();
    for rel in ["left/000001.png", "right/000001.png", "depth_left/000001.png"] {
        assert_eq!(bytes(&a, rel), bytes(&b, rel), "{rel} differs between two runs with seed 5");
        assert_ne!(bytes(&a, rel), bytes(&c, rel), "{rel} is the same for seeds 5 and 6");
    }
}

#[test]
fn synth_rejects_bad_arguments_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out_s = out.to_str().unwrap();

    let zero = hnet(&["synth", "--out", out_s, "--count", "0"]);
    assert!(!zero.status.success());
    assert!(String::from_utf8_lossy(&zero.stderr).contains("count"), "{}", String::from_utf8_lossy(&zero.stderr));
    assert!(!out.exists(), "nothing may be written for a bad count");

    let tiny = hnet(&["synth", "--out", out_s, "--count", "1", "--width", "16"]);
    assert!(!tiny.status.success());
    assert!(String::from_utf8_lossy(&tiny.stderr).contains("at least 32"), "{}", String::from_utf8_lossy(&tiny.stderr));

    // An output folder below a regular file cannot be created; the error names the path.
    let file = dir.path().join("not_a_folder");
    std::fs::write(&file, b"x").unwrap();
    let blocked = file.join("out");
    let run = hnet(&["synth", "--out", blocked.to_str().unwrap(), "--count", "1"]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("not_a_folder") && err.starts_with("error:"), "{err}");

    let missing = hnet(&["synth", "--count", "1"]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("--out"));

    let help = hnet(&["synth", "--help"]);
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(help.status.success() && text.contains("depth_left") && text.contains("calib.json"), "{text}");
}

#[test]
fn logs_to_a_pipe_carry_no_colour_codes() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hnet"))
        .args([
            "synth",
            "--out",
            dir.path().join("p").to_str().unwrap(),
            "--count",
            "1",
            "--width",
            "64",
            "--height",
            "32",
        ])
        .env("HNET_LOG", "info")
        .output()
        .expect("hnet runs");
    assert!(out.status.success());
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("INFO"), "expected an info line on stderr, got {log:?}");
    assert!(!log.contains('\u{1b}'), "escape codes in a piped log: {log:?}");
}

#[test]
fn quiet_hides_info_and_device_cuda_without_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_hnet")).args(args).env_remove("HNET_LOG").output().expect("hnet runs")
    };
    let out_dir = dir.path().join("p");
    let quiet =
        run(&["-q", "synth", "--out", out_dir.to_str().unwrap(), "--count", "1", "--width", "64", "--height", "32"]);
    assert!(quiet.status.success() && out_dir.join("calib.json").is_file());
    assert!(!String::from_utf8_lossy(&quiet.stderr).contains("INFO"), "{}", String::from_utf8_lossy(&quiet.stderr));
    if !tch::Cuda::is_available() {
        let o = run(&["--device", "cuda", "params"]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains("--device cuda") && !err.contains("panicked"), "{err}");
    }
    assert!(run(&["--device", "cpu", "params"]).status.success());
}

#[test]
fn json_means_the_same_in_every_subcommand() {
    // `--json FILE`: the text on standard output and the JSON in FILE; `--json` alone: the JSON
    // on standard output instead of the text.
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| Command::new(env!("CARGO_BIN_EXE_hnet")).args(args).output().expect("hnet runs");
    let file = dir.path().join("params.json");
    let o = run(&["params", "--json", file.to_str().unwrap()]);
    assert!(
        o.status.success() && String::from_utf8_lossy(&o.stdout).contains("Tab. 3"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let in_file: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    let o = run(&["params", "--json"]);
    let on_stdout: serde_json::Value = serde_json::from_slice(&o.stdout).expect("only JSON on standard output");
    assert!(
        o.status.success() && in_file == on_stdout && on_stdout.as_array().is_some_and(|a| !a.is_empty()),
        "{on_stdout}"
    );
}

#[test]
fn bench_profiles_the_step_and_the_inference_by_component() {
    let o = Command::new(env!("CARGO_BIN_EXE_hnet"))
        .args([
            "--threads",
            "1",
            "bench",
            "--variant",
            "hnet-plan",
            "--height",
            "64",
            "--width",
            "64",
            "--batch",
            "1",
            "--reps",
            "1",
            "--warmup",
            "0",
            "--profile",
            "--json",
        ])
        .output()
        .expect("hnet runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).expect("only JSON on standard output");
    let (step, infer) = (&report["profile_s"], &report["infer_profile_s"]);
    for name in ["encoder", "attention", "decoder", "loss", "backward", "optimiser"] {
        assert!(step[name].as_f64().is_some_and(|s| s > 0.0), "step section {name}: {report}");
    }
    // Propagation and the left-right check run at inference only; backward never does.
    for name in ["encoder", "decoder", "propagation", "left-right check"] {
        assert!(infer[name].as_f64().is_some_and(|s| s > 0.0), "inference section {name}: {report}");
    }
    assert!(infer.get("backward").is_none() && infer.get("loss").is_none(), "{report}");
    assert!(step["left-right check"].is_null(), "the check is inference-only: {report}");
}
