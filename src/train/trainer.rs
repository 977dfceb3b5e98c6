//! The training loop of §3.4/§4.1: Adam, a step learning-rate schedule, view-synthesis loss on
//! both views, augmentation, validation each epoch, JSON-lines metrics, checkpoints and resume.
use super::adam::Adam;
use super::checkpoint::{self, CheckpointMeta};
use super::validate::validate;
use crate::config::RunConfig;
use crate::data::augmentation::Augmentation;
use crate::data::StereoDataset;
use crate::eval::metrics::DepthMetrics;
use crate::image_io::{resize_bilinear, write_bytes_atomic};
use crate::loss::{stereo_loss, LossConfig};
use crate::model::memory::{available_bytes, check_fits};
use crate::model::HNet;
use crate::profile::time;
use crate::rng::Rng;
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use tch::{nn, Device, Tensor};

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Makes Ctrl-C request a checkpoint and a clean stop instead of killing the process.
pub fn install_interrupt_handler() {
    let _ = ctrlc::set_handler(|| {
        if INTERRUPTED.swap(true, Ordering::SeqCst) {
            std::process::exit(130); // a second Ctrl-C exits at once
        }
        eprintln!("\ninterrupt: saving a checkpoint, then stopping (Ctrl-C again to quit now)");
    });
}

pub struct TrainOptions {
    pub config: RunConfig,
    pub run_dir: PathBuf,
    /// A run or checkpoint folder to continue from (same step, same optimiser state).
    pub resume: Option<PathBuf>,
    /// Stop after this many optimiser steps in total (None = all epochs).
    pub max_steps: Option<i64>,
    /// Stop (with a checkpoint and a validation) once training has run this long, for
    /// equal-time comparisons and CPU budgets.
    pub max_minutes: Option<f64>,
    pub progress: bool,
    pub device: Device,
}

pub struct TrainSummary {
    pub steps: i64,
    pub epochs: usize,
    pub checkpoint: PathBuf,
    pub val: Option<DepthMetrics>,
    pub interrupted: bool,
}

/// Learning rate at `epoch`: `lr`, multiplied by `lr_decay` from `lr_decay_epoch` on.
pub fn learning_rate(cfg: &crate::config::TrainConfig, epoch: usize) -> f64 {
    if epoch >= cfg.lr_decay_epoch { cfg.lr * cfg.lr_decay } else { cfg.lr }
}

/// Deterministic order of training pairs in `epoch` (Fisher–Yates from the run's seed).
fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng = Rng::for_item(seed, epoch as u64);
    for i in (1..n).rev() {
        order.swap(i, rng.below(i + 1));
    }
    order
}

struct Batch {
    left: Tensor,
    right: Tensor,
    left_in: Tensor,
    right_in: Tensor,
}

fn load_batch(data: &dyn StereoDataset, order: &[usize], step: i64, cfg: &RunConfig, device: Device) -> Result<Batch> {
    let t = &cfg.train;
    let aug = Augmentation { flip_prob: t.flip_prob, color_jitter: t.color_jitter };
    let mut rng = Rng::for_item(t.seed ^ 0x5EED_A06E, step as u64);
    let spe = steps_per_epoch(t, data.pairs_per_epoch());
    let within = (step as usize) % spe;
    let (mut l, mut r, mut li, mut ri) = (vec![], vec![], vec![], vec![]);
    for k in 0..t.batch_size as usize {
        let idx = order[(within * t.batch_size as usize + k) % order.len()];
        let pair = data.get(idx).with_context(|| format!("loading training pair {idx}"))?;
        let a = aug.apply(&resize_bilinear(&pair.left, t.height, t.width), &resize_bilinear(&pair.right, t.height, t.width), &mut rng);
        l.push(a.left);
        r.push(a.right);
        li.push(a.left_in);
        ri.push(a.right_in);
    }
    let st = |v: Vec<Tensor>| Tensor::stack(&v, 0).to_device(device);
    Ok(Batch { left: st(l), right: st(r), left_in: st(li), right_in: st(ri) })
}

/// Steps of one epoch: the config's, or one pass over `n` distinct pairs.
pub fn steps_per_epoch(t: &crate::config::TrainConfig, n: usize) -> usize {
    if t.steps_per_epoch > 0 { t.steps_per_epoch } else { (n / t.batch_size as usize).max(1) }
}

/// One optimiser step on a batch; returns (total, photometric, smoothness).
pub fn train_step(net: &HNet, opt: &mut Adam, loss_cfg: &LossConfig, left_in: &Tensor, right_in: &Tensor, left: &Tensor, right: &Tensor) -> Result<(f64, f64, f64)> {
    let out = net.forward_crop(left_in, right_in, true, loss_cfg.disparity_width.unwrap_or(left_in.size()[3]));
    let disps = out.loss_disps(loss_cfg.scales);
    let terms = time("loss", || stereo_loss(loss_cfg, &disps, left, right));
    let total = terms.total.double_value(&[]);
    if !total.is_finite() {
        bail!("non-finite loss ({total})");
    }
    opt.zero_grad();
    time("backward", || terms.total.backward());
    time("optimiser", || opt.step())?;
    Ok((total, terms.photometric, terms.smoothness))
}

pub fn loss_config(cfg: &RunConfig) -> LossConfig {
    LossConfig { ssim_weight: cfg.train.ssim_weight, smoothness: cfg.train.smoothness, scales: cfg.train.scales, automask: cfg.train.automask, disparity_width: None }
}

/// Logs each training setting a resumed run changes from its checkpoint's.
fn log_changed_settings(then: &RunConfig, now: &RunConfig) {
    let (a, b) = (json!(then.train), json!(now.train));
    if let (Some(a), Some(b)) = (a.as_object(), b.as_object()) {
        for (key, new) in b {
            if a.get(key) != Some(new) {
                tracing::info!("resume: train.{key} {} → {new}", a.get(key).map_or("unset".into(), |v| v.to_string()));
            }
        }
    }
    if then.data != now.data {
        tracing::info!("resume: data {} → {}", then.data, now.data);
    }
}

/// Drops the metrics a crashed run logged after the checkpoint it resumes from (and a line torn
/// by the crash), so the log reads as one unbroken run.
fn truncate_metrics(path: &Path, step: i64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: String = text
        .lines()
        .filter(|l| serde_json::from_str::<serde_json::Value>(l).ok().and_then(|v| v["step"].as_i64()).is_some_and(|s| s <= step))
        .map(|l| format!("{l}\n"))
        .collect();
    write_bytes_atomic(path, kept)
}

fn append_jsonl(path: &Path, value: &serde_json::Value) -> Result<()> {
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path)
        .with_context(|| format!("cannot open metrics log {}", path.display()))?;
    writeln!(f, "{value}").with_context(|| format!("cannot write metrics log {}", path.display()))
}

/// Prints above the progress bar, or plainly when the bar is hidden (not a terminal, or off).
fn say(bar: &ProgressBar, msg: String) {
    if bar.is_hidden() {
        println!("{msg}");
    } else {
        bar.println(msg);
    }
}

/// Trains on `train_set`, validating on `val_set` at each epoch end.
pub fn train(opts: &TrainOptions, train_set: &dyn StereoDataset, val_set: Option<&dyn StereoDataset>) -> Result<TrainSummary> {
    if train_set.is_empty() {
        bail!("training set `{}` is empty", train_set.describe());
    }
    let t = &opts.config.train;
    check_fits(&opts.config.model, t.batch_size, t.height, t.width, true, available_bytes())?;
    std::fs::create_dir_all(&opts.run_dir).with_context(|| format!("cannot create run folder {}", opts.run_dir.display()))?;
    let mut cfg = opts.config.clone();
    let mut vs = nn::VarStore::new(opts.device);
    let mut start_step = 0i64;
    let net;
    let mut opt;
    let mut resumed_from = None;
    if let Some(resume) = &opts.resume {
        let dir = checkpoint::resolve_resume(resume)?;
        let meta = checkpoint::load_meta(&dir)?;
        if meta.config.model != cfg.model {
            bail!("--resume {}: its model config differs from this run's (variant `{}` vs `{}`)", dir.display(), meta.variant, cfg.variant);
        }
        for (key, then, now) in [("train.height", meta.config.train.height, cfg.train.height), ("train.width", meta.config.train.width, cfg.train.width)] {
            if then != now {
                bail!("--resume {}: `{key}` cannot change mid-run ({then} in the checkpoint, {now} now)", dir.display());
            }
        }
        cfg.train.seed = meta.config.train.seed;
        log_changed_settings(&meta.config, &cfg);
        net = HNet::new(&vs.root(), &cfg.model);
        vs.load(dir.join(checkpoint::MODEL_FILE)).with_context(|| format!("cannot load weights from {}", dir.display()))?;
        opt = Adam::new(&vs, cfg.train.lr);
        opt.load(&dir.join(checkpoint::OPTIMIZER_FILE))?;
        start_step = meta.step;
        tracing::info!("resuming from {} at step {}", dir.display(), start_step);
        resumed_from = Some(dir);
    } else {
        tch::manual_seed(cfg.train.seed as i64);
        net = HNet::new(&vs.root(), &cfg.model);
        if let Some(p) = &cfg.train.pretrained_encoder {
            let n = crate::model::pretrained::load_encoder(&vs, Path::new(p))?;
            tracing::info!("loaded {n} pretrained encoder tensors from {p}");
        }
        opt = Adam::new(&vs, cfg.train.lr);
    }
    let t = cfg.train.clone();
    let loss_cfg = loss_config(&cfg);
    let spe = steps_per_epoch(&t, train_set.pairs_per_epoch());
    let total_steps = (spe * t.epochs) as i64;
    let end_step = opts.max_steps.map_or(total_steps, |m| m.min(total_steps));
    let log = opts.run_dir.join("metrics.jsonl");
    write_bytes_atomic(&opts.run_dir.join("config.json"), serde_json::to_string_pretty(&cfg)?)?;
    if resumed_from.is_some() {
        truncate_metrics(&log, start_step)?;
    }
    tracing::info!("training `{}` on {} ({} steps/epoch, {} epochs, batch {}, {}x{})", cfg.variant, train_set.describe(), spe, t.epochs, t.batch_size, t.width, t.height);

    let meta_at = |step: i64| CheckpointMeta::new(&cfg, step as usize / spe, step);
    let bar = if opts.progress { ProgressBar::new((end_step - start_step).max(0) as u64) } else { ProgressBar::hidden() };
    bar.set_style(ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps {msg}").unwrap());
    // A fresh run saves its start, so that a crash before the first checkpoint can resume; a
    // resumed run already has that checkpoint (saving it again would only risk it).
    let mut last_ckpt = match resumed_from {
        Some(dir) => dir,
        None => checkpoint::save(&opts.run_dir, &vs, Some(&opt), &meta_at(start_step))?,
    };
    let mut val = None;
    let mut order_epoch = usize::MAX;
    let mut order = Vec::new();
    let started = Instant::now();
    let mut step = start_step;
    let mut interrupted = false;
    while step < end_step {
        if INTERRUPTED.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        if opts.max_minutes.is_some_and(|m| started.elapsed().as_secs_f64() >= 60.0 * m) {
            if step > start_step {
                last_ckpt = checkpoint::save(&opts.run_dir, &vs, Some(&opt), &meta_at(step))?;
                if let Some(v) = val_set {
                    let m = validate(&net, opts.device, v, (t.height, t.width))?;
                    say(&bar, format!("time limit at step {step}: validation:\n{}", m.table()));
                    append_jsonl(&log, &json!({"step": step, "epoch": step as usize / spe, "val": m}))?;
                    val = Some(m);
                }
            }
            break;
        }
        let epoch = step as usize / spe;
        if epoch != order_epoch {
            order = epoch_order(train_set.len(), t.seed, epoch);
            order_epoch = epoch;
        }
        opt.lr = learning_rate(&t, epoch);
        // libtorch's own generator, seeded per step, so a resumed run draws what an unbroken one does.
        tch::manual_seed((t.seed.wrapping_mul(0x9E37_79B9).wrapping_add(step as u64) >> 1) as i64);
        let b = load_batch(train_set, &order, step, &cfg, opts.device)?;
        let (loss, photo, smooth) = train_step(&net, &mut opt, &loss_cfg, &b.left_in, &b.right_in, &b.left, &b.right)
            .map_err(|e| e.context(format!("training stopped at step {step} (epoch {epoch}); the last good checkpoint is {}", last_ckpt.display())))?;
        step += 1;
        let rate = ((step - start_step) * t.batch_size) as f64 / started.elapsed().as_secs_f64();
        bar.inc(1);
        bar.set_message(format!("epoch {epoch} loss {loss:.4} {rate:.1} pairs/s"));
        if bar.is_hidden() && opts.progress && step % 20 == 0 {
            // No terminal (a log file, CI): a line now and then instead of the bar.
            tracing::info!("step {step}/{end_step} epoch {epoch} loss {loss:.4} {rate:.2} pairs/s");
        }
        append_jsonl(&log, &json!({"step": step, "epoch": epoch, "loss": loss, "photometric": photo, "smoothness": smooth, "lr": opt.lr, "pairs_per_s": rate}))?;
        let epoch_done = (step as usize).is_multiple_of(spe);
        if epoch_done || step == end_step || (t.checkpoint_every > 0 && (step as usize).is_multiple_of(t.checkpoint_every)) {
            last_ckpt = checkpoint::save(&opts.run_dir, &vs, Some(&opt), &meta_at(step))?;
        }
        if epoch_done || step == end_step {
            if let Some(v) = val_set {
                let m = validate(&net, opts.device, v, (t.height, t.width))?;
                say(&bar, format!("step {step} epoch {epoch} validation:\n{}", m.table()));
                append_jsonl(&log, &json!({"step": step, "epoch": epoch, "val": m}))?;
                val = Some(m);
            }
        }
    }
    if interrupted {
        last_ckpt = checkpoint::save(&opts.run_dir, &vs, Some(&opt), &meta_at(step))?;
        say(&bar, format!("interrupted at step {step}: checkpoint {}", last_ckpt.display()));
    }
    bar.finish_and_clear();
    Ok(TrainSummary { steps: step, epochs: step as usize / spe, checkpoint: last_ckpt, val, interrupted })
}
