//! `hnet bench`: median time of one training step (forward + backward + Adam) and one inference
//! for a variant, resolution and batch, after warm-up, and the process's peak memory.
use crate::config::{RunConfig, Variant};
use crate::model::HNet;
use crate::train::adam::Adam;
use crate::train::matcher::Matcher;
use crate::train::trainer::{loss_config, train_step, Batch};
use anyhow::{bail, Result};
use clap::Args;
use serde_json::json;
use std::time::Instant;
use tch::{nn, Kind, Tensor};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Variant to time.
    #[arg(long, value_enum, default_value_t = Variant::Hnet)]
    pub variant: Variant,
    /// Image height of the timed steps.
    #[arg(long, default_value_t = 192)]
    pub height: i64,
    /// Image width of the timed steps.
    #[arg(long, default_value_t = 640)]
    pub width: i64,
    /// Pairs per timed step.
    #[arg(long, default_value_t = 2)]
    pub batch: i64,
    /// Timed repetitions (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
    /// Untimed warm-up repetitions.
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    #[command(flatten)]
    pub json: super::JsonArg,
    /// Also time each component of the training step (encoder, attention, read-out, refinement,
    /// fusion, decoder, loss, backward, optimiser) and of an inference (with hnet-plan's
    /// propagation and left-right check), averaged over the timed repetitions.
    #[arg(long)]
    pub profile: bool,
    /// Time training steps with proxy supervision of this weight (`train.proxy_weight`; default:
    /// the config's, 0 for a `--variant` preset).
    #[arg(long)]
    pub proxy_weight: Option<f64>,
    /// Time the model of this run config (a file or a built-in preset name) instead of the
    /// `--variant` preset.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
}

/// Peak resident set size of this process in bytes (Linux `VmHWM`), if available.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

fn median_seconds(reps: usize, warmup: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..warmup {
        f()?;
    }
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

pub fn run(args: BenchArgs) -> Result<()> {
    let min = crate::model::hnet::MIN_INPUT_SIDE;
    if args.reps == 0 || args.batch < 1 || args.height < min || args.width < min {
        bail!("--reps and --batch must be at least 1 and the size at least {min}x{min}");
    }
    let device = crate::device::selected();
    let mut cfg = match &args.config {
        Some(path) => RunConfig::load(path)?,
        None => RunConfig::for_variant(args.variant),
    };
    if let Some(w) = args.proxy_weight {
        cfg.train.proxy_weight = w;
    }
    cfg.validate()?;
    crate::model::memory::check_fits(
        &cfg.model,
        args.batch,
        args.height,
        args.width,
        true,
        crate::model::memory::available_bytes(),
    )?;
    let vs = nn::VarStore::new(device);
    let net = HNet::new(&vs.root(), &cfg.model);
    let mut opt = Adam::new(&vs, 1e-4);
    let loss_cfg = loss_config(&cfg);
    let matcher = Matcher::for_run(&cfg, device);
    tch::manual_seed(0);
    let img = |_: u8| Tensor::rand([args.batch, 3, args.height, args.width], (Kind::Float, device));
    let (l, r) = (img(0), img(1));
    let batch = Batch::plain(&l, &r);
    let train_s = median_seconds(args.reps, args.warmup, || {
        train_step(&net, matcher.as_ref(), &mut opt, &loss_cfg, &batch).map(|_| ())
    })?;
    // With --profile, the mean seconds per section over `reps` more runs of `f`.
    let sections = |f: &mut dyn FnMut() -> Result<()>| -> Result<Vec<(&'static str, f64)>> {
        if !args.profile {
            return Ok(vec![]);
        }
        crate::profile::start();
        for _ in 0..args.reps {
            f()?;
        }
        Ok(crate::profile::take().into_iter().map(|(name, s)| (name, s / args.reps as f64)).collect())
    };
    let profile = sections(&mut || train_step(&net, matcher.as_ref(), &mut opt, &loss_cfg, &batch).map(|_| ()))?;
    let infer_s = median_seconds(args.reps, args.warmup, || {
        let _ = net.predict_disp(&l, &r);
        Ok(())
    })?;
    let infer_profile = sections(&mut || {
        let _ = net.predict_disp(&l, &r);
        Ok(())
    })?;
    let threads = tch::get_num_threads();
    let peak = peak_rss_bytes();
    if let Some(out) = &args.json.json {
        let sections = |p: &[(&str, f64)]| -> serde_json::Map<String, serde_json::Value> {
            p.iter().map(|(n, s)| (n.to_string(), json!(s))).collect()
        };
        out.write(&json!({"variant": cfg.variant, "height": args.height, "width": args.width, "batch": args.batch, "threads": threads, "precision": crate::model::precision::current(), "train_step_s": train_s, "infer_s": infer_s, "peak_rss_bytes": peak, "device": format!("{device:?}"), "profile_s": sections(&profile), "infer_profile_s": sections(&infer_profile)}))?;
    }
    if !args.json.json.as_ref().is_some_and(|o| o.replaces_text()) {
        println!(
            "{} {}x{} batch {} on {:?} ({} threads, {:?}), median of {}:",
            cfg.variant,
            args.width,
            args.height,
            args.batch,
            device,
            threads,
            crate::model::precision::current(),
            args.reps
        );
        println!("  train step (forward + backward + Adam): {train_s:.3} s");
        println!("  inference (both views):                 {infer_s:.3} s");
        if let Some(p) = peak {
            println!("  peak RSS: {:.2} GiB", p as f64 / (1u64 << 30) as f64);
        }
        for (what, p) in [("a training step", &profile), ("an inference", &infer_profile)] {
            if p.is_empty() {
                continue;
            }
            let total: f64 = p.iter().map(|(_, s)| s).sum();
            println!("  profile of {what} (mean of {}):", args.reps);
            for (name, s) in p {
                println!("    {name:<16} {s:7.3} s  {:5.1} %", 100.0 * s / total);
            }
        }
    }
    Ok(())
}
