//! Checkpoints: `model.safetensors` (weights and BatchNorm statistics), `optimizer.safetensors`
//! (Adam moments) and `checkpoint.json` (config, variant, epoch, step, image size, versions).
//! Each checkpoint is written into a temporary folder that is renamed into place, then the run's
//! `latest` pointer is replaced atomically, so a crash never leaves a torn checkpoint.
use super::adam::Adam;
use crate::config::RunConfig;
use crate::eval::DisparityPredictor;
use crate::image_io::{resize_bilinear, write_bytes_atomic};
use crate::model::HNet;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{nn, Device, Tensor};

pub const MODEL_FILE: &str = "model.safetensors";
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
pub const META_FILE: &str = "checkpoint.json";
/// Checkpoints kept per run (older ones are removed).
const KEEP: usize = 2;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub variant: String,
    pub config: RunConfig,
    /// Epochs completed when this was written (the next epoch to run).
    pub epoch: usize,
    /// Optimiser steps taken.
    pub step: i64,
    pub height: i64,
    pub width: i64,
    pub hnet_version: String,
    pub libtorch_version: String,
}

impl CheckpointMeta {
    /// The sidecar of a run of `config` after `step` steps and `epoch` epochs; the image size is
    /// the config's training size.
    pub fn new(config: &RunConfig, epoch: usize, step: i64) -> Self {
        CheckpointMeta {
            variant: config.variant.clone(),
            config: config.clone(),
            epoch,
            step,
            height: config.train.height,
            width: config.train.width,
            hnet_version: env!("CARGO_PKG_VERSION").into(),
            libtorch_version: "2.13.0".into(),
        }
    }
}

/// Writes a checkpoint of `vs` (and `opt`) under `run_dir/checkpoints/step-NNNNNNNN` and points
/// `run_dir/checkpoints/latest` at it. Returns the checkpoint folder.
pub fn save(run_dir: &Path, vs: &nn::VarStore, opt: Option<&Adam>, meta: &CheckpointMeta) -> Result<PathBuf> {
    let root = run_dir.join("checkpoints");
    std::fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    let name = format!("step-{:08}", meta.step);
    let final_dir = root.join(&name);
    let tmp = root.join(format!(".{name}.{}.tmp", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp)?;
    let written = (|| -> Result<()> {
        vs.save(tmp.join(MODEL_FILE)).context("cannot write model weights")?;
        if let Some(opt) = opt {
            opt.save(&tmp.join(OPTIMIZER_FILE))?;
        }
        std::fs::write(tmp.join(META_FILE), serde_json::to_string_pretty(meta)?)?;
        if final_dir.exists() {
            std::fs::remove_dir_all(&final_dir)?;
        }
        std::fs::rename(&tmp, &final_dir)?;
        Ok(())
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e.context(format!("cannot write checkpoint {}", final_dir.display())));
    }
    write_bytes_atomic(&root.join("latest"), &name)?;
    prune(&root, KEEP);
    Ok(final_dir)
}

fn prune(root: &Path, keep: usize) {
    let Ok(entries) = std::fs::read_dir(root) else { return };
    let mut steps: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir() && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("step-")))
        .collect();
    steps.sort();
    if steps.len() > keep {
        for old in &steps[..steps.len() - keep] {
            let _ = std::fs::remove_dir_all(old);
        }
    }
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
    let meta: CheckpointMeta = serde_json::from_str(&text).with_context(|| format!("{} is not a valid checkpoint sidecar", p.display()))?;
    meta.config.validate().with_context(|| format!("config stored in {}", p.display()))?;
    Ok(meta)
}

/// A network restored from a checkpoint.
pub struct LoadedModel {
    pub vs: nn::VarStore,
    pub net: HNet,
    pub meta: CheckpointMeta,
    pub dir: PathBuf,
}

/// Loads the network of a checkpoint (run folder, checkpoint folder or file inside one).
pub fn load_model(path: &Path, device: Device) -> Result<LoadedModel> {
    let dir = resolve(path)?;
    let meta = load_meta(&dir)?;
    let mut vs = nn::VarStore::new(device);
    let net = HNet::new(&vs.root(), &meta.config.model);
    let weights = dir.join(MODEL_FILE);
    vs.load(&weights).with_context(|| format!("cannot load weights {}", weights.display()))?;
    Ok(LoadedModel { vs, net, meta, dir })
}

impl LoadedModel {
    /// Network disparity of both views for one pair `[3, H, W]` at any size: resized to the
    /// model's size, predicted, and resized back (bilinear).
    pub fn predict_pair(&self, left: &Tensor, right: &Tensor) -> Result<(Tensor, Tensor)> {
        if left.size() != right.size() {
            bail!("left and right images differ in size: {:?} vs {:?}", left.size(), right.size());
        }
        Ok(self.net.predict_pair_at(left, right, (self.meta.height, self.meta.width), self.vs.device()))
    }
}

impl LoadedModel {
    /// The matching matrices of every attention block for one pair (resized to the model's size).
    pub fn attention_for_pair(&self, left: &Tensor, right: &Tensor) -> Result<Vec<crate::model::hnet::AttentionRecord>> {
        if !self.net.cfg.has_attention() {
            bail!("checkpoint {} is variant `{}`, which has no attention blocks", self.dir.display(), self.meta.variant);
        }
        let prep = |t: &Tensor| resize_bilinear(&t.to_device(self.vs.device()), self.meta.height, self.meta.width).unsqueeze(0);
        Ok(self.net.forward_with_attention(&prep(left), &prep(right)).1)
    }
}

impl DisparityPredictor for LoadedModel {
    fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
        Ok(self.predict_pair(left, right)?.0)
    }
}

/// A boxed predictor for `hnet eval`.
pub fn load_predictor(path: &Path) -> Result<Box<dyn DisparityPredictor>> {
    Ok(Box::new(load_model(path, Device::cuda_if_available())?))
}
