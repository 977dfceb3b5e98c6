//! Crash safety: `hnet train` killed with SIGKILL at arbitrary moments and resumed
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

/// Optimiser steps of the newest complete checkpoint in `run` (what a resume starts from), if any.
fn resume_step(run: &Path) -> Option<i64> {
    let entries = std::fs::read_dir(run.join("checkpoints")).ok()?;
    entries
        .flatten()
        .filter(|e| e.path().join("optimizer.safetensors").is_file() && e.path().join("checkpoint.json").is_file())
        .filter_map(|e| e.file_name().to_string_lossy().strip_prefix("step-")?.parse().ok())
        .max()
}

/// The highest step logged in `run`'s metrics.jsonl (0 if none).
fn logged_step(run: &Path) -> i64 {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap_or_default();
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("loss").is_some())
        .filter_map(|v| v["step"].as_i64())
        .max()
        .unwrap_or(0)
}

/// The temporary folders of checkpoints being written (or left half-written by a kill) in `run`.
fn checkpoint_temporaries(run: &Path) -> Vec<String> {
    std::fs::read_dir(run.join("checkpoints")).map_or(vec![], |entries| {
        entries
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect()
    })
}

/// Where in a run a kill is aimed. Each is defined by the run's own progress, not by wall time, so
/// the same kills land on a fast or a busy machine.
#[derive(Clone, Copy, Debug, PartialEq)]
enum KillAt {
    /// A random moment within one step's time after the process starts (start-up, loading).
    StartUp,
    /// A random moment within one step after the second new step is logged (mid-step or mid-save).
    MidStep,
    /// The moment a checkpoint's temporary folder appears (mid-write).
    CheckpointWrite,
}

#[test]
fn sigkill_at_any_moment_then_resume_gives_the_unbroken_weights() {
    const KILLS: usize = 6;
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let unbroken = dir.path().join("unbroken");
    let out = train(&cfg, &unbroken, false).output().unwrap();
    assert!(out.status.success(), "unbroken run failed: {}", String::from_utf8_lossy(&out.stderr));
    // One step's time on this machine, as the run itself measured it (batch 1: pairs/s = steps/s).
    let log = std::fs::read_to_string(unbroken.join("metrics.jsonl")).unwrap();
    let rate = log
        .lines()
        .rev()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["pairs_per_s"].as_f64())
        .next()
        .unwrap();
    let step_time = Duration::from_secs_f64(1.0 / rate);

    // Kills cycle through start-up, mid-step and mid-write, at moments drawn from a fixed
    // sequence so a failure can be reproduced, until KILLS have landed on a live process; then
    // one attempt runs to the end.
    let killed = dir.path().join("killed");
    let mut random = hnet::rng::Rng::new(0x2545_F491_4F6C_DD1D);
    let mut landed: Vec<KillAt> = Vec::new();
    for attempt in 0.. {
        assert!(attempt < 100, "{attempt} attempts and only {} kills landed", landed.len());
        let from = resume_step(&killed);
        let kind = match (landed.len() >= KILLS, attempt % 3) {
            (true, _) => None,
            // A mid-step kill must leave a step after it, so the run cannot end before it lands.
            (false, 1) if from.unwrap_or(0) + 2 < STEPS => Some(KillAt::MidStep),
            (false, 2) if from.unwrap_or(0) + 1 < STEPS => Some(KillAt::CheckpointWrite),
            (false, _) => Some(KillAt::StartUp),
        };
        let stale = checkpoint_temporaries(&killed);
        let mut child = train(&cfg, &killed, from.is_some()).spawn().unwrap();
        let start = Instant::now();
        let delay = step_time.mul_f64(random.uniform());
        let mut aim: Option<Instant> = (kind == Some(KillAt::StartUp)).then(|| start + delay);
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                let mut err = String::new();
                std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
                assert!(status.success(), "attempt {attempt} ({kind:?}) failed: {err}");
                assert!(kind.is_none(), "attempt {attempt}: the run ended before its {kind:?} kill");
                break;
            }
            // Steps after `from` logged by this process (older lines only reach `from` + 1).
            let fresh = logged_step(&killed) >= from.unwrap_or(0) + 2;
            match kind {
                Some(KillAt::MidStep) if aim.is_none() && fresh => aim = Some(Instant::now() + delay),
                Some(KillAt::CheckpointWrite)
                    if aim.is_none()
                        && (fresh || checkpoint_temporaries(&killed).iter().any(|t| !stale.contains(t))) =>
                {
                    aim = Some(Instant::now())
                }
                _ => {}
            }
            if aim.is_some_and(|t| Instant::now() >= t) {
                child.kill().unwrap(); // SIGKILL
                let status = child.wait().unwrap();
                // A process that exited on its own before the signal did not see a kill.
                if !status.success() {
                    landed.push(kind.unwrap());
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        if kind.is_none() {
            break;
        }
    }
    eprintln!("one step {:.2} s; kills landed: {landed:?}", step_time.as_secs_f64());
    let (a, b) = (weights(&unbroken), weights(&killed));
    assert_eq!(a.len(), b.len());
    for (name, t) in &a {
        assert!(t.equal(&b[name]), "`{name}` differs after kills {landed:?} and resumes");
    }
    let leftovers: Vec<String> = std::fs::read_dir(killed.join("checkpoints"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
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
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("checkpoints/step-00000004/checkpoint.json")).unwrap())
            .unwrap();
    assert_eq!(saved["config"]["train"]["epochs"], 1);
    assert_eq!(saved["config"]["train"]["lr"], 0.0005);
    assert!(!run.join(format!("checkpoints/step-{STEPS:08}")).exists());
    let log = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let steps: Vec<i64> = log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("loss").is_some())
        .map(|v| v["step"].as_i64().unwrap())
        .collect();
    assert_eq!(steps, vec![1, 2, 3, 4]);
    // A fresh run into the same folder would overwrite its checkpoints: refused, nothing touched.
    let before = std::fs::read_to_string(run.join("checkpoints/latest")).unwrap();
    let out = train(&cfg, &run, false).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--resume") && !err.contains("panicked"), "{err}");
    assert_eq!(std::fs::read_to_string(run.join("checkpoints/latest")).unwrap(), before);
    assert_eq!(std::fs::read_to_string(run.join("metrics.jsonl")).unwrap(), log);
    let mut resized = train(&cfg, &run, true);
    resized.args(["--width", "128"]);
    let out = resized.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("train.width"), "{err}");
}

#[test]
fn a_failed_write_keeps_the_previous_checkpoint_and_latest() {
    use hnet::checkpoint::{is_complete, resolve, CheckpointMeta};
    use hnet::config::{RunConfig, Variant};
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
    use hnet::checkpoint::CheckpointMeta;
    use hnet::config::{RunConfig, Variant};
    use hnet::inference::load_model;
    use hnet::train::checkpoint::save;
    let dir = tempfile::tempdir().unwrap();
    // backbone weights under a sidecar that says hnet.
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let _net = hnet::model::HNet::new(&vs.root(), &RunConfig::for_variant(Variant::Backbone).model);
    let saved =
        save(dir.path(), &vs, None, &CheckpointMeta::new(&RunConfig::for_variant(Variant::Hnet), 0, 1)).unwrap();
    let err = format!("{:#}", load_model(&saved, tch::Device::Cpu).err().unwrap());
    assert!(err.contains("cannot load weights") && err.contains("model.safetensors"), "{err}");
    // A sidecar whose variant and config disagree.
    let json = saved.join("checkpoint.json");
    let text = std::fs::read_to_string(&json).unwrap().replacen("\"variant\": \"hnet\"", "\"variant\": \"se-sd\"", 1);
    std::fs::write(&json, text).unwrap();
    let err = format!("{:#}", load_model(&saved, tch::Device::Cpu).err().unwrap());
    assert!(err.contains("se-sd") && err.contains("hnet"), "{err}");
}

#[test]
fn two_trainers_on_one_run_folder_one_trains_and_the_other_names_its_pid() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let run = dir.path().join("run");
    let spawn = || {
        let mut c = train(&cfg, &run, false);
        c.args(["--max-steps", "2"]);
        c.spawn().unwrap()
    };
    let (a, b) = (spawn(), spawn());
    let pids = [a.id(), b.id()];
    let outs = [a.wait_with_output().unwrap(), b.wait_with_output().unwrap()];
    let ok: Vec<usize> = (0..2).filter(|&i| outs[i].status.success()).collect();
    assert_eq!(
        ok.len(),
        1,
        "exactly one trainer must train: {:?}",
        outs.iter().map(|o| String::from_utf8_lossy(&o.stderr).into_owned()).collect::<Vec<_>>()
    );
    let (winner, loser) = (ok[0], 1 - ok[0]);
    let err = String::from_utf8_lossy(&outs[loser].stderr);
    assert!(
        err.contains(&format!("PID {}", pids[winner]))
            && err.contains(&run.display().to_string())
            && !err.contains("panicked"),
        "{err}"
    );
    assert!(run.join(format!("checkpoints/step-{:08}/model.safetensors", 2)).is_file());
    // The lock died with its holder: a resume now trains.
    let mut more = train(&cfg, &run, true);
    more.args(["--max-steps", "3"]);
    let out = more.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}
