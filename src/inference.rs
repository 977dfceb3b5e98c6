//! Inference from a checkpoint: the restored network ([`LoadedModel`]) that `predict`, `eval`,
//! `adapt` and `diagnose` run, and the predictors `hnet eval` scores.
use crate::checkpoint::{load_meta, resolve, CheckpointMeta, MODEL_FILE};
use crate::eval::DisparityPredictor;
use crate::image_io::resize_bilinear;
use crate::model::HNet;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use tch::{nn, Device, Tensor};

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
    /// Runs only the stages with trained weights from now on (see [`crate::config::ModelConfig::network_only`]).
    pub fn network_only(mut self) -> Self {
        self.net.cfg = self.net.cfg.network_only();
        self
    }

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

/// A boxed predictor for `hnet eval`, post-processed with `post_process`, the stages without
/// trained weights off with `network_only`.
pub fn load_predictor(path: &Path, post_process: bool, network_only: bool) -> Result<Box<dyn DisparityPredictor>> {
    let model = load_model(path, crate::device::selected())?;
    let model = if network_only { model.network_only() } else { model };
    Ok(if post_process { Box::new(PostProcessed(model)) } else { Box::new(model) })
}
