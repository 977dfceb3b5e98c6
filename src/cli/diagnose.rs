//! `hnet diagnose`: does the network use the second view (the cross-view probe), does each
//! attention block's plan find the true match on held-out synthetic pairs, does Sinkhorn meet its
//! marginals, does the network's disparity follow the plan, what does the post-processing make of
//! the true disparity, and where does the gradient go?
use crate::checkpoint::CheckpointMeta;
use crate::data::synthetic::{SyntheticConfig, SyntheticWorld};
use crate::data::StereoDataset;
use crate::diagnose::cross_view::{cross_view, CrossView};
use crate::diagnose::gradients::{gradient_norms, table as gradient_table, GroupNorm};
use crate::diagnose::matching::{diagnose, table};
use crate::diagnose::post_floor::{post_floor, PostFloor};
use crate::inference::{load_model, LoadedModel};
use crate::model::HNet;
use crate::train::Batch;
use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;
use tch::nn;

#[derive(Args, Debug)]
pub struct DiagnoseArgs {
    #[command(flatten)]
    pub start: super::start::ModelStart,
    /// Image width of a fresh network (`--from-scratch`); a checkpoint is probed at the size it was trained at.
    #[arg(long, default_value_t = 320)]
    pub width: i64,
    /// Image height of a fresh network (`--from-scratch`); a checkpoint is probed at the size it was trained at.
    #[arg(long, default_value_t = 96)]
    pub height: i64,
    /// Held-out synthetic pairs, rendered at the model's size.
    #[arg(long, default_value_t = 16)]
    pub count: usize,
    /// Seed of the held-out pairs (training uses the run's seed and seed + 1000003).
    #[arg(long, default_value_t = 424242)]
    pub seed: u64,
    /// Shift in pixels of the right image for the cross-view probe.
    #[arg(long, default_value_t = 4)]
    pub shift: i64,
    #[command(flatten)]
    pub stages: super::StagesArg,
    /// Also print one training step's gradient norm per group of parameters.
    #[arg(long)]
    pub gradients: bool,
    #[command(flatten)]
    pub json: super::JsonArg,
}

/// What `hnet diagnose --json` writes.
#[derive(serde::Serialize)]
struct Report {
    cross_view: CrossView,
    blocks: Vec<crate::diagnose::matching::BlockMatching>,
    /// `hnet-plan`'s post-processing started from the true disparity (null without one).
    post_floor: Option<PostFloor>,
    gradients: Option<Vec<GroupNorm>>,
}

pub fn run(args: DiagnoseArgs) -> Result<()> {
    let device = crate::device::selected();
    let model = match &args.start.checkpoint {
        Some(c) => load_model(c, device)?,
        None => {
            let mut cfg = args.start.fresh_config()?;
            cfg.train.width = args.width;
            cfg.train.height = args.height;
            cfg.validate()?;
            tch::manual_seed(cfg.train.seed as i64);
            let vs = nn::VarStore::new(device);
            let net = HNet::new(&vs.root(), &cfg.model);
            LoadedModel {
                vs,
                net,
                meta: CheckpointMeta::new(&cfg, 0, 0),
                dir: PathBuf::from(format!("(untrained {})", cfg.variant)),
                size: crate::inference::InputSize::Train,
            }
        }
    };
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    let model = model.with_stages(args.stages.stages());
    let world = SyntheticWorld::new(SyntheticConfig {
        width: model.meta.width,
        height: model.meta.height,
        seed: args.seed,
        count: args.count,
    });
    let cross = cross_view(&model, &world, args.shift)?;
    // Attention diagnostics need MEA blocks; other variants get the cross-view probe alone.
    let blocks = if model.net.cfg.has_attention() { diagnose(&model, &world)? } else { vec![] };
    let floor = post_floor(&model, &world)?;
    let gradients = match args.gradients {
        true => {
            let pairs: Vec<_> = (0..args.count.min(4)).map(|i| world.get(i)).collect::<Result<_>>()?;
            let stack = |f: fn(&crate::data::StereoPair) -> &tch::Tensor| {
                tch::Tensor::stack(&pairs.iter().map(|p| f(p).to_device(device)).collect::<Vec<_>>(), 0)
            };
            Some(gradient_norms(&model, &Batch::plain(&stack(|p| &p.left), &stack(|p| &p.right)))?)
        }
        false => None,
    };
    if !args.json.json.as_ref().is_some_and(|o| o.replaces_text()) {
        let only = args.stages.stages().label().map(|label| format!(", {label}")).unwrap_or_default();
        println!(
            "{} at step {}{only}: {} held-out synthetic pairs (seed {}), {}x{}",
            model.dir.display(),
            model.meta.step,
            args.count,
            args.seed,
            model.meta.width,
            model.meta.height
        );
        print!("{}", cross.report());
        if !blocks.is_empty() {
            print!("{}", table(&blocks));
        }
        if let Some(f) = &floor {
            print!("{}", f.report());
        }
        if let Some(g) = &gradients {
            print!("{}", gradient_table(g));
        }
    }
    if let Some(out) = &args.json.json {
        out.write(&Report { cross_view: cross, blocks, post_floor: floor, gradients })?;
    }
    Ok(())
}
