//! `hnet train`: self-supervised training from a config, with flags that override it.
use crate::config::{RunConfig, Variant};
use crate::data::pairs::PairsOptions;
use crate::train::checkpoint::resume_point;
use crate::train::lock::lock_run_dir;
use crate::train::source::{self, DataSource};
use crate::train::{default_run_dir, install_interrupt_handler, refuse_existing_run, train, TrainOptions, Trainer};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Run configuration (JSON, see configs/). Without it, `--variant` with default settings.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Variant when no --config is given: `hnet` is the paper's, `hnet-plan` reads the disparity
    /// out of a band-limited plan (beyond the paper). [default: hnet]
    #[arg(long, value_enum)]
    pub variant: Option<Variant>,
    /// Training data: `synthetic` (built-in world), `kitti:ROOT`, `cityscapes:ROOT` or `pairs:DIR`
    /// (a folder with left/ and right/; images are resized to the training size). Overrides the config.
    #[arg(long, value_parser = source::parse_data_source)]
    pub data: Option<DataSource>,
    /// KITTI split for `kitti:ROOT` (eigen_zhou, eigen_full, or a split file's path).
    #[arg(long, default_value = "eigen_zhou")]
    pub split: String,
    /// `pairs:DIR`: skip pairs without a partner, of different sizes or unreadable (and count
    /// them) instead of stopping with the list.
    #[arg(long)]
    pub skip_bad: bool,
    /// `pairs:DIR`: left images as a pattern relative to DIR with one `*` (default `left/*`).
    #[arg(long)]
    pub left_glob: Option<String>,
    /// `pairs:DIR`: right images, the `*` standing for the left name's match (default `right/*`).
    #[arg(long)]
    pub right_glob: Option<String>,
    /// Training image height (config default 192, the paper's; at least 64).
    #[arg(long)]
    pub height: Option<i64>,
    /// Training image width (config default 640, the paper's; at least 64).
    #[arg(long)]
    pub width: Option<i64>,
    /// Pairs per optimiser step (paper: 8).
    #[arg(long)]
    pub batch_size: Option<i64>,
    /// Epochs (paper: 20; the learning rate drops ×0.1 from `lr_decay_epoch`, paper: 15).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Optimiser steps per epoch (0 = one pass over the data).
    #[arg(long)]
    pub steps_per_epoch: Option<usize>,
    /// Adam learning rate (paper: 1e-4).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Seed of the initialisation, the data order and the augmentation.
    #[arg(long)]
    pub seed: Option<u64>,
    /// torchvision resnet18 weights as safetensors, loaded into the encoder.
    #[arg(long)]
    pub pretrained_encoder: Option<String>,
    /// Start from a trained run or checkpoint: its weights where names and shapes match (a stage
    /// this config adds starts fresh), a fresh optimiser at step 0. E.g. fine-tune a synthetic-world
    /// model on your own pairs.
    #[arg(long)]
    pub init_from: Option<String>,
    /// Stop after this many optimiser steps in total.
    #[arg(long)]
    pub max_steps: Option<i64>,
    /// Stop after this many minutes of training (with a checkpoint and a validation).
    #[arg(long)]
    pub max_minutes: Option<f64>,
    /// Where the run's checkpoints and metrics.jsonl go (default: runs/<variant>-<unix time>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue a run (its folder or one of its checkpoints) at the same step and optimiser state.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Hide the progress bar.
    #[arg(long)]
    pub no_progress: bool,
}

impl TrainArgs {
    /// The config file (or variant preset) with this command's overrides applied.
    pub fn run_config(&self) -> Result<RunConfig> {
        let cfg = match &self.config {
            Some(p) => RunConfig::load(p)?,
            None => RunConfig::for_variant(self.variant.unwrap_or(Variant::Hnet)),
        };
        self.overridden(cfg)
    }

    /// `cfg` with this command's flags applied.
    fn overridden(&self, mut cfg: RunConfig) -> Result<RunConfig> {
        let t = &mut cfg.train;
        macro_rules! set {
            ($($field:ident),*) => { $( if let Some(v) = self.$field.clone() { t.$field = v; } )* };
        }
        set!(height, width, batch_size, epochs, steps_per_epoch, lr, seed);
        if let Some(p) = &self.pretrained_encoder {
            t.pretrained_encoder = Some(p.clone());
        }
        if let Some(p) = &self.init_from {
            t.init_from = Some(p.clone());
        }
        if let Some(d) = &self.data {
            cfg.data = d.clone();
        }
        cfg.validate().context("invalid settings")?;
        Ok(cfg)
    }
}

pub fn run(args: TrainArgs) -> Result<()> {
    // A resumed run keeps its checkpoint's settings, with this command's flags applied (the
    // trainer logs each change and refuses those that cannot change mid-run).
    let device = crate::device::selected();
    if let (Some(r), Some(i)) = (&args.resume, &args.init_from) {
        bail!("--init-from {i} starts a new run from other weights; --resume {} continues its own", r.display());
    }
    let fresh_cfg = match &args.resume {
        None => Some(args.run_config()?),
        Some(_) => None,
    };
    let run_dir = match (&args.run_dir, &args.resume, &fresh_cfg) {
        (Some(d), _, _) => d.clone(),
        (None, Some(r), _) => run_dir_of(r),
        (None, None, Some(cfg)) => default_run_dir(cfg.variant.name()),
        (None, None, None) => unreachable!("a fresh run has its config"),
    };
    // Before anything reads or cleans the run's checkpoints: one trainer per run folder.
    let _lock = lock_run_dir(&run_dir)?;
    let (cfg, mut trainer) = match (&args.resume, fresh_cfg) {
        (None, Some(cfg)) => {
            refuse_existing_run(&run_dir)?;
            let trainer = Trainer::new(&cfg, device)?;
            (cfg, trainer)
        }
        (Some(r), _) => {
            let (dir, meta) = resume_point(r)?;
            if let Some(v) = args.variant.filter(|v| *v != meta.variant) {
                bail!(
                    "--resume {}: the run trains `{}`; --variant {v} cannot change mid-run",
                    dir.display(),
                    meta.variant
                );
            }
            let cfg = if args.config.is_some() { args.run_config()? } else { args.overridden(meta.config.clone())? };
            let trainer = Trainer::resume(&cfg, &dir, &meta, device)?;
            (cfg, trainer)
        }
        (None, None) => unreachable!("a fresh run has its config"),
    };
    let pairs = PairsOptions {
        skip_bad: args.skip_bad,
        left_glob: args.left_glob.clone(),
        right_glob: args.right_glob.clone(),
    };
    let (train_set, val_set) = source::open(&cfg.data, &cfg.train, &args.split, &pairs)?;
    install_interrupt_handler();
    let opts = TrainOptions {
        run_dir: run_dir.clone(),
        max_steps: args.max_steps,
        max_minutes: args.max_minutes,
        progress: !args.no_progress,
    };
    let summary = train(&opts, &mut trainer, train_set.as_ref(), val_set.as_deref())?;
    println!("run folder: {}", run_dir.display());
    println!("checkpoint: {} (step {}, epoch {})", summary.checkpoint.display(), summary.steps, summary.epochs);
    if let Some(v) = summary.val {
        println!("validation:\n{}", v.full.table());
    }
    if summary.interrupted {
        std::process::exit(130);
    }
    Ok(())
}

/// The run folder a `--resume` path belongs to (…/RUN/checkpoints/step-N → …/RUN).
fn run_dir_of(path: &std::path::Path) -> PathBuf {
    let mut p = path.to_path_buf();
    for _ in 0..3 {
        if p.join("checkpoints").is_dir() {
            return p;
        }
        if !p.pop() {
            break;
        }
    }
    path.to_path_buf()
}
