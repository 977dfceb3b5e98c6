//! Helpers shared by the command-line tests (each test file includes this module).
#![allow(dead_code)] // not every test file uses every helper
use std::path::Path;
use std::process::{Command, Output};
use tch::{Kind, Tensor};

/// Runs the `hnet` binary with `args`, logging only warnings and errors.
pub fn hnet(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hnet")).args(args).env("HNET_LOG", "warn").output().expect("run hnet")
}

/// [`hnet`] with the info log on (progress lines off a terminal).
pub fn hnet_logged(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hnet")).args(args).env("HNET_LOG", "info").output().expect("run hnet")
}

/// stdout and stderr of a run, as text.
pub fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// `hnet train` arguments for a `backbone` run of `steps` steps at 64×96, batch 1, without a
/// progress bar, into `run`: the smallest run that writes a checkpoint.
pub fn backbone_run<'a>(run: &'a Path, steps: &'a str) -> Vec<&'a str> {
    let size = ["--height", "64", "--width", "96", "--batch-size", "1"];
    let rest = ["--max-steps", steps, "--no-progress", "--run-dir", arg(run)];
    [&["train", "--variant", "backbone"][..], &size, &rest].concat()
}

/// A path as a command-line argument (the tests' temporary paths are UTF-8).
pub fn arg(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The left view's true disparity in pixels of pair `index` in `pairs`, a folder `hnet synth`
/// wrote: d = fx·B/Z from its 16-bit depth (metres × 256) and `calib.json`, 0 where no depth is.
pub fn true_disparity(pairs: &Path, index: usize) -> Tensor {
    let calib: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(pairs.join("calib.json")).unwrap()).unwrap();
    let fxb = calib["fx"].as_f64().unwrap() * calib["baseline"].as_f64().unwrap();
    let depth = hnet::image_io::load_png16(&pairs.join(format!("depth_left/{index:06}.png"))).unwrap() / 256.0;
    ((depth.clamp_min(1e-3).reciprocal() * fxb) * depth.gt(0.0).to_kind(Kind::Float)).to_kind(Kind::Float)
}
