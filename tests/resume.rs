//! Crash safety (issue 10): `hnet train` killed with SIGKILL at arbitrary moments and resumed
//! each time ends with the same weights as an unbroken run, and a resume keeps the flags given.
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tch::Tensor;

const STEPS: i64 = 8;

fn config(dir: &Path) -> PathBuf {
    let p = dir.join("tiny.json");
    let json = r#"{"variant": "backbone", "train": {"height": 64, "width": 96, "batch_size": 1, "epochs": 2,
        "steps_per_epoch": 4, "lr": 0.001, "synthetic_train": 6, "synthetic_val": 1, "checkpoint_every": 1, "seed": 7}}"#;
    std::fs::write(&p, json).unwrap();
    p
}

fn train(cfg: &Path, run: &Path, resume: bool) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hnet"));
    c.args(["--threads", "1", "train", "--no-progress", "--run-dir"]).arg(run);
    if resume {
        c.arg("--resume").arg(run);
    } else {
        c.arg("--config").arg(cfg);
    }
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c
}

fn weights(run: &Path) -> HashMap<String, Tensor> {
    let file = run.join("checkpoints").join(format!("step-{STEPS:08}")).join("model.safetensors");
    Tensor::read_safetensors(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display())).into_iter().collect()
}

fn has_complete_checkpoint(run: &Path) -> bool {
    std::fs::read_dir(run.join("checkpoints")).map_or(false, |entries| {
        entries.flatten().any(|e| e.file_name().to_string_lossy().starts_with("step-") && e.path().join("optimizer.safetensors").is_file() && e.path().join("checkpoint.json").is_file())
    })
}

#[test]
fn sigkill_at_any_moment_then_resume_gives_the_unbroken_weights() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let unbroken = dir.path().join("unbroken");
    let started = Instant::now();
    let out = train(&cfg, &unbroken, false).output().unwrap();
    assert!(out.status.success(), "unbroken run failed: {}", String::from_utf8_lossy(&out.stderr));
    let unbroken_s = started.elapsed().as_secs_f64();

    // Kill times spread over the whole run (start-up, steps, checkpoint writes), from a fixed
    // pseudo-random sequence so a failure can be reproduced.
    let killed = dir.path().join("killed");
    let mut kills = 0;
    let mut x: u64 = 0x2545_F491_4F6C_DD1D;
    let finished = (0..40).any(|attempt| {
        let mut child = train(&cfg, &killed, has_complete_checkpoint(&killed)).spawn().unwrap();
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        // After a few kills, let one attempt run to the end.
        let wait = if attempt < 8 { Duration::from_secs_f64(0.2 + (x % 1000) as f64 / 1000.0 * unbroken_s * 0.4) } else { Duration::from_secs(600) };
        let t0 = Instant::now();
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                let mut err = String::new();
                std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
                assert!(status.success(), "attempt {attempt} failed: {err}");
                return true;
            }
            if t0.elapsed() >= wait {
                child.kill().unwrap(); // SIGKILL
                child.wait().unwrap();
                kills += 1;
                return false;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    });
    assert!(finished, "the run never finished");
    eprintln!("unbroken run {unbroken_s:.1} s; {kills} kills");
    assert!(kills >= 5, "only {kills} kills landed; the test did not exercise resume");
    let (a, b) = (weights(&unbroken), weights(&killed));
    assert_eq!(a.len(), b.len());
    for (name, t) in &a {
        assert!(t.equal(&b[name]), "`{name}` differs after {kills} kills and resumes");
    }
    let leftovers: Vec<String> = std::fs::read_dir(killed.join("checkpoints")).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.starts_with('.')).collect();
    assert!(leftovers.is_empty(), "temporaries left behind: {leftovers:?}");
    let latest = std::fs::read_to_string(killed.join("checkpoints/latest")).unwrap();
    assert_eq!(latest.trim(), format!("step-{STEPS:08}"));
}

#[test]
fn resume_keeps_the_flags_given_and_refuses_a_new_image_size() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let run = dir.path().join("run");
    let mut first = train(&cfg, &run, false);
    first.args(["--max-steps", "2"]);
    assert!(first.output().unwrap().status.success());
    let mut more = train(&cfg, &run, true);
    more.args(["--epochs", "1", "--lr", "0.0005"]);
    let out = more.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // One epoch of 4 steps: it stops at step 4 (not the config's 8), at the new learning rate.
    let saved: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("checkpoints/step-00000004/checkpoint.json")).unwrap()).unwrap();
    assert_eq!(saved["config"]["train"]["epochs"], 1);
    assert_eq!(saved["config"]["train"]["lr"], 0.0005);
    assert!(!run.join(format!("checkpoints/step-{STEPS:08}")).exists());
    let log = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let steps: Vec<i64> = log.lines().filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()).filter(|v| v.get("loss").is_some()).map(|v| v["step"].as_i64().unwrap()).collect();
    assert_eq!(steps, vec![1, 2, 3, 4]);
    let mut resized = train(&cfg, &run, true);
    resized.args(["--width", "128"]);
    let out = resized.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("train.width"), "{err}");
}

#[test]
fn a_failed_write_keeps_the_previous_checkpoint_and_latest() {
    use hnet::config::{RunConfig, Variant};
    use hnet::checkpoint::{is_complete, resolve, CheckpointMeta};
    use hnet::train::checkpoint::save;
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path();
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let _w = vs.root().var("w", &[4], tch::nn::Init::Const(1.0));
    let cfg = RunConfig::for_variant(Variant::Backbone);
    let opt = hnet::train::adam::Adam::new(&vs, 1e-3);
    let first = save(run, &vs, Some(&opt), &CheckpointMeta::new(&cfg, 0, 1)).unwrap();
    // The next save's temporary folder cannot be created: a file is in its way (what a full disk
    // or a read-only folder does to a write, injected without needing either).
    let blocker = run.join(format!("checkpoints/.step-00000002.{}.tmp", std::process::id()));
    std::fs::write(&blocker, b"in the way").unwrap();
    let err = format!("{:#}", save(run, &vs, Some(&opt), &CheckpointMeta::new(&cfg, 0, 2)).unwrap_err());
    assert!(err.contains("step-00000002"), "{err}");
    assert_eq!(resolve(run).unwrap(), first, "latest must still name the previous checkpoint");
    assert!(is_complete(&first, true));
    assert!(!run.join("checkpoints/step-00000002").exists());
    // Saving a step that exists replaces it whole.
    std::fs::remove_file(&blocker).unwrap();
    let again = save(run, &vs, Some(&opt), &CheckpointMeta::new(&cfg, 0, 1)).unwrap();
    assert!(is_complete(&again, true));
}

#[test]
fn an_unwritable_run_folder_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("not-a-folder");
    std::fs::write(&file, b"x").unwrap();
    let cfg = config(dir.path());
    let out = train(&cfg, &file.join("run"), false).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("not-a-folder/run") && !err.contains("panicked"), "{err}");
}

#[test]
fn a_checkpoint_whose_weights_or_sidecar_disagree_with_its_variant_is_refused() {
    use hnet::config::{RunConfig, Variant};
    use hnet::checkpoint::CheckpointMeta;
    use hnet::inference::load_model;
    use hnet::train::checkpoint::save;
    let dir = tempfile::tempdir().unwrap();
    // backbone weights under a sidecar that says hnet.
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let _net = hnet::model::HNet::new(&vs.root(), &RunConfig::for_variant(Variant::Backbone).model);
    let saved = save(dir.path(), &vs, None, &CheckpointMeta::new(&RunConfig::for_variant(Variant::Hnet), 0, 1)).unwrap();
    let err = format!("{:#}", load_model(&saved, tch::Device::Cpu).err().unwrap());
    assert!(err.contains("cannot load weights") && err.contains("model.safetensors"), "{err}");
    // A sidecar whose variant and config disagree.
    let json = saved.join("checkpoint.json");
    let text = std::fs::read_to_string(&json).unwrap().replacen("\"variant\": \"hnet\"", "\"variant\": \"se-sd\"", 1);
    std::fs::write(&json, text).unwrap();
    let err = format!("{:#}", load_model(&saved, tch::Device::Cpu).err().unwrap());
    assert!(err.contains("se-sd") && err.contains("hnet"), "{err}");
}
