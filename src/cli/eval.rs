//! `hnet eval`: depth evaluation on KITTI (Eigen split, improved benchmark GT, or a split file)
//! and Cityscapes, from a checkpoint or a `.npy` of predicted disparities (see docs/kitti.md).
use crate::data::cityscapes::Cityscapes;
use crate::data::kitti::gt::{compute_ground_truth, default_cache_path, GroundTruth, GtKind};
use crate::data::kitti::KittiRaw;
use crate::eval::protocol::{load_pred_disps, EvalReport, Protocol};
use crate::eval::DisparityPredictor;
use crate::inference::{InputSize, PredictorOptions};
use anyhow::{bail, Context, Result};
use clap::{ArgGroup, Args};
use std::io::Write;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor};

/// The evaluation split: a named protocol or a KITTI split file (evaluated like `eigen`).
#[derive(Clone, Debug, PartialEq)]
pub enum EvalSplit {
    Eigen,
    EigenBenchmark,
    Cityscapes,
    Pairs,
    /// Another built-in KITTI list (e.g. `eigen_zhou_val`), evaluated like `eigen`.
    Kitti(String),
    File(PathBuf),
}

/// Where the disparities come from.
enum Source {
    Npy(PathBuf),
    Predictor(Box<WithProgress>),
}

impl Source {
    /// Sets the progress bar's length: the frames a predictor will be run on at most.
    fn expect(&self, frames: usize) {
        if let Source::Predictor(p) = self {
            p.bar.set_len(frames);
        }
    }
}

/// A predictor that ticks a progress bar (stderr; drawn only on a terminal) at every frame.
struct WithProgress {
    inner: Box<dyn DisparityPredictor>,
    bar: crate::progress::Progress,
}

impl WithProgress {
    fn new(inner: Box<dyn DisparityPredictor>) -> Self {
        // Its length is set once the protocol knows how many frames it scores.
        let bar = crate::progress::Progress::new("predicting", 0, "frames");
        WithProgress { inner, bar }
    }
}

impl DisparityPredictor for WithProgress {
    fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
        let d = self.inner.predict_left(left, right);
        self.bar.inc(String::new);
        d
    }
}

impl Drop for WithProgress {
    fn drop(&mut self) {
        self.bar.finish();
    }
}

fn parse_eval_split(s: &str) -> Result<EvalSplit, String> {
    Ok(match s {
        "eigen" => EvalSplit::Eigen,
        "eigen_benchmark" => EvalSplit::EigenBenchmark,
        "cityscapes" => EvalSplit::Cityscapes,
        "pairs" => EvalSplit::Pairs,
        other if crate::data::kitti::split::builtin_split(other).is_some() => EvalSplit::Kitti(other.to_string()),
        other if Path::new(other).is_file() => EvalSplit::File(PathBuf::from(other)),
        other => {
            return Err(format!("{other:?} is not eigen, eigen_benchmark, cityscapes, pairs or an existing split file"))
        }
    })
}

#[derive(Args, Debug)]
#[command(group(ArgGroup::new("predictions").required(true).args(["checkpoint", "pred_disps"])))]
pub struct EvalArgs {
    /// eigen | eigen_benchmark | cityscapes | pairs | a KITTI split file.
    #[arg(long, value_parser = parse_eval_split)]
    pub split: EvalSplit,
    /// Dataset root (KITTI raw or Cityscapes).
    #[arg(long)]
    pub data_path: Option<PathBuf>,
    /// A trained H-Net checkpoint to run on every frame.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// An N×H×W float32 .npy of network disparities (d = 1/D) in split order.
    #[arg(long)]
    pub pred_disps: Option<PathBuf>,
    /// monodepth2's --post_process: also predict the mirrored pair (the mirrored right image as the
    /// left view) and blend the two left-view estimates, each kept at the side it saw whole.
    /// Twice the inference time.
    #[arg(long, conflicts_with = "pred_disps")]
    pub post_process: bool,
    #[command(flatten)]
    pub stages: super::StagesArg,
    #[command(flatten)]
    pub size: super::SizeArg,
    /// Also write the checkpoint's disparities as an N×H×W float32 .npy in split order (the
    /// network's input size; frames not evaluated hold zeros), as --pred-disps reads it.
    #[arg(long, value_name = "FILE.npy", conflicts_with = "pred_disps")]
    pub save_pred_disps: Option<PathBuf>,
    /// Folder of ground-truth disparities, one per left image (the `pairs` protocol).
    #[arg(long = "gt-disp-dir", visible_alias = "gt-disp", value_name = "DIR")]
    pub gt_disp: Option<PathBuf>,
    /// Ground-truth cache (default: <data-path>/gt_depths_<split>.safetensors if present).
    #[arg(long)]
    pub gt_cache: Option<PathBuf>,
    /// Scale each prediction by median(gt)/median(pred) (off by default for stereo);
    /// `--eval-mono` is monodepth2's name for it.
    #[arg(long, visible_alias = "eval-mono")]
    pub median_scaling: bool,
    /// monodepth2's `--eval_stereo`: metric depth from the known baseline, no median scaling (the
    /// default; refused together with `--median-scaling`).
    #[arg(long, conflicts_with = "median_scaling")]
    pub eval_stereo: bool,
    /// Evaluate the frames whose files exist and report how many were skipped.
    #[arg(long)]
    pub skip_missing: bool,
    /// Cityscapes subset to evaluate.
    #[arg(long, default_value = "test")]
    pub cityscapes_subset: String,
    /// The mean metrics as JSON.
    #[command(flatten)]
    pub json: super::JsonArg,
    /// Write per-image metrics here (CSV if the name ends in .csv, else JSON lines).
    #[arg(long)]
    pub per_image: Option<PathBuf>,
}

impl EvalArgs {
    /// How the checkpoint runs, with `size` unless `--size` is given.
    fn predictor_options(&self, size: InputSize) -> PredictorOptions {
        PredictorOptions {
            post_process: self.post_process,
            stages: self.stages.stages(),
            size: self.size.size.unwrap_or(size),
        }
    }
}

pub fn run(args: EvalArgs) -> Result<()> {
    if args.split == EvalSplit::Pairs {
        return run_pairs(&args);
    }
    if args.gt_disp.is_some() {
        bail!("--gt-disp-dir is only used with --split pairs");
    }
    let root = args.data_path.clone().context("--data-path is required for this split")?;
    let mut source = match (&args.checkpoint, &args.pred_disps) {
        (Some(path), _) => Source::Predictor(Box::new(WithProgress::new(crate::inference::load_predictor(
            path,
            args.predictor_options(InputSize::Train),
        )?))),
        (None, Some(npy)) => Source::Npy(npy.clone()),
        (None, None) => bail!("give --checkpoint or --pred-disps"),
    };
    let mut protocol = match &args.split {
        EvalSplit::EigenBenchmark => Protocol::eigen_benchmark(),
        EvalSplit::Cityscapes => Protocol::cityscapes(),
        _ => Protocol::eigen(),
    };
    protocol.median_scaling = args.median_scaling;
    // The label, the report and the split's frame count (the saved array's N).
    let (label, report, frames) = match &args.split {
        EvalSplit::Cityscapes => {
            use crate::eval::cityscapes::{evaluate, Predictions};
            let ds = Cityscapes::open(&root, &args.cityscapes_subset)?;
            source.expect(ds.frames().len());
            let preds = match &mut source {
                Source::Npy(npy) => Predictions::Array(load_pred_disps(npy, ds.frames().len())?),
                Source::Predictor(p) => Predictions::Predictor(p.as_mut()),
            };
            let keep = args.save_pred_disps.is_some();
            let report = evaluate(&ds, preds, &protocol, args.skip_missing, keep)?;
            (format!("cityscapes {}", args.cityscapes_subset), report, ds.frames().len())
        }
        split => {
            let name = match split {
                EvalSplit::Eigen => "eigen".to_string(),
                EvalSplit::EigenBenchmark => "eigen_benchmark".to_string(),
                EvalSplit::Kitti(n) => n.clone(),
                EvalSplit::File(p) => p.display().to_string(),
                EvalSplit::Cityscapes | EvalSplit::Pairs => unreachable!("handled above"),
            };
            let ds = KittiRaw::open(&root, &name)?;
            source.expect(ds.entries().len());
            let gt = kitti_ground_truth(&ds, &name, args.gt_cache.as_deref(), args.skip_missing)?;
            let r = match &mut source {
                Source::Npy(npy) => {
                    crate::eval::kitti::evaluate_npy(&ds, &gt, &load_pred_disps(npy, ds.entries().len())?, &protocol)?
                }
                Source::Predictor(p) => crate::eval::kitti::evaluate_predictor(
                    &ds,
                    &gt,
                    p.as_mut(),
                    &protocol,
                    args.skip_missing,
                    args.save_pred_disps.is_some(),
                )?,
            };
            (format!("kitti {name}"), r, ds.entries().len())
        }
    };
    drop(source); // clears the progress bar before the results are printed
    if let Some(path) = &args.save_pred_disps {
        save_pred_disps(path, &report, frames)?;
    }
    report_results(&label, &report, args.json.json.as_ref(), args.per_image.as_deref())
}

/// The evaluated disparities as one `N×h×w` array in split order (zeros where a frame was not
/// evaluated), written atomically.
fn save_pred_disps(path: &Path, report: &EvalReport, n: usize) -> Result<()> {
    let Some((_, first)) = report.disparities.first() else {
        bail!("no frame was predicted; nothing to write to {}", path.display())
    };
    let (h, w) = first.size2().context("predicted disparity must be [H, W]")?;
    let all = Tensor::zeros([n as i64, h, w], (Kind::Float, Device::Cpu));
    for (i, d) in &report.disparities {
        all.get(*i as i64).copy_(&crate::image_io::resize_bilinear(&d.to_kind(Kind::Float), h, w));
    }
    crate::image_io::write_atomic(path, |tmp| Ok(all.write_npy(tmp)?))?;
    println!("wrote {} predicted disparities ({n}×{h}×{w}) to {}", report.disparities.len(), path.display());
    Ok(())
}

/// The cache if present (it must match the split), else GT computed now. Frames recorded as
/// missing need `--skip-missing`.
fn kitti_ground_truth(ds: &KittiRaw, split: &str, cache: Option<&Path>, skip_missing: bool) -> Result<GroundTruth> {
    let path = cache.map(Path::to_path_buf).unwrap_or_else(|| default_cache_path(ds.root(), split));
    let gt = if path.is_file() {
        tracing::info!("using ground-truth cache {}", path.display());
        GroundTruth::load(&path, ds.entries())?
    } else if cache.is_some() {
        bail!("ground-truth cache {} does not exist", path.display());
    } else {
        tracing::info!("no ground-truth cache at {}; computing (run `hnet export-gt` to cache it)", path.display());
        compute_ground_truth(ds, GtKind::for_split(split), skip_missing)?.0
    };
    let missing = gt.maps.iter().filter(|m| m.is_none()).count();
    if missing > 0 && !skip_missing {
        bail!(
            "ground-truth cache {} records {missing} frames as missing; pass --skip-missing to evaluate the rest",
            path.display()
        );
    }
    Ok(gt)
}
/// `--split pairs`: a folder of pairs against a folder of ground-truth disparities (EPE, bad-N, D1,
/// and depth metrics when calib.json gives fx and baseline).
fn run_pairs(args: &EvalArgs) -> Result<()> {
    use crate::data::pairs::{PairsDataset, PairsOptions};
    let dir = args.data_path.as_deref().context("--split pairs needs --data-path DIR (with left/ and right/)")?;
    let gt = args.gt_disp.as_deref().context("--split pairs needs --gt-disp-dir DIR (ground-truth disparities)")?;
    let Some(ckpt) = &args.checkpoint else {
        bail!("--split pairs evaluates a --checkpoint (--pred-disps is for the KITTI and Cityscapes splits)");
    };
    let data = PairsDataset::open(dir, &PairsOptions { skip_bad: args.skip_missing, ..Default::default() })?;
    if data.skipped() > 0 {
        println!("skipped {} bad pairs (--skip-missing)", data.skipped());
    }
    let mut predictor = crate::inference::load_predictor(ckpt, args.predictor_options(InputSize::Native))?;
    let report = crate::eval::disparity::evaluate_pairs(&data, gt, predictor.as_mut())?;
    let json = args.json.json.as_ref();
    if !json.is_some_and(|o| o.replaces_text()) {
        println!("pairs {}: {} images evaluated", dir.display(), report.n);
        println!("{}", report.table());
    }
    if let Some(out) = json {
        out.write(&report)?;
    }
    Ok(())
}

/// Prints the table and writes the optional JSON and per-image files.
pub fn report_results(
    label: &str,
    r: &EvalReport,
    json: Option<&super::JsonOut>,
    per_image: Option<&Path>,
) -> Result<()> {
    if !json.is_some_and(|o| o.replaces_text()) {
        println!("{label}: {} images evaluated", r.frames.len());
        if !r.skipped.is_empty() {
            println!("skipped {} frames with missing files", r.skipped.len());
        }
        if let Some((m, s)) = r.ratio_mean_std {
            println!("median scaling ratio: mean {m:.3}, std {s:.3}");
        }
        println!("{}", r.mean.table());
    }
    if let Some(out) = json {
        let mut v = serde_json::to_value(r.mean)?;
        v["n"] = r.frames.len().into();
        v["skipped"] = r.skipped.len().into();
        if let Some((m, s)) = r.ratio_mean_std {
            v["ratio_mean"] = m.into();
            v["ratio_std"] = s.into();
        }
        out.write(&v)?;
    }
    if let Some(path) = per_image {
        let csv = path.extension().is_some_and(|e| e == "csv");
        let mut out = Vec::new();
        if csv {
            writeln!(out, "index,name,{},ratio,pixels", crate::eval::metrics::DepthMetrics::NAMES.join(","))?;
        }
        for f in &r.frames {
            if csv {
                let vals: Vec<String> = f.metrics.values().iter().map(|v| format!("{v}")).collect();
                writeln!(
                    out,
                    "{},{},{},{},{}",
                    f.index,
                    f.name,
                    vals.join(","),
                    f.ratio.map(|x| x.to_string()).unwrap_or_default(),
                    f.pixels
                )?;
            } else {
                writeln!(out, "{}", serde_json::to_string(f)?)?;
            }
        }
        crate::image_io::write_bytes_atomic(path, &out)?;
    }
    Ok(())
}
