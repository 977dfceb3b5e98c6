//! A checkpoint folder as every command reads it: `model.safetensors` (weights and BatchNorm
//! statistics), `optimizer.safetensors` (Adam's moments, for resume) and `checkpoint.json` (config,
//! variant, epoch, step, input size, versions), under `RUN/checkpoints/step-NNNNNNNN`, with
//! `RUN/checkpoints/latest` naming the newest. Writing them is training's (`train::checkpoint`).
use crate::config::{RunConfig, Variant};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const MODEL_FILE: &str = "model.safetensors";
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
pub const META_FILE: &str = "checkpoint.json";

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub variant: Variant,
    pub config: RunConfig,
    /// Epochs completed when this was written (the next epoch to run).
    pub epoch: usize,
    /// Optimiser steps taken.
    pub step: i64,
    pub height: i64,
    pub width: i64,
    pub hnet_version: String,
    pub libtorch_version: String,
    /// The steps of the checkpoints whose mean these weights are (`hnet average`), if any.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub averaged_steps: Vec<i64>,
}

impl CheckpointMeta {
    /// The sidecar of a run of `config` after `step` steps and `epoch` epochs; the input size is
    /// the config's training size.
    pub fn new(config: &RunConfig, epoch: usize, step: i64) -> Self {
        CheckpointMeta {
            variant: config.variant,
            config: config.clone(),
            epoch,
            step,
            height: config.train.height,
            width: config.train.width,
            hnet_version: env!("CARGO_PKG_VERSION").into(),
            libtorch_version: "2.13.0".into(),
            averaged_steps: Vec::new(),
        }
    }

    /// The same sidecar for a network that predicts at `height`×`width` rather than the config's
    /// training size (an adapted network runs at its pair's native size).
    pub fn with_input_size(self, height: i64, width: i64) -> Self {
        CheckpointMeta { height, width, ..self }
    }
}

/// The step of a `step-NNNNNNNN` folder name.
fn step_of(dir: &Path) -> Option<i64> {
    dir.file_name()?.to_str()?.strip_prefix("step-")?.parse().ok()
}

/// `step-*` folders under `root`, oldest first.
pub(crate) fn step_dirs(root: &Path) -> Vec<(i64, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(root) else { return vec![] };
    let mut steps: Vec<(i64, PathBuf)> =
        entries.flatten().map(|e| e.path()).filter(|p| p.is_dir()).filter_map(|p| Some((step_of(&p)?, p))).collect();
    steps.sort();
    steps
}

/// A checkpoint with its sidecar (which parses), its weights and, for training, Adam's state.
pub fn is_complete(dir: &Path, with_optimizer: bool) -> bool {
    dir.join(MODEL_FILE).is_file() && (!with_optimizer || dir.join(OPTIMIZER_FILE).is_file()) && load_meta(dir).is_ok()
}

/// Resolves a run folder (its latest checkpoint), a checkpoint folder, or a file inside one.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if !path.exists() {
        bail!("checkpoint {} does not exist", path.display());
    }
    if path.is_file() {
        let dir = path.parent().unwrap_or(Path::new("."));
        if dir.join(META_FILE).is_file() {
            return Ok(dir.to_path_buf());
        }
        bail!("{} is not inside a checkpoint folder (no {META_FILE} beside it)", path.display());
    }
    if path.join(META_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    for root in [path.join("checkpoints"), path.to_path_buf()] {
        let latest = root.join("latest");
        if latest.is_file() {
            let name = std::fs::read_to_string(&latest).with_context(|| format!("cannot read {}", latest.display()))?;
            let dir = root.join(name.trim());
            if dir.join(META_FILE).is_file() {
                return Ok(dir);
            }
            bail!("{} points at {}, which is not a checkpoint", latest.display(), dir.display());
        }
    }
    bail!("{} holds no checkpoint (expected {META_FILE} or checkpoints/latest)", path.display())
}

pub fn load_meta(dir: &Path) -> Result<CheckpointMeta> {
    let p = dir.join(META_FILE);
    let text = std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
    let meta: CheckpointMeta =
        serde_json::from_str(&text).with_context(|| format!("{} is not a valid checkpoint sidecar", p.display()))?;
    meta.config.validate().with_context(|| format!("config stored in {}", p.display()))?;
    if meta.variant != meta.config.variant {
        bail!("{} names variant `{}` but its config is for `{}`", p.display(), meta.variant, meta.config.variant);
    }
    Ok(meta)
}
