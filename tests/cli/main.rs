//! End-to-end command-line behaviour: `hnet train` writes a run, `hnet predict` writes depth maps
//! a person can open, `hnet eval --split pairs` scores them (`end_to_end.rs`); runs on folders,
//! interrupted, started from other runs and resumed (`runs.rs`); bad input fails cleanly
//! (`errors.rs`).
#[path = "../common/mod.rs"]
mod common;
use common::{arg, backbone_run, hnet, hnet_logged, text, true_disparity};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use tch::{Kind, Tensor};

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

/// `hnet predict` of `left` and `right` by the run `run` into `out`, with `extra` arguments.
fn predict(run: &str, left: &str, right: &str, out: &str, extra: &[&str]) -> Output {
    let base = ["predict", "--checkpoint", run, "--left", left, "--right", right, "--out", out];
    hnet(&[&base[..], extra].concat())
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

mod end_to_end;
mod errors;
mod runs;
