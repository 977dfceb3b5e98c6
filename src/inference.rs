//! Inference from a checkpoint: the restored network ([`LoadedModel`]) that `predict`, `eval`,
//! `adapt` and `diagnose` run, and the predictors `hnet eval` scores.
use crate::checkpoint::{load_meta, resolve, CheckpointMeta, MODEL_FILE};
use crate::eval::DisparityPredictor;
use crate::image_io::resize_bilinear;
use crate::model::config::Stages;
use crate::model::hnet::MIN_INPUT_SIDE;
use crate::model::HNet;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use tch::{nn, Device, Tensor};

/// The size a checkpoint's network runs at on a pair (`--size`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputSize {
    /// The pair's own size (the network is fully convolutional; any size ≥ 64×64 works).
    Native,
    /// The checkpoint's training size: the pair is resized to it and the disparity back.
    Train,
    /// This width and height.
    Fixed { width: i64, height: i64 },
}

impl std::str::FromStr for InputSize {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "native" => Ok(InputSize::Native),
            "train" => Ok(InputSize::Train),
            _ => {
                let parsed =
                    s.split_once(['x', 'X']).and_then(|(w, h)| Some((w.parse::<i64>().ok()?, h.parse::<i64>().ok()?)));
                match parsed {
                    Some((width, height)) if width >= MIN_INPUT_SIDE && height >= MIN_INPUT_SIDE => {
                        Ok(InputSize::Fixed { width, height })
                    }
                    _ => bail!(
                        "--size must be `native`, `train` or WIDTHxHEIGHT (each at least {MIN_INPUT_SIDE}), got `{s}`"
                    ),
                }
            }
        }
    }
}

/// A network restored from a checkpoint.
pub struct LoadedModel {
    pub vs: nn::VarStore,
    pub net: HNet,
    pub meta: CheckpointMeta,
    pub dir: PathBuf,
    /// The size the network runs at on a pair (the checkpoint's training size unless set).
    pub size: InputSize,
}

/// Loads the network of a checkpoint (run folder, checkpoint folder or file inside one).
pub fn load_model(path: &Path, device: Device) -> Result<LoadedModel> {
    let dir = resolve(path)?;
    let meta = load_meta(&dir)?;
    crate::model::memory::check_fits(
        &meta.config.model,
        1,
        meta.height,
        meta.width,
        false,
        crate::model::memory::available_bytes(),
    )
    .with_context(|| format!("checkpoint {}", dir.display()))?;
    let mut vs = nn::VarStore::new(device);
    let net = HNet::new(&vs.root(), &meta.config.model);
    let weights = dir.join(MODEL_FILE);
    vs.load(&weights).with_context(|| format!("cannot load weights {}", weights.display()))?;
    Ok(LoadedModel { vs, net, meta, dir, size: InputSize::Train })
}

impl LoadedModel {
    /// Runs the inference stages `stages` selects from now on (see [`crate::config::ModelConfig::with_stages`]).
    pub fn with_stages(mut self, stages: Stages) -> Self {
        self.net.cfg = self.net.cfg.with_stages(stages);
        self
    }

    /// Runs the network at `size` from now on.
    pub fn at_size(mut self, size: InputSize) -> Self {
        self.size = size;
        self
    }

    /// The (height, width) the network runs at for a pair of `h`×`w` pixels.
    pub fn input_size(&self, h: i64, w: i64) -> (i64, i64) {
        match self.size {
            InputSize::Native => (h, w),
            InputSize::Train => (self.meta.height, self.meta.width),
            InputSize::Fixed { width, height } => (height, width),
        }
    }

    /// Network disparity of both views for one pair `[3, H, W]` at any size: resized to the
    /// input size ([`Self::input_size`]), predicted, and resized back (bilinear).
    pub fn predict_pair(&self, left: &Tensor, right: &Tensor) -> Result<(Tensor, Tensor)> {
        let (h, w) = (left.size()[1], left.size()[2]);
        let (dl, dr) = self.predict_pair_at_input_size(left, right)?;
        Ok((resize_bilinear(&dl, h, w), resize_bilinear(&dr, h, w)))
    }

    /// [`LoadedModel::predict_pair`] without the resize back: both views' disparities at the
    /// input size, on the CPU. Away from the training width, the settings in pixels scale with
    /// the width ([`crate::config::ModelConfig::for_width`]).
    pub fn predict_pair_at_input_size(&self, left: &Tensor, right: &Tensor) -> Result<(Tensor, Tensor)> {
        HNet::check_pair(left, right)?;
        let (h, w) = self.input_size(left.size()[1], left.size()[2]);
        if (h, w) != (self.meta.height, self.meta.width) {
            crate::model::memory::check_fits(&self.net.cfg, 1, h, w, false, crate::model::memory::available_bytes())
                .with_context(|| {
                    format!("checkpoint {} at {w}x{h} (try --size train or a smaller --size)", self.dir.display())
                })?;
        }
        let stages = self.net.cfg.for_width(self.meta.width, w);
        Ok(self.net.predict_pair_with(&stages, left, right, (h, w), self.vs.device()))
    }
}

impl LoadedModel {
    /// The matching matrices of every attention block for one pair (resized to the model's size).
    pub fn attention_for_pair(
        &self,
        left: &Tensor,
        right: &Tensor,
    ) -> Result<Vec<crate::model::hnet::AttentionRecord>> {
        if !self.net.cfg.has_attention() {
            bail!(
                "checkpoint {} is variant `{}`, which has no attention blocks",
                self.dir.display(),
                self.meta.variant
            );
        }
        let prep = |t: &Tensor| {
            resize_bilinear(&t.to_device(self.vs.device()), self.meta.height, self.meta.width).unsqueeze(0)
        };
        Ok(self.net.forward_with_attention(&prep(left), &prep(right)).1)
    }
}

impl DisparityPredictor for LoadedModel {
    /// At the network's input size: the evaluation resizes it to the ground truth's, and
    /// `eval --save-pred-disps` stores it as monodepth2 stores its predictions.
    fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
        Ok(self.predict_pair_at_input_size(left, right)?.0)
    }
}

/// A checkpoint's predictor with monodepth2's post-processing (`eval --post-process`): each pair
/// is predicted as it is and mirrored, and the two left-view estimates blended
/// (`crate::eval::post_process`). Twice the inference time.
pub struct PostProcessed(pub LoadedModel);

impl DisparityPredictor for PostProcessed {
    fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
        crate::eval::post_process::post_processed_left(left, right, |l, r| self.0.predict_pair_at_input_size(l, r))
    }
}

/// How `hnet eval` runs a checkpoint.
#[derive(Clone, Copy, Debug)]
pub struct PredictorOptions {
    /// monodepth2's post-processing ([`PostProcessed`]).
    pub post_process: bool,
    /// Which inference stages run ([`LoadedModel::with_stages`]).
    pub stages: Stages,
    pub size: InputSize,
}

/// A boxed predictor for `hnet eval`.
pub fn load_predictor(path: &Path, opts: PredictorOptions) -> Result<Box<dyn DisparityPredictor>> {
    let model = load_model(path, crate::device::selected())?.at_size(opts.size);
    let model = model.with_stages(opts.stages);
    Ok(if opts.post_process { Box::new(PostProcessed(model)) } else { Box::new(model) })
}
