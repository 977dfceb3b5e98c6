//! Helpers shared by the command-line tests (each test file includes this module).
#![allow(dead_code)] // not every test file uses every helper
use std::path::Path;
use std::process::{Command, Output};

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
