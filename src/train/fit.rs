//! The training loop of §4.1: epochs of shuffled, augmented batches, the step learning-rate
//! schedule, validation at each epoch end, JSON-lines metrics, checkpoints, time limits and Ctrl-C.
use super::matcher::Matcher;
use super::trainer::{Batch, StepLoss, Trainer};
use super::validate::Validation;
use crate::config::RunConfig;
use crate::data::augmentation::Augmentation;
use crate::data::StereoDataset;
use crate::eval::metrics::DepthMetrics;
use crate::image_io::{resize_bilinear, write_bytes_atomic};
use crate::model::depth::pixels_to_disp;
use crate::progress::Progress;
use crate::rng::Rng;
use anyhow::{bail, Context, Result};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use tch::{Device, Kind, Tensor};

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

/// How long [`train`] runs and what it shows; the run itself is a [`Trainer`].
pub struct TrainOptions {
    /// Where checkpoints, `config.json` and `metrics.jsonl` go.
    pub run_dir: PathBuf,
    /// Stop after this many optimiser steps in total (None = all epochs).
    pub max_steps: Option<i64>,
    /// Stop (with a checkpoint and a validation) once training has run this long, for
    /// equal-time comparisons and CPU budgets.
    pub max_minutes: Option<f64>,
    pub progress: bool,
}

/// A new run's folder when none is named: `runs/<name>-<unix time>`.
/// A fresh run may not start in a folder that holds a run's checkpoints: it would overwrite them
/// and mix its metrics into theirs.
pub fn refuse_existing_run(run_dir: &Path) -> Result<()> {
    if run_dir.join("checkpoints").join("latest").is_file() {
        bail!(
            "run folder {} already holds a run's checkpoints: continue it with `--resume {}`, or give another --run-dir",
            run_dir.display(),
            run_dir.display()
        );
    }
    Ok(())
}

pub fn default_run_dir(name: &str) -> PathBuf {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    PathBuf::from("runs").join(format!("{name}-{secs}"))
}

pub struct TrainSummary {
    pub steps: i64,
    pub epochs: usize,
    pub checkpoint: PathBuf,
    /// The validation before the first step, for a run that started at step 0.
    pub start: Option<Validation>,
    /// The last validation, if the run reached one.
    pub val: Option<Validation>,
    pub interrupted: bool,
}

/// Learning rate at `epoch`: `lr`, multiplied by `lr_decay` from `lr_decay_epoch` on.
pub fn learning_rate(cfg: &crate::config::TrainConfig, epoch: usize) -> f64 {
    if epoch >= cfg.lr_decay_epoch {
        cfg.lr * cfg.lr_decay
    } else {
        cfg.lr
    }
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

/// Batch `step` of the epoch in `order`, augmented. With a matcher, each pair's teacher
/// disparities (taught once per pair, [`Matcher::teach_pair`]) are carried through the
/// augmentation into the batch, and so is where its images repeat when the proxy decides there
/// (`train.proxy_decides_repeated`, [`Matcher::repeated_pair`]).
fn load_batch(
    data: &dyn StereoDataset,
    order: &[usize],
    step: i64,
    cfg: &RunConfig,
    matcher: Option<&Matcher>,
    device: Device,
) -> Result<Batch> {
    let t = &cfg.train;
    let aug = Augmentation { flip_prob: t.flip_prob, color_jitter: t.color_jitter, right_shift_px: t.right_shift_px };
    let mut rng = Rng::for_item(t.seed ^ 0x5EED_A06E, step as u64);
    let spe = steps_per_epoch(t, data.pairs_per_epoch());
    let within = (step as usize) % spe;
    let (mut l, mut r, mut li, mut ri) = (vec![], vec![], vec![], vec![]);
    let (mut teach_l, mut teach_r) = (vec![], vec![]);
    let (mut repeat_l, mut repeat_r) = (vec![], vec![]);
    for k in 0..t.batch_size as usize {
        let idx = order[(within * t.batch_size as usize + k) % order.len()];
        let pair = data.get(idx).with_context(|| format!("loading training pair {idx}"))?;
        let (left, right) =
            (resize_bilinear(&pair.left, t.height, t.width), resize_bilinear(&pair.right, t.height, t.width));
        let (a, applied) = aug.apply_recorded(&left, &right, &mut rng);
        if let Some(m) = matcher {
            let taught = m.teach_pair(idx, &left, &right, t.width, t.proxy_fill);
            let d = applied.disparities(&taught, pixels_to_disp(1.0, t.width));
            teach_l.push(d.get(0));
            teach_r.push(d.get(1));
            if t.proxy_decides_repeated {
                let repeated = m.repeated_pair(idx, &left, &right, cfg.model.disparity_band).to_kind(Kind::Float);
                let carried = applied.disparities(&repeated, 0.0).gt(0.5);
                repeat_l.push(carried.get(0));
                repeat_r.push(carried.get(1));
            }
        }
        l.push(a.left);
        r.push(a.right);
        li.push(a.left_in);
        ri.push(a.right_in);
    }
    let st = |v: Vec<Tensor>| Tensor::stack(&v, 0).to_device(device);
    let teacher = matcher.map(|_| Tensor::cat(&[st(teach_l), st(teach_r)], 0));
    let repeated = (!repeat_l.is_empty()).then(|| Tensor::cat(&[st(repeat_l), st(repeat_r)], 0));
    Ok(Batch { left: st(l), right: st(r), left_in: st(li), right_in: st(ri), teacher, repeated })
}

/// Steps of one epoch: the config's, or one pass over `n` distinct pairs.
pub fn steps_per_epoch(t: &crate::config::TrainConfig, n: usize) -> usize {
    if t.steps_per_epoch > 0 {
        t.steps_per_epoch
    } else {
        (n / t.batch_size as usize).max(1)
    }
}

/// Drops the metrics a crashed run logged after the checkpoint it resumes from (and a line torn
/// by the crash), so the log reads as one unbroken run.
fn truncate_metrics(path: &Path, step: i64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: String = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["step"].as_i64())
                .is_some_and(|s| s <= step)
        })
        .map(|l| format!("{l}\n"))
        .collect();
    write_bytes_atomic(path, kept)
}

/// What a run shows and records: a progress bar (without a terminal, a line every 20 steps
/// instead) and one JSON line per step and per validation in `metrics.jsonl`.
struct RunLog {
    path: PathBuf,
    bar: Progress,
    steps: (i64, i64),
    batch: i64,
    started: Instant,
}

impl RunLog {
    /// The log of a run going from step `steps.0` to `steps.1`; a resumed run's log loses what a
    /// crash logged after its checkpoint.
    fn open(run_dir: &Path, resumed: bool, steps: (i64, i64), batch: i64, progress: bool) -> Result<Self> {
        let path = run_dir.join("metrics.jsonl");
        if resumed {
            truncate_metrics(&path, steps.0)?;
        }
        let bar = if progress {
            Progress::new("training", (steps.1 - steps.0).max(0) as usize, "steps")
        } else {
            Progress::hidden()
        };
        Ok(RunLog { path, bar, steps, batch, started: Instant::now() })
    }

    fn append(&self, value: &serde_json::Value) -> Result<()> {
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.path)
            .with_context(|| format!("cannot open metrics log {}", self.path.display()))?;
        writeln!(f, "{value}").with_context(|| format!("cannot write metrics log {}", self.path.display()))
    }

    /// Prints above the progress bar, or plainly when the bar is hidden (not a terminal, or off).
    fn say(&self, msg: String) {
        self.bar.println(&msg);
    }

    /// After optimiser step `step` (1-based) of `epoch`, at learning rate `lr`.
    fn step(&self, step: i64, epoch: usize, loss: &StepLoss, lr: f64) -> Result<()> {
        let rate = ((step - self.steps.0) * self.batch) as f64 / self.started.elapsed().as_secs_f64();
        self.bar
            .inc(|| format!("(step {step}/{}) epoch {epoch} loss {:.4} {rate:.1} pairs/s", self.steps.1, loss.total));
        let mut line = json!({"step": step, "epoch": epoch, "loss": loss.total, "photometric": loss.photometric, "smoothness": loss.smoothness, "lr": lr, "pairs_per_s": rate});
        if let Some((proxy, coverage)) = loss.proxy {
            line["proxy"] = json!(proxy);
            line["proxy_coverage"] = json!(coverage);
        }
        if let Some(term) = loss.candidate_choice {
            line["candidate_choice"] = json!(term);
        }
        if let Some(term) = loss.lr_consistency {
            line["lr_consistency"] = json!(term);
        }
        if let Some(term) = loss.census {
            line["census"] = json!(term);
        }
        if let Some(term) = loss.learned_fill {
            line["learned_fill"] = json!(term);
        }
        self.append(&line)
    }

    /// A validation after `step` steps, printed with `what` before it; `network_only` is the same
    /// validation with the stages that have no trained weights off, for networks that have some.
    fn validation(
        &self,
        step: i64,
        epoch: usize,
        m: &DepthMetrics,
        network_only: Option<&DepthMetrics>,
        what: String,
    ) -> Result<()> {
        self.say(format!("{what} validation:\n{}", m.table()));
        let mut line = json!({"step": step, "epoch": epoch, "val": m});
        if let Some(n) = network_only {
            self.say(format!("the same, network only (--network-only):\n{}", n.table()));
            line["val_network_only"] = json!(n);
        }
        self.append(&line)
    }

    fn minutes(&self) -> f64 {
        self.started.elapsed().as_secs_f64() / 60.0
    }
}

/// Trains `trainer` on `train_set` until its epochs (or `opts`' limits) are done, validating on
/// `val_set` before the first step of a fresh run, at each epoch end and at the last step, logging
/// each step to `metrics.jsonl` and saving checkpoints at epoch ends, every `checkpoint_every`
/// steps, at the end and on Ctrl-C.
pub fn train(
    opts: &TrainOptions,
    trainer: &mut Trainer,
    train_set: &dyn StereoDataset,
    val_set: Option<&dyn StereoDataset>,
) -> Result<TrainSummary> {
    if train_set.is_empty() {
        bail!("training set `{}` is empty", train_set.describe());
    }
    std::fs::create_dir_all(&opts.run_dir)
        .with_context(|| format!("cannot create run folder {}", opts.run_dir.display()))?;
    let t = trainer.cfg.train.clone();
    let spe = steps_per_epoch(&t, train_set.pairs_per_epoch());
    let total_steps = (spe * t.epochs) as i64;
    let end_step = opts.max_steps.map_or(total_steps, |m| m.min(total_steps));
    let start_step = trainer.step;
    write_bytes_atomic(&opts.run_dir.join("config.json"), serde_json::to_string_pretty(&trainer.cfg)?)?;
    let log = RunLog::open(
        &opts.run_dir,
        trainer.resumed_from.is_some(),
        (start_step, end_step),
        t.batch_size,
        opts.progress,
    )?;
    tracing::info!(
        "training `{}` on {} ({} steps/epoch, {} epochs, batch {}, {}x{})",
        trainer.cfg.variant,
        train_set.describe(),
        spe,
        t.epochs,
        t.batch_size,
        t.width,
        t.height
    );

    let save = |tr: &Trainer| tr.save(&opts.run_dir, tr.step as usize / spe);
    let validate = |tr: &Trainer, epoch: usize, what: String| -> Result<Option<Validation>> {
        let Some(v) = val_set else { return Ok(None) };
        let m = tr.validation(v)?;
        log.validation(tr.step, epoch, &m.full, m.network_only.as_ref(), what)?;
        Ok(Some(m))
    };
    // A fresh run saves its start, so that a crash before the first checkpoint can resume; a
    // resumed run already has that checkpoint (saving it again would only risk it).
    let mut last_ckpt = match &trainer.resumed_from {
        Some(dir) => dir.clone(),
        None => save(trainer)?,
    };
    // A fresh run is measured before its first step too: its validation curve starts where
    // training started.
    let start = match (&trainer.resumed_from, start_step) {
        (None, 0) => validate(trainer, 0, "before training (step 0)".into())?,
        _ => None,
    };
    let mut val = None;
    let mut order = (usize::MAX, Vec::new()); // (epoch, its order of pairs)
    let mut interrupted = false;
    while trainer.step < end_step {
        let step = trainer.step;
        if INTERRUPTED.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        if opts.max_minutes.is_some_and(|m| log.minutes() >= m) {
            if step > start_step {
                last_ckpt = save(trainer)?;
                val = validate(trainer, step as usize / spe, format!("time limit at step {step}:"))?.or(val);
            }
            break;
        }
        let epoch = step as usize / spe;
        if order.0 != epoch {
            order = (epoch, epoch_order(train_set.len(), t.seed, epoch));
        }
        // libtorch's own generator, seeded per step, so a resumed run draws what an unbroken one does.
        tch::manual_seed((t.seed.wrapping_mul(0x9E37_79B9).wrapping_add(step as u64) >> 1) as i64);
        let b = load_batch(train_set, &order.1, step, &trainer.cfg, trainer.matcher.as_ref(), trainer.device())?;
        let lr = learning_rate(&t, epoch);
        let loss = trainer.step(&b, lr).map_err(|e| {
            e.context(format!(
                "training stopped at step {step} (epoch {epoch}); the last good checkpoint is {}",
                last_ckpt.display()
            ))
        })?;
        let step = trainer.step;
        log.step(step, epoch, &loss, lr)?;
        let epoch_done = (step as usize).is_multiple_of(spe);
        if epoch_done
            || step == end_step
            || (t.checkpoint_every > 0 && (step as usize).is_multiple_of(t.checkpoint_every))
        {
            last_ckpt = save(trainer)?;
        }
        if epoch_done || step == end_step {
            val = validate(trainer, epoch, format!("step {step} epoch {epoch}"))?.or(val);
        }
    }
    if interrupted {
        last_ckpt = save(trainer)?;
        log.say(format!("interrupted at step {}: checkpoint {}", trainer.step, last_ckpt.display()));
    }
    log.bar.finish();
    Ok(TrainSummary {
        steps: trainer.step,
        epochs: trainer.step as usize / spe,
        checkpoint: last_ckpt,
        start,
        val,
        interrupted,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_epoch_is_a_fresh_permutation_that_a_resumed_run_draws_again() {
        let order = |seed, epoch| epoch_order(50, seed, epoch);
        let mut sorted = order(7, 0);
        sorted.sort();
        assert_eq!(sorted, (0..50).collect::<Vec<_>>(), "a permutation of every pair");
        assert_ne!(order(7, 0), (0..50).collect::<Vec<_>>(), "shuffled");
        assert_eq!(order(7, 3), order(7, 3), "the same for the same seed and epoch");
        assert_ne!(order(7, 0), order(7, 1), "another order each epoch");
        assert_ne!(order(7, 0), order(8, 0), "another order for another seed");
    }

    #[test]
    fn the_learning_rate_drops_by_lr_decay_from_lr_decay_epoch_on() {
        let t = crate::config::TrainConfig { lr: 1e-4, lr_decay: 0.1, lr_decay_epoch: 15, ..Default::default() };
        assert_eq!(learning_rate(&t, 0), 1e-4);
        assert_eq!(learning_rate(&t, 14), 1e-4);
        assert!((learning_rate(&t, 15) - 1e-5).abs() < 1e-12 && (learning_rate(&t, 19) - 1e-5).abs() < 1e-12);
    }
}
