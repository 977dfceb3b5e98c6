//! Test-time self-supervised adaptation to one scene: fine-tune on random crops of a single pair
//! (flips that swap the views), with the same loss as training (§3.4's photometric + smoothness,
//! and the config's other terms) and the same per-stage learning-rate scales.
//! Crops keep the full image's disparity units (`disparity_width` = the full width), so the
//! adapted network predicts the whole image at its native size.
use super::matcher::Matcher;
use super::trainer::{loss_config, optimiser, train_step, Batch};
use crate::config::RunConfig;
use crate::loss::{stereo_loss, LossConfig};
use crate::model::hnet::MIN_INPUT_SIDE;
use crate::model::HNet;
use crate::progress::Progress;
use crate::rng::Rng;
use anyhow::{bail, Context, Result};
use tch::{nn, Kind, Tensor};

#[derive(Clone, Debug)]
pub struct AdaptOptions {
    pub steps: usize,
    pub lr: f64,
    /// Crop (height, width); clipped to the image.
    pub crop: (i64, i64),
    pub batch: i64,
    pub seed: u64,
    pub progress: bool,
}

/// The loss configuration for a pair `width` pixels wide, whatever the crop.
pub fn adapt_loss_config(cfg: &RunConfig, width: i64) -> LossConfig {
    LossConfig { disparity_width: Some(width), ..loss_config(cfg) }
}

/// Eq. 9 on the whole pair `[3, H, W]` (no gradient): the photometric part, for before/after checks.
pub fn pair_photometric_loss(net: &HNet, cfg: &RunConfig, left: &Tensor, right: &Tensor) -> f64 {
    let (l, r) = (left.unsqueeze(0), right.unsqueeze(0));
    let lc = adapt_loss_config(cfg, left.size()[2]);
    tch::no_grad(|| {
        let disps = net.forward_t(&l, &r, crate::model::Mode::Infer).loss_disps(lc.scales);
        stereo_loss(&lc, &disps, &l, &r).photometric
    })
}

/// The proxy's frozen matcher, when the config has one, matching within `net`'s band: a fresh
/// matcher's preset band is a fraction of the crop, the adapted network's may be one of the pair.
fn teacher_for(net: &HNet, cfg: &RunConfig, device: tch::Device) -> Option<Matcher> {
    let mut matcher = Matcher::for_run(cfg, device)?;
    if net.cfg.disparity_band > 0.0 {
        matcher.set_disparity_band(net.cfg.disparity_band);
    }
    Some(matcher)
}

/// Fine-tunes `net` (variables in `vs`) on the pair; returns the loss of every step.
pub fn adapt(
    vs: &nn::VarStore,
    net: &HNet,
    cfg: &RunConfig,
    left: &Tensor,
    right: &Tensor,
    opts: &AdaptOptions,
) -> Result<Vec<f64>> {
    HNet::check_pair(left, right)?;
    let (_, h, w) = left.size3()?;
    let (ch, cw) = (opts.crop.0.min(h), opts.crop.1.min(w));
    if ch < MIN_INPUT_SIDE || cw < MIN_INPUT_SIDE {
        bail!("the image and the crop must be at least {MIN_INPUT_SIDE}x{MIN_INPUT_SIDE} pixels, got a {cw}x{ch} crop of {w}x{h}");
    }
    let avail = crate::model::memory::available_bytes();
    crate::model::memory::check_fits(&cfg.model, opts.batch, ch, cw, true, avail)?;
    crate::model::memory::check_fits(&cfg.model, 1, h, w, false, avail)
        .context("predicting the whole pair after adaptation")?;
    let lc = adapt_loss_config(cfg, w);
    let mut opt = optimiser(vs, cfg, opts.lr);
    let dev = vs.device();
    let matcher = teacher_for(net, cfg, dev);
    let bar = if opts.progress { Progress::new("adapting", opts.steps, "steps") } else { Progress::hidden() };
    let mut losses = Vec::with_capacity(opts.steps);
    for step in 0..opts.steps {
        let mut rng = Rng::for_item(opts.seed, step as u64);
        let (mut ls, mut rs) = (Vec::new(), Vec::new());
        for _ in 0..opts.batch {
            let (y0, x0) = (rng.below((h - ch + 1) as usize) as i64, rng.below((w - cw + 1) as usize) as i64);
            let crop = |t: &Tensor| t.narrow(1, y0, ch).narrow(2, x0, cw);
            let (l, r) = (crop(left), crop(right));
            // A mirrored right view is a valid left view of the mirrored scene.
            let (l, r) = if rng.chance(0.5) { (r.flip([2]), l.flip([2])) } else { (l, r) };
            ls.push(l);
            rs.push(r);
        }
        let (l, r) = (
            Tensor::stack(&ls, 0).to_kind(Kind::Float).to_device(dev),
            Tensor::stack(&rs, 0).to_kind(Kind::Float).to_device(dev),
        );
        let loss = train_step(net, matcher.as_ref(), &mut opt, &lc, &Batch::plain(&l, &r))
            .map_err(|e| e.context(format!("adaptation step {step}")))?
            .total;
        losses.push(loss);
        bar.inc(|| format!("loss {loss:.4}"));
    }
    bar.finish();
    Ok(losses)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Variant;
    use crate::loss::proxy::ProxyTeacher;

    fn matcher_config() -> RunConfig {
        let mut cfg = RunConfig::for_variant(Variant::Hnet);
        cfg.train.proxy_weight = 0.5;
        cfg.train.proxy_teacher = ProxyTeacher::Matcher;
        cfg
    }

    #[test]
    fn the_matcher_matches_within_the_adapted_networks_band() {
        let cfg = matcher_config();
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let mut model = crate::config::ModelConfig::preset(Variant::HnetPlan);
        model.disparity_band = 0.45;
        let net = HNet::new(&vs.root(), &model);
        let preset = Matcher::for_run(&cfg, tch::Device::Cpu).expect("the config has a matcher");
        assert!(
            (preset.disparity_band() - 0.45).abs() > 0.1,
            "the preset's band must differ for the test to mean anything"
        );
        let teacher = teacher_for(&net, &cfg, tch::Device::Cpu).expect("the config has a matcher");
        assert_eq!(teacher.disparity_band(), 0.45);
    }

    #[test]
    fn a_network_without_a_band_leaves_the_matchers_own() {
        let cfg = matcher_config();
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let net = HNet::new(&vs.root(), &cfg.model);
        assert_eq!(net.cfg.disparity_band, 0.0);
        let teacher = teacher_for(&net, &cfg, tch::Device::Cpu).expect("the config has a matcher");
        let preset = Matcher::for_run(&cfg, tch::Device::Cpu).expect("the config has a matcher");
        assert_eq!(teacher.disparity_band(), preset.disparity_band());
        assert!(teacher.disparity_band() > 0.0);
    }
}
