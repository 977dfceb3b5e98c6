//! Checkpoints: `model.safetensors` (weights and BatchNorm statistics), `optimizer.safetensors`
//! (Adam moments) and `checkpoint.json` (config, variant, epoch, step, image size, versions).
//! Each checkpoint is written into a temporary folder, synced and renamed into place, then the
//! run's `latest` pointer is replaced atomically, so a crash never leaves a torn checkpoint, and
//! `--resume` continues from the newest complete one ([`resolve_resume`]).
use super::adam::Adam;
use crate::config::{RunConfig, Variant};
use crate::eval::DisparityPredictor;
use crate::image_io::{resize_bilinear, sync_path, write_bytes_atomic};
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
}

impl CheckpointMeta {
    /// The sidecar of a run of `config` after `step` steps and `epoch` epochs; the image size is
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
        }
    }
}

/// Writes a checkpoint of `vs` (and `opt`) under `run_dir/checkpoints/step-NNNNNNNN` and points
/// `run_dir/checkpoints/latest` at it. Returns the checkpoint folder.
///
/// Every file goes into a temporary folder that is synced and then renamed into place; a step
/// that already exists is moved aside first and removed only after the new one is in place.
/// `latest` is replaced atomically after that, and pruning keeps what `latest` names. A crash at
/// any moment leaves the previous checkpoints and a `latest` that names a complete one.
pub fn save(run_dir: &Path, vs: &nn::VarStore, opt: Option<&Adam>, meta: &CheckpointMeta) -> Result<PathBuf> {
    let root = run_dir.join("checkpoints");
    std::fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    let name = format!("step-{:08}", meta.step);
    let final_dir = root.join(&name);
    let tmp = root.join(format!(".{name}.{}.tmp", std::process::id()));
    let aside = root.join(format!(".{name}.{}.old", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let written = (|| -> Result<()> {
        std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        vs.save(tmp.join(MODEL_FILE)).context("cannot write model weights")?;
        if let Some(opt) = opt {
            opt.save(&tmp.join(OPTIMIZER_FILE))?;
        }
        std::fs::write(tmp.join(META_FILE), serde_json::to_string_pretty(meta)?).context("cannot write checkpoint.json")?;
        for f in [MODEL_FILE, OPTIMIZER_FILE, META_FILE] {
            if tmp.join(f).exists() {
                sync_path(&tmp.join(f))?;
            }
        }
        sync_path(&tmp)?;
        let replacing = final_dir.exists();
        if replacing {
            std::fs::rename(&final_dir, &aside).with_context(|| format!("cannot move the old {} aside", final_dir.display()))?;
        }
        if let Err(e) = std::fs::rename(&tmp, &final_dir) {
            if replacing {
                let _ = std::fs::rename(&aside, &final_dir);
            }
            return Err(e).with_context(|| format!("cannot move {} into place", tmp.display()));
        }
        sync_path(&root)?;
        if replacing {
            let _ = std::fs::remove_dir_all(&aside);
        }
        Ok(())
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e.context(format!("cannot write checkpoint {}", final_dir.display())));
    }
    write_bytes_atomic(&root.join("latest"), &name)?;
    prune(&root, KEEP, &name);
    Ok(final_dir)
}

/// The step of a `step-NNNNNNNN` folder name.
fn step_of(dir: &Path) -> Option<i64> {
    dir.file_name()?.to_str()?.strip_prefix("step-")?.parse().ok()
}

/// `step-*` folders under `root`, oldest first.
fn step_dirs(root: &Path) -> Vec<(i64, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(root) else { return vec![] };
    let mut steps: Vec<(i64, PathBuf)> = entries.flatten().map(|e| e.path()).filter(|p| p.is_dir()).filter_map(|p| Some((step_of(&p)?, p))).collect();
    steps.sort();
    steps
}

/// Removes all but the `keep` newest complete checkpoints; never the one named `latest`.
fn prune(root: &Path, keep: usize, latest: &str) {
    let complete: Vec<PathBuf> = step_dirs(root).into_iter().map(|(_, p)| p).filter(|p| is_complete(p, true)).collect();
    for old in complete.iter().rev().skip(keep) {
        if old.file_name().is_some_and(|n| n != latest) {
            let _ = std::fs::remove_dir_all(old);
        }
    }
}

/// A checkpoint with its sidecar (which parses), its weights and, for training, Adam's state.
pub fn is_complete(dir: &Path, with_optimizer: bool) -> bool {
    dir.join(MODEL_FILE).is_file() && (!with_optimizer || dir.join(OPTIMIZER_FILE).is_file()) && load_meta(dir).is_ok()
}

/// The checkpoint `hnet train --resume PATH` continues from. A checkpoint folder is taken as
/// given. For a run folder, the newest complete checkpoint: what a crash left half-written
/// (temporary folders, step folders without all their files) is reported and removed, a step
/// moved aside and not replaced is put back, and `latest` is pointed at the checkpoint chosen.
pub fn resolve_resume(path: &Path) -> Result<PathBuf> {
    if path.join(META_FILE).is_file() {
        if !is_complete(path, true) {
            bail!("checkpoint {} is incomplete (it needs {MODEL_FILE}, {OPTIMIZER_FILE} and a valid {META_FILE})", path.display());
        }
        return Ok(path.to_path_buf());
    }
    let root = if path.join("checkpoints").is_dir() { path.join("checkpoints") } else { path.to_path_buf() };
    if !root.is_dir() {
        bail!("--resume {}: no such run or checkpoint folder", path.display());
    }
    for entry in std::fs::read_dir(&root).with_context(|| format!("cannot list {}", root.display()))?.flatten() {
        let p = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(base) = name.strip_prefix('.').and_then(|n| n.split('.').next()).filter(|_| name.ends_with(".old")) {
            let original = root.join(base);
            if !original.exists() && is_complete(&p, true) {
                tracing::warn!("restoring {} from {} (a crash interrupted its replacement)", original.display(), p.display());
                std::fs::rename(&p, &original).with_context(|| format!("cannot restore {}", original.display()))?;
                continue;
            }
        }
        if name.starts_with('.') && (name.ends_with(".tmp") || name.ends_with(".old")) {
            tracing::warn!("removing {}, left over from an interrupted write", p.display());
            let _ = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
        }
    }
    let mut newest = None;
    for (_, dir) in step_dirs(&root) {
        if is_complete(&dir, true) {
            newest = Some(dir);
        } else {
            tracing::warn!("removing incomplete checkpoint {}", dir.display());
            std::fs::remove_dir_all(&dir).with_context(|| format!("cannot remove incomplete checkpoint {}", dir.display()))?;
        }
    }
    let dir = newest.with_context(|| format!("--resume {}: no complete checkpoint in {}", path.display(), root.display()))?;
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let latest = root.join("latest");
    if std::fs::read_to_string(&latest).map(|t| t.trim().to_string()).ok().as_deref() != Some(name.as_str()) {
        tracing::warn!("{} did not name the newest complete checkpoint; it now names {name}", latest.display());
        write_bytes_atomic(&latest, &name)?;
    }
    Ok(dir)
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
    if meta.variant != meta.config.variant {
        bail!("{} names variant `{}` but its config is for `{}`", p.display(), meta.variant, meta.config.variant);
    }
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
    crate::model::memory::check_fits(&meta.config.model, 1, meta.height, meta.width, false, crate::model::memory::available_bytes())
        .with_context(|| format!("checkpoint {}", dir.display()))?;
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
        let (h, w) = (left.size()[1], left.size()[2]);
        let (dl, dr) = self.predict_pair_at_model_size(left, right)?;
        Ok((resize_bilinear(&dl, h, w), resize_bilinear(&dr, h, w)))
    }

    /// [`LoadedModel::predict_pair`] without the resize back: both views' disparities at the
    /// model's input size, on the CPU.
    pub fn predict_pair_at_model_size(&self, left: &Tensor, right: &Tensor) -> Result<(Tensor, Tensor)> {
        if left.size() != right.size() {
            bail!("left and right images differ in size: {:?} vs {:?}", left.size(), right.size());
        }
        Ok(self.net.predict_pair_at_input_size(left, right, (self.meta.height, self.meta.width), self.vs.device()))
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
    /// At the network's input size: the evaluation resizes it to the ground truth's, and
    /// `eval --save-pred-disps` stores it as monodepth2 stores its predictions.
    fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
        Ok(self.predict_pair_at_model_size(left, right)?.0)
    }
}

/// A checkpoint's predictor with monodepth2's post-processing (`eval --post-process`): each pair
/// is predicted as it is and mirrored, and the two left-view estimates blended
/// (`crate::eval::post_process`). Twice the inference time.
pub struct PostProcessed(pub LoadedModel);

impl DisparityPredictor for PostProcessed {
    fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
        crate::eval::post_process::post_processed_left(left, right, |l, r| self.0.predict_pair_at_model_size(l, r))
    }
}

/// A boxed predictor for `hnet eval`, post-processed with `post_process`.
pub fn load_predictor(path: &Path, post_process: bool) -> Result<Box<dyn DisparityPredictor>> {
    let model = load_model(path, crate::device::selected())?;
    Ok(if post_process { Box::new(PostProcessed(model)) } else { Box::new(model) })
}
