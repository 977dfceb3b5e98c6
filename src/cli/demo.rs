//! `hnet demo`: the README's main job. Renders the synthetic stereo world, measures the untrained
//! network and the best constant prediction, trains H-Net for a few minutes on the CPU, measures
//! again, and writes example depth maps, so a newcomer sees the network learn depth unsupervised.
use crate::config::RunConfig;
use crate::data::StereoDataset;
use crate::diagnose::post_floor::truth_floor;
use crate::eval::metrics::DepthMetrics;
use crate::image_io::{colorize_inverse, save_rgb, write_bytes_atomic};
use crate::train::source;
use crate::train::validate::{constant_median_baseline, predict_metric_depth};
use crate::train::{install_interrupt_handler, train, TrainOptions, Trainer};
use anyhow::{bail, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use tch::Tensor;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Demo configuration: a JSON file, or the name of a preset built into the binary (`demo`,
    /// `cpu-small`, …; the files of configs/).
    #[arg(long, default_value = "configs/demo.json")]
    pub config: PathBuf,
    /// Training steps (overrides the config's steps_per_epoch × epochs).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Run folder (default: runs/demo-<unix time>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
}

fn write_metrics(path: &Path, m: &DepthMetrics) -> Result<()> {
    write_bytes_atomic(path, serde_json::to_string_pretty(m)?)
}

/// A picture per example: left image, ground-truth depth and predicted depth, stacked.
fn write_examples(dir: &Path, trainer: &Trainer, val: &dyn StereoDataset, count: usize) -> Result<Vec<PathBuf>> {
    let size = (trainer.cfg.train.height, trainer.cfg.train.width);
    let mut written = Vec::new();
    for i in 0..count.min(val.len()) {
        let pair = val.get(i)?;
        let depth = predict_metric_depth(
            &trainer.net,
            &trainer.net.cfg,
            trainer.device(),
            &pair.left,
            &pair.right,
            pair.fx,
            pair.baseline,
            size,
        );
        let pred = colorize_inverse(&depth.clamp_min(1e-3).reciprocal())?;
        let mut rows = vec![pair.left.shallow_clone()];
        if let Some(gt) = &pair.depth_left {
            // Unknown / far ground truth (0 or ≥ 80 m) is drawn dark.
            let inv = gt.clamp_min(1e-3).reciprocal() * gt.gt(0.0).to_kind(tch::Kind::Float);
            rows.push(colorize_inverse(&inv)?);
        }
        rows.push(pred);
        let path = dir.join(format!("example_{i:02}.png"));
        save_rgb(&path, &Tensor::cat(&rows, 1))?;
        written.push(path);
    }
    Ok(written)
}

pub fn run(args: DemoArgs) -> Result<()> {
    let mut cfg = RunConfig::load(&args.config)?;
    if let Some(s) = args.steps {
        // Keep four validation passes where the step count allows.
        cfg.train.epochs = if s >= 4 && s % 4 == 0 { 4 } else { 1 };
        cfg.train.steps_per_epoch = s / cfg.train.epochs;
    }
    let steps = (cfg.train.epochs * cfg.train.steps_per_epoch.max(1)) as i64;
    let run_dir = args.run_dir.clone().unwrap_or_else(|| crate::train::default_run_dir("demo"));
    let _lock = crate::train::lock::lock_run_dir(&run_dir)?;
    crate::train::refuse_existing_run(&run_dir)?;
    let (train_set, val_set) = source::synthetic(&cfg.train);
    let val_set = val_set.expect("synthetic data has a validation set");
    println!(
        "hnet demo: {} variant, {}x{}, batch {}, {} steps on {}",
        cfg.variant,
        cfg.train.width,
        cfg.train.height,
        cfg.train.batch_size,
        steps,
        train_set.describe()
    );
    println!("validation: {} held-out synthetic pairs with ground truth\n", val_set.len());
    // One network in memory from start to end: measured untrained, trained, measured again.
    let mut trainer = Trainer::new(&cfg, crate::device::selected())?;
    let constant = constant_median_baseline(val_set.as_ref())?;
    println!("best constant prediction (median ground-truth depth everywhere):\n{}\n", constant.table());
    write_metrics(&run_dir.join("metrics_constant.json"), &constant)?;

    install_interrupt_handler();
    let opts = TrainOptions { run_dir: run_dir.clone(), max_steps: Some(steps), max_minutes: None, progress: true };
    // The loop measures the untrained network at step 0, the first point of its validation curve.
    let summary = train(&opts, &mut trainer, train_set.as_ref(), Some(val_set.as_ref()))?;
    let start = summary.start.expect("a fresh run with a validation set is validated at step 0");
    let (before, before_net) = (start.full, start.network_only.unwrap_or(start.full));
    write_metrics(&run_dir.join("metrics_before.json"), &before)?;
    // The loop validates at its last step; an interrupted run is measured where it stopped.
    let after = match summary.val {
        Some(v) if !summary.interrupted => v,
        _ => trainer.validation(val_set.as_ref())?,
    };
    let (after, after_net) = (after.full, after.network_only.unwrap_or(after.full));
    write_metrics(&run_dir.join("metrics_after.json"), &after)?;
    write_metrics(&run_dir.join("metrics_before_network_only.json"), &before_net)?;
    write_metrics(&run_dir.join("metrics_after_network_only.json"), &after_net)?;
    let examples = write_examples(&run_dir.join("examples"), &trainer, val_set.as_ref(), 4)?;
    let curves = run_dir.join("metrics.png");
    save_rgb(
        &curves,
        &crate::viz::plot::plot(&crate::viz::plot::read_log(&run_dir.join("metrics.jsonl"))?).to_tensor(),
    )?;
    println!("after {} training steps:\n{}\n", summary.steps, after.table());
    println!(
        "abs_rel: untrained {:.4} -> trained {:.4} (constant median {:.4})",
        before.abs_rel, after.abs_rel, constant.abs_rel
    );
    if trainer.net.cfg.has_post_processing() {
        println!("the network alone (--network-only, no post-processing):\n{}\n", after_net.table());
        println!(
            "abs_rel of the network alone: untrained {:.4} -> trained {:.4}",
            before_net.abs_rel, after_net.abs_rel
        );
    }
    if let Some((_, truth)) = truth_floor(&trainer.net.cfg, val_set.as_ref(), trainer.device())? {
        write_metrics(&run_dir.join("metrics_truth_post_processed.json"), &truth)?;
        println!(
            "the post-processing started from the true disparity: abs_rel {:.4} ({:.0}% of the untrained network's), what a network that read every pixel right would score with the full inference",
            truth.abs_rel,
            100.0 * truth.abs_rel / before.abs_rel
        );
    }
    for e in &examples {
        println!("example depth map: {}", e.display());
    }
    println!("training curves: {}", curves.display());
    println!("run folder: {}", run_dir.display());
    if summary.interrupted {
        bail!("demo interrupted at step {}", summary.steps);
    }
    // A ground prior ("road near, sky far") already halves the untrained error; seeing the scene
    // in stereo must also halve the best constant prediction's.
    // (Written so that a NaN abs_rel fails too.)
    if after.abs_rel.is_nan() || after.abs_rel > 0.5 * constant.abs_rel {
        bail!(
            "the demo did not learn enough: abs_rel {:.4} (needs <= {:.4}, half the constant prediction's)",
            after.abs_rel,
            0.5 * constant.abs_rel
        );
    }
    println!(
        "passed: abs_rel {:.4} is {:.0}% of the constant prediction's; training took it from {:.4} to {:.4} ({:.0}%) and \
         δ<1.25 from {:.3} to {:.3}",
        after.abs_rel,
        100.0 * after.abs_rel / constant.abs_rel,
        before.abs_rel,
        after.abs_rel,
        100.0 * after.abs_rel / before.abs_rel,
        before.a1,
        after.a1
    );
    Ok(())
}
