//! `hnet diagnose`: does each attention block's plan find the true match on held-out synthetic
//! pairs, does Sinkhorn meet its marginals, and does the network's disparity follow the plan?
use crate::config::RunConfig;
use crate::data::synthetic::{SyntheticConfig, SyntheticWorld};
use crate::eval::matching::{diagnose, table};
use crate::model::HNet;
use crate::checkpoint::CheckpointMeta;
use crate::inference::{load_model, LoadedModel};
use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;
use tch::nn;

#[derive(Args, Debug)]
pub struct DiagnoseArgs {
    #[command(flatten)]
    pub start: super::start::ModelStart,
    #[arg(long, default_value_t = 320)]
    pub width: i64,
    #[arg(long, default_value_t = 96)]
    pub height: i64,
    /// Held-out synthetic pairs, rendered at the model's size.
    #[arg(long, default_value_t = 16)]
    pub count: usize,
    /// Seed of the held-out pairs (training uses the run's seed and seed + 1000003).
    #[arg(long, default_value_t = 424242)]
    pub seed: u64,
    #[command(flatten)]
    pub json: super::JsonArg,
}

pub fn run(args: DiagnoseArgs) -> Result<()> {
    let device = crate::device::selected();
    let model = match &args.start.checkpoint {
        Some(c) => load_model(c, device)?,
        None => {
            let mut cfg = RunConfig::for_variant(args.start.variant);
            cfg.train.width = args.width;
            cfg.train.height = args.height;
            cfg.validate()?;
            tch::manual_seed(cfg.train.seed as i64);
            let vs = nn::VarStore::new(device);
            let net = HNet::new(&vs.root(), &cfg.model);
            LoadedModel { vs, net, meta: CheckpointMeta::new(&cfg, 0, 0), dir: PathBuf::from(format!("(untrained {})", args.start.variant)) }
        }
    };
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    let world = SyntheticWorld::new(SyntheticConfig { width: model.meta.width, height: model.meta.height, seed: args.seed, count: args.count });
    let blocks = diagnose(&model, &world)?;
    if blocks.is_empty() {
        bail!("{} (variant `{}`) has no MEA attention block to diagnose", model.dir.display(), model.meta.variant);
    }
    if !args.json.json.as_ref().is_some_and(|o| o.replaces_text()) {
        println!("{} at step {}: {} held-out synthetic pairs (seed {}), {}x{}", model.dir.display(), model.meta.step, args.count, args.seed, model.meta.width, model.meta.height);
        print!("{}", table(&blocks));
    }
    if let Some(out) = &args.json.json {
        out.write(&blocks)?;
    }
    Ok(())
}
