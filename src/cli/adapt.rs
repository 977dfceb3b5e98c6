//! `hnet adapt`: fine-tunes a model on one rectified pair without labels (test-time adaptation),
//! saves the adapted checkpoint, writes its depth maps, and scores before/after against a
//! ground-truth disparity when one is given.
use crate::checkpoint::CheckpointMeta;
use crate::data::calib::RigCalib;
use crate::eval::disparity::{score_network_disparity, DisparityMetrics};
use crate::eval::disparity_gt::load_gt_disparity;
use crate::image_io::{load_rgb, require_file, write_bytes_atomic, write_depth_maps};
use crate::inference::load_model;
use crate::model::HNet;
use crate::train::adapt::{adapt, pair_photometric_loss, AdaptOptions};
use crate::train::checkpoint;
use anyhow::{bail, Context, Result};
use clap::Args;
use serde_json::json;
use std::path::PathBuf;
use tch::{nn, Tensor};

#[derive(Args, Debug)]
pub struct AdaptArgs {
    #[command(flatten)]
    pub start: super::start::ModelStart,
    /// Left image of the rectified pair (PNG or JPEG).
    #[arg(long)]
    pub left: PathBuf,
    /// Right image, the same size as the left.
    #[arg(long)]
    pub right: PathBuf,
    /// Fine-tuning steps.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// Output run folder: the adapted checkpoint, its depth maps and adapt_metrics.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Adam's learning rate (a config's per-stage scales multiply it).
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Random crop height (clipped to the image); the adapted model predicts the full image.
    #[arg(long, default_value_t = 256)]
    pub crop_height: i64,
    /// Random crop width (clipped to the image).
    #[arg(long, default_value_t = 320)]
    pub crop_width: i64,
    /// Crops per step.
    #[arg(long, default_value_t = 2)]
    pub batch: i64,
    /// Seed of the crops drawn and of a fresh network's weights.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Ground-truth disparity of the left image (PFM, PNG, .npy, .npz) to score before and after.
    #[arg(long = "gt-disp-file", visible_alias = "gt-disp", value_name = "FILE")]
    pub gt_disp: Option<PathBuf>,
    /// calib.json with fx, baseline (and Middlebury's doffs) for depth outputs and depth metrics.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// The stages to adapt and predict with (`--network-only`, `--fills-only`); the adapted
    /// checkpoint keeps the others off.
    #[command(flatten)]
    pub stages: super::StagesArg,
    /// The size the starting checkpoint is scored at before adapting (the adapted network
    /// predicts at the pair's own size).
    #[command(flatten)]
    pub size: super::SizeArg,
}

/// The left view's disparity scored against the ground truth, which must have a valid pixel.
fn score(pred_disp: &Tensor, gt: &Tensor, calib: Option<&RigCalib>) -> Result<DisparityMetrics> {
    score_network_disparity(pred_disp, gt, calib)?.context("the ground truth has no valid pixel")
}

pub fn run(args: AdaptArgs) -> Result<()> {
    require_file(&args.left, "left image")?;
    require_file(&args.right, "right image")?;
    let (left, right) = (load_rgb(&args.left)?, load_rgb(&args.right)?);
    if left.size() != right.size() {
        bail!(
            "pair sizes differ: {} is {:?} but {} is {:?}",
            args.left.display(),
            left.size(),
            args.right.display(),
            right.size()
        );
    }
    let gt = match &args.gt_disp {
        Some(p) => {
            let g = load_gt_disparity(p)?;
            if g.size() != left.size()[1..] {
                bail!("ground truth {} is {:?}, the left image {:?}", p.display(), g.size(), &left.size()[1..]);
            }
            Some(g)
        }
        None => None,
    };
    let calib = args.calib.as_deref().map(RigCalib::load).transpose()?;
    let (_, h, w) = left.size3()?;
    let device = crate::device::selected();
    // The band is a fraction of the input width, and crops are narrower than the pair: it stays
    // the same in the pair's pixels, a checkpoint's as it predicts the whole pair, a fresh
    // network's as it first trains, on the crop.
    let crop_share = args.crop_width.clamp(1, w) as f64 / w as f64;
    // Start: a checkpoint (scored as it would normally predict) or a fresh network.
    let (vs, mut net, cfg, before_disp) = match &args.start.checkpoint {
        Some(p) => {
            let m = load_model(p, device)?.at_size(args.size.size.unwrap_or(crate::inference::InputSize::Native));
            let m = m.with_stages(args.stages.stages());
            let before = m.predict_pair(&left, &right)?.0;
            let mut cfg = m.meta.config;
            cfg.model = m.net.cfg.clone();
            (m.vs, m.net, cfg, before)
        }
        None => {
            let mut cfg = args.start.fresh_config()?;
            cfg.model = cfg.model.with_stages(args.stages.stages());
            tch::manual_seed(args.seed as i64);
            let vs = nn::VarStore::new(device);
            let mut net = HNet::new(&vs.root(), &cfg.model);
            net.set_disparity_band(cfg.model.disparity_band * crop_share);
            cfg.model.disparity_band = net.cfg.disparity_band;
            let before = net.predict_pair_at(&left, &right, (left.size()[1], left.size()[2]), device).0;
            (vs, net, cfg, before)
        }
    };
    // Scored against a ground truth with post-processing on, the network alone is scored too:
    // what adapting taught the weights.
    let alone_disp = |net: &HNet| {
        let stages = net.cfg.network_only();
        (gt.is_some() && net.cfg.has_post_processing())
            .then(|| net.predict_pair_with(&stages, &left, &right, (h, w), device).0)
    };
    let before_alone = alone_disp(&net);
    let (l, r) = (left.to_device(device), right.to_device(device));
    let loss_before = pair_photometric_loss(&net, &cfg, &l, &r);
    let opts = AdaptOptions {
        steps: args.steps,
        lr: args.lr,
        crop: (args.crop_height, args.crop_width),
        batch: args.batch,
        seed: args.seed,
        progress: true,
    };
    let band = net.cfg.disparity_band;
    let on_crops = (band / crop_share).min(1.0);
    if crop_share < 1.0 && band > 0.0 {
        tracing::info!(
            "band: {:.0} px, model.disparity_band {band:.4} of the pair, {on_crops:.4} of a crop",
            band * w as f64
        );
    }
    net.set_disparity_band(on_crops);
    let losses = adapt(&vs, &net, &cfg, &l, &r, &opts)?;
    net.set_disparity_band(band);
    let loss_after = pair_photometric_loss(&net, &cfg, &l, &r);
    // The adapted network predicts at the pair's native size.
    let meta = CheckpointMeta::new(&cfg, 0, losses.len() as i64).with_input_size(h, w);
    let ckpt = checkpoint::save(&args.out, &vs, None, &meta)?;
    let (after_disp, _) = net.predict_pair_at(&left, &right, (h, w), device);
    let stem = args.left.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "pair".into());
    write_depth_maps(&args.out, &stem, &calib.clone().unwrap_or_default().metric_depth(&after_disp, w))?;
    println!("photometric loss on the whole pair: {loss_before:.4} -> {loss_after:.4}");
    let mut report = json!({"steps": losses.len(), "photometric_before": loss_before, "photometric_after": loss_after});
    if let Some(g) = &gt {
        let before = score(&before_disp, g, calib.as_ref())?;
        let after = score(&after_disp, g, calib.as_ref())?;
        let mut rows = vec![("before", "before", before), ("after", "after", after)];
        if let (Some(b), Some(a)) = (&before_alone, alone_disp(&net)) {
            rows.push(("network alone, before", "before_network_only", score(b, g, calib.as_ref())?));
            rows.push(("network alone, after", "after_network_only", score(&a, g, calib.as_ref())?));
        }
        println!("disparity vs ground truth   EPE px  bad-1 %  bad-2 %  bad-3 %    D1 %");
        for (name, key, m) in rows {
            println!("  {name:<26} {:>6.2} {:>8.2} {:>8.2} {:>8.2} {:>7.2}", m.epe, m.bad1, m.bad2, m.bad3, m.d1);
            report[key] = serde_json::to_value(m)?;
        }
    }
    let text = serde_json::to_string_pretty(&report)?;
    write_bytes_atomic(&args.out.join("adapt_metrics.json"), text)?;
    println!("adapted checkpoint: {}", ckpt.display());
    println!("depth map: {}", args.out.join(format!("{stem}_depth.png")).display());
    Ok(())
}
