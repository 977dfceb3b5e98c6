//! A network in training (§3.4): one optimiser step of Adam on the view-synthesis loss of both
//! views, and the [`Trainer`] that holds weights, optimiser state and step between steps.
use super::adam::Adam;
use super::checkpoint;
use super::matcher::Matcher;
use super::validate::{validate, validate_with, Validation};
use crate::checkpoint::{CheckpointMeta, MODEL_FILE, OPTIMIZER_FILE};
use crate::config::RunConfig;
use crate::data::StereoDataset;
use crate::loss::candidates::candidate_choice;
use crate::loss::census::census_loss;
use crate::loss::consistency::lr_consistency;
use crate::loss::proxy::{Proxy, ProxyConfig, ProxyTeacher};
use crate::loss::repeated::repeated_in_pairs;
use crate::loss::{stereo_loss_by, LossConfig, PhotometricPath};
use crate::model::depth::disp_to_pixels;
use crate::model::memory::{available_bytes, check_fits};
use crate::model::plan::learned_fill::ChoiceTaught;
use crate::model::{HNet, Mode};
use crate::profile::time;
use anyhow::{bail, Context, Result};
use serde_json::json;
use std::path::{Path, PathBuf};
use tch::{nn, Device, Tensor};

pub use crate::data::augmentation::Batch;

/// The terms of Eq. 9 after one step, and the proxy term when there is one.
#[derive(Clone, Copy, Debug)]
pub struct StepLoss {
    pub total: f64,
    pub photometric: f64,
    pub smoothness: f64,
    /// The proxy term (before its weight) and the fraction of pixels the teacher was sure of.
    pub proxy: Option<(f64, f64)>,
    /// The left-right consistency term in pixels (before its weight), when it is on.
    pub lr_consistency: Option<f64>,
    /// The candidate-choice term (before its weight), when it is on.
    pub candidate_choice: Option<f64>,
    /// The census term (before its weight), when it is on.
    pub census: Option<f64>,
    /// The learned fill's mean distance to its label in pixels, when the network has the stage.
    pub learned_fill: Option<f64>,
}

/// One optimiser step of `net` on `batch` (training, adaptation and `bench` share it); refuses a
/// non-finite loss before it reaches the weights.
///
/// A training step runs the network alone (post-processing is for inference). With proxy
/// supervision, the network's output post-processed without a graph, or `matcher`'s
/// (`train.proxy_teacher`), teaches it where that passes its left-right check.
pub fn train_step(
    net: &HNet,
    matcher: Option<&Matcher>,
    opt: &mut Adam,
    loss_cfg: &LossConfig,
    batch: &Batch,
) -> Result<StepLoss> {
    let width = loss_cfg.disparity_width.unwrap_or(batch.left_in.size()[3]);
    let (left, right) = (&batch.left_in, &batch.right_in);
    let (out, proxy) = match loss_cfg.proxy {
        None => (net.forward_crop(left, right, Mode::Train, width), None),
        Some(p) => {
            let (out, teacher) = match (p.teacher, matcher) {
                (ProxyTeacher::Own, _) => net.forward_with_teacher(left, right, width, p.fill),
                (ProxyTeacher::Matcher, Some(m)) => {
                    let teacher = match &batch.teacher {
                        Some(t) => t.shallow_clone(),
                        None => time("matcher", || m.teach(left, right, width, p.fill)),
                    };
                    (net.forward_crop(left, right, Mode::Train, width), teacher)
                }
                (ProxyTeacher::Matcher, None) => bail!("train.proxy_teacher = \"matcher\" but no matcher was built"),
            };
            let mut teacher = match p.fill {
                true => Proxy::everywhere(&teacher, width),
                false => Proxy::new(&teacher, width, p.check_px),
            };
            if p.min_texture > 0.0 {
                teacher = teacher.without_flat_windows(&Tensor::cat(&[left, right], 0), p.min_texture);
            }
            // The side strips are taught after the texture check: no match of theirs is searched.
            if p.unseen_sides && !p.fill {
                teacher = teacher.teaching_unseen_sides();
            }
            (out, Some((p, teacher)))
        }
    };
    let disps = out.loss_disps(loss_cfg.scales);
    // Pixels of a repeated pattern that the proxy teaches are left to it alone.
    let left_out = proxy.as_ref().filter(|(p, _)| p.decides_repeated).map(|(_, teacher)| {
        let repeated = match &batch.repeated {
            Some(r) => r.shallow_clone(),
            None => time("loss", || repeated_in_pairs(&batch.left, &batch.right, net.cfg.disparity_band)),
        };
        repeated.logical_and(&teacher.mask.gt(0.0))
    });
    let path = PhotometricPath::for_images(&batch.left, &batch.right);
    let mut terms =
        time("loss", || stereo_loss_by(path, loss_cfg, &disps, &batch.left, &batch.right, left_out.as_ref()));
    let proxy = proxy.map(|(p, teacher)| {
        // The full-resolution output is the first of the outputs.
        let mut term = teacher.loss(if p.full_only { &disps[..1] } else { &disps });
        if let Some(feats) = &out.fine_features {
            term += teacher.feature_margin(feats);
        }
        let value = term.double_value(&[]);
        terms.total = &terms.total + term * p.weight;
        (value, teacher.coverage())
    });
    let consistency = (loss_cfg.lr_consistency > 0.0).then(|| {
        let (h, w) = (batch.left.size()[2], batch.left.size()[3]);
        let term = time("loss", || lr_consistency(&disps, h, w, width));
        terms.total = &terms.total + &term * loss_cfg.lr_consistency;
        term.double_value(&[])
    });
    let census = (loss_cfg.census > 0.0).then(|| {
        let term = time("loss", || census_loss(&out.trained_full_res(), &batch.left, &batch.right, width));
        terms.total = &terms.total + &term * loss_cfg.census;
        term.double_value(&[])
    });
    let candidates = match (&out.fine_features, &out.decoder_full, &net.cfg.plan) {
        (Some(feats), Some(decoder), Some(plan)) if loss_cfg.candidate_choice > 0.0 => {
            let images = Tensor::cat(&[&batch.left, &batch.right], 0);
            let (jumps, radius) = (&plan.propagation_jumps, plan.refine_radius);
            let px = disp_to_pixels(decoder, width);
            let term = time("loss", || candidate_choice(feats, &images, &px, jumps, radius, loss_cfg.ssim_weight));
            terms.total = &terms.total + &term * loss_cfg.candidate_choice;
            Some(term.double_value(&[]))
        }
        _ => None,
    };
    // The learned fill's input is detached: its term trains the stage alone (weight 1).
    let learned_fill = out.learned_fill.as_ref().map(|fill| {
        terms.total = &terms.total + time("loss", || fill.loss(loss_cfg.learned_fill_choice));
        fill.error_px()
    });
    let total = terms.total.double_value(&[]);
    if !total.is_finite() {
        bail!("non-finite loss ({total})");
    }
    let grads = time("backward", || opt.gradients(&terms.total));
    time("optimiser", || opt.step(&grads))?;
    Ok(StepLoss {
        total,
        photometric: terms.photometric,
        smoothness: terms.smoothness,
        proxy,
        lr_consistency: consistency,
        candidate_choice: candidates,
        census,
        learned_fill,
    })
}

pub fn loss_config(cfg: &RunConfig) -> LossConfig {
    let proxy = (cfg.train.proxy_weight > 0.0).then_some(ProxyConfig {
        weight: cfg.train.proxy_weight,
        check_px: cfg.train.proxy_check_px,
        fill: cfg.train.proxy_fill,
        full_only: cfg.train.proxy_full_only,
        unseen_sides: cfg.train.proxy_unseen_sides,
        teacher: cfg.train.proxy_teacher,
        min_texture: cfg.train.proxy_min_texture,
        decides_repeated: cfg.train.proxy_decides_repeated,
    });
    LossConfig {
        ssim_weight: cfg.train.ssim_weight,
        smoothness: cfg.train.smoothness,
        smoothness_order: cfg.train.smoothness_order,
        scales: cfg.train.scales,
        automask: cfg.train.automask,
        disparity_width: None,
        proxy,
        lr_consistency: cfg.train.lr_consistency,
        candidate_choice: cfg.train.candidate_choice,
        census: cfg.train.census_weight,
        learned_fill_choice: match (cfg.train.learned_fill_choice_where_open, cfg.train.learned_fill_choice_open_apart)
        {
            (false, _) => ChoiceTaught::Moved,
            (true, false) => ChoiceTaught::Open,
            (true, true) => ChoiceTaught::OpenApart,
        },
    }
}

/// The learned refinement stages after the decoder, by their variables' prefixes.
const REFINEMENT_STAGES: [&str; 3] = ["iterative.", "edge.", "fine."];

/// The parts that carry the second view: the attention blocks and the per-scale fusion.
const CROSS_VIEW_STAGES: [&str; 2] = ["attention.", "fusion."];

/// The learned fill of the pixels one camera does not see.
const LEARNED_FILL_STAGE: [&str; 1] = ["learned_fill."];

/// Adam over `vs` at learning rate `lr`, the refinement stages at `train.refinement_lr_scale` × it,
/// the cross-view stages at `train.cross_view_lr_scale` × it and the learned fill at
/// `train.learned_fill_lr_scale` × it.
pub(crate) fn optimiser(vs: &nn::VarStore, cfg: &RunConfig, lr: f64) -> Adam {
    let mut opt = Adam::new(vs, lr);
    let scaled = [
        ("refinement", &REFINEMENT_STAGES[..], cfg.train.refinement_lr_scale),
        ("cross-view", &CROSS_VIEW_STAGES[..], cfg.train.cross_view_lr_scale),
        ("learned fill", &LEARNED_FILL_STAGE[..], cfg.train.learned_fill_lr_scale),
    ];
    for (what, prefixes, scale) in scaled.into_iter().filter(|&(_, _, scale)| scale != 1.0) {
        let n = opt.scale_lr(prefixes, scale);
        tracing::info!("{n} {what} variables train at {scale}× the learning rate");
    }
    opt
}

/// A network in training: its weights, Adam's state and the step count, what `hnet train` and
/// `hnet demo` drive through [`train`].
pub struct Trainer {
    /// The run's settings (a resumed run keeps its checkpoint's seed).
    pub cfg: RunConfig,
    pub vs: nn::VarStore,
    pub net: HNet,
    pub opt: Adam,
    /// The proxy's frozen teacher, when `train.proxy_teacher` is `matcher`.
    pub matcher: Option<Matcher>,
    /// Optimiser steps taken.
    pub step: i64,
    /// The checkpoint this run continues, if it was resumed.
    pub resumed_from: Option<PathBuf>,
}

impl Trainer {
    /// A fresh network for `cfg`, initialised from its seed (and its pretrained encoder, if any).
    pub fn new(cfg: &RunConfig, device: Device) -> Result<Self> {
        check_fits(&cfg.model, cfg.train.batch_size, cfg.train.height, cfg.train.width, true, available_bytes())?;
        let vs = nn::VarStore::new(device);
        tch::manual_seed(cfg.train.seed as i64);
        let net = HNet::new(&vs.root(), &cfg.model);
        if let Some(p) = &cfg.train.pretrained_encoder {
            let n = crate::model::pretrained::load_encoder(&vs, Path::new(p))?;
            tracing::info!("loaded {n} pretrained encoder tensors from {p}");
        }
        if let Some(p) = &cfg.train.init_from {
            let dir = crate::checkpoint::resolve(Path::new(p)).context("train.init_from")?;
            let c = crate::model::pretrained::load_matching(&vs, &dir.join(MODEL_FILE))?;
            tracing::info!("started from {}: {} tensors copied", dir.display(), c.copied);
            if !c.missing.is_empty() {
                let names = crate::listing::some_of(&c.missing);
                tracing::info!("{} tensors it lacks start fresh: {names}", c.missing.len());
            }
            if !c.unused.is_empty() {
                let names = crate::listing::some_of(&c.unused);
                tracing::warn!("{} of its tensors this network has no place for: {names}", c.unused.len());
            }
        }
        let opt = optimiser(&vs, cfg, cfg.train.lr);
        let matcher = Matcher::for_run(cfg, device);
        Ok(Trainer { cfg: cfg.clone(), vs, net, opt, matcher, step: 0, resumed_from: None })
    }

    /// The run saved in checkpoint `dir` (with sidecar `meta`), continued under `cfg`: same
    /// weights, optimiser state, step and seed. Settings that cannot change mid-run are refused,
    /// and each training setting that changes is logged.
    pub fn resume(cfg: &RunConfig, dir: &Path, meta: &CheckpointMeta, device: Device) -> Result<Self> {
        // The stages without weights (post-processing) may change; the network may not.
        if meta.config.model.network_only() != cfg.model.network_only() {
            bail!(
                "--resume {}: its model config differs from this run's (variant `{}` vs `{}`)",
                dir.display(),
                meta.variant,
                cfg.variant
            );
        }
        for (key, then, now) in [
            ("train.height", meta.config.train.height, cfg.train.height),
            ("train.width", meta.config.train.width, cfg.train.width),
        ] {
            if then != now {
                bail!(
                    "--resume {}: `{key}` cannot change mid-run ({then} in the checkpoint, {now} now)",
                    dir.display()
                );
            }
        }
        let mut cfg = cfg.clone();
        cfg.train.seed = meta.config.train.seed;
        log_changed_settings(&meta.config, &cfg);
        check_fits(&cfg.model, cfg.train.batch_size, cfg.train.height, cfg.train.width, true, available_bytes())?;
        let mut vs = nn::VarStore::new(device);
        let net = HNet::new(&vs.root(), &cfg.model);
        vs.load(dir.join(MODEL_FILE)).with_context(|| format!("cannot load weights from {}", dir.display()))?;
        let mut opt = optimiser(&vs, &cfg, cfg.train.lr);
        opt.load(&dir.join(OPTIMIZER_FILE))?;
        tracing::info!("resuming from {} at step {}", dir.display(), meta.step);
        let matcher = Matcher::for_run(&cfg, device);
        Ok(Trainer { cfg, vs, net, opt, matcher, step: meta.step, resumed_from: Some(dir.to_path_buf()) })
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// One optimiser step on `batch` at learning rate `lr`.
    pub fn step(&mut self, batch: &Batch, lr: f64) -> Result<StepLoss> {
        self.opt.lr = lr;
        let loss = train_step(&self.net, self.matcher.as_ref(), &mut self.opt, &loss_config(&self.cfg), batch)?;
        self.step += 1;
        Ok(loss)
    }

    /// One validation pass of the network as it is now on `data` (at the training size): the full
    /// inference, and the network alone where stages without trained weights follow it.
    pub fn validation(&self, data: &dyn StereoDataset) -> Result<Validation> {
        let size = (self.cfg.train.height, self.cfg.train.width);
        let full = validate(&self.net, self.device(), data, size)?;
        let network_only = match self.net.cfg.has_post_processing() {
            true => Some(validate_with(&self.net, &self.net.cfg.network_only(), self.device(), data, size)?),
            false => None,
        };
        Ok(Validation { full, network_only })
    }

    /// A checkpoint of the run as it is now, `epoch` epochs in, under `run_dir`.
    pub fn save(&self, run_dir: &Path, epoch: usize) -> Result<PathBuf> {
        checkpoint::save(run_dir, &self.vs, Some(&self.opt), &CheckpointMeta::new(&self.cfg, epoch, self.step))
    }
}

/// Logs each training setting a resumed run changes from its checkpoint's.
fn log_changed_settings(then: &RunConfig, now: &RunConfig) {
    for (section, a, b) in
        [("model", json!(then.model), json!(now.model)), ("train", json!(then.train), json!(now.train))]
    {
        if let (Some(a), Some(b)) = (a.as_object(), b.as_object()) {
            for (key, new) in b {
                if a.get(key) != Some(new) {
                    let old = a.get(key).map_or("unset".into(), |v| v.to_string());
                    tracing::info!("resume: {section}.{key} {old} → {new}");
                }
            }
        }
    }
    if then.data != now.data {
        tracing::info!("resume: data {} → {}", then.data, now.data);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::{ModelConfig, Variant};

    #[test]
    fn the_cross_view_scale_reaches_every_attention_and_fusion_variable_and_nothing_else() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = HNet::new(&vs.root(), &ModelConfig::preset(Variant::Hnet));
        let names: Vec<String> = vs.variables().into_keys().collect();
        let carrying = names.iter().filter(|n| n.contains("attention") || n.contains("fusion")).count();
        let mut opt = Adam::new(&vs, 1e-4);
        let scaled = opt.scale_lr(&CROSS_VIEW_STAGES, 10.0);
        assert!(carrying > 0 && carrying < names.len(), "{carrying} of {}", names.len());
        assert_eq!(scaled, carrying, "variables named for attention or fusion: {carrying}");
    }

    #[test]
    fn the_two_choice_keys_name_where_the_learned_fill_s_choice_is_taught() {
        let taught = |train: &str| {
            let text = format!(r#"{{"variant":"hnet-plan","model":{{"learned_fill":8}},"train":{{{train}}}}}"#);
            loss_config(&RunConfig::from_json(&text, "test").unwrap()).learned_fill_choice
        };
        assert_eq!(taught(""), ChoiceTaught::Moved);
        assert_eq!(taught(r#""learned_fill_choice_where_open":true"#), ChoiceTaught::Open);
        let both = r#""learned_fill_choice_where_open":true,"learned_fill_choice_open_apart":true"#;
        assert_eq!(taught(both), ChoiceTaught::OpenApart);
    }
}
