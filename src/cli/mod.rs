//! The `hnet` command line: one subcommand per job.
use anyhow::Result;
use clap::{Parser, Subcommand};

mod adapt;
mod average;
mod bench;
mod demo;
mod diagnose;
mod eval;
mod export_gt;
mod params;
mod plot;
mod predict;
mod start;
mod synth;
pub mod train;

/// Where `--json [FILE]` sends its JSON, the same in every subcommand: to FILE (the text report
/// still goes to standard output), or, given alone or as `-`, to standard output instead of the text.
#[derive(Clone, Debug, PartialEq)]
pub enum JsonOut {
    Stdout,
    File(std::path::PathBuf),
}

impl JsonOut {
    fn parse(s: &str) -> Result<JsonOut, String> {
        Ok(if s == "-" { JsonOut::Stdout } else { JsonOut::File(s.into()) })
    }

    /// True when the JSON replaces the text on standard output.
    pub fn replaces_text(&self) -> bool {
        *self == JsonOut::Stdout
    }

    /// Writes `value` pretty-printed (a file atomically).
    pub fn write(&self, value: &impl serde::Serialize) -> Result<()> {
        let text = serde_json::to_string_pretty(value)?;
        match self {
            JsonOut::Stdout => println!("{text}"),
            JsonOut::File(path) => crate::image_io::write_bytes_atomic(path, &text)?,
        }
        Ok(())
    }
}

/// `--network-only` and `--fills-only` as `predict`, `eval`, `adapt` and `diagnose` declare them.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct StagesArg {
    /// Run only the stages with trained weights (encoder, attention plans and their read-out,
    /// refinement on learned features, decoder): no matching of image windows, propagation,
    /// medians, left-right check or border fill (docs/hnet-plan.md lists the stages).
    #[arg(long)]
    pub network_only: bool,
    /// Run the network, then only the fills of the pixels one camera does not see (the border
    /// fill and the left-right check's fill): no matching of image windows, propagation on them or
    /// medians. What matches is the network's: the fills move only pixels its two views disagree on
    /// and pixels by the sides whose match would fall outside the other image.
    #[arg(long, conflicts_with = "network_only")]
    pub fills_only: bool,
}

impl StagesArg {
    pub fn stages(&self) -> crate::config::Stages {
        use crate::config::Stages;
        match (self.network_only, self.fills_only) {
            (true, _) => Stages::Network,
            (_, true) => Stages::Fills,
            _ => Stages::Full,
        }
    }
}

/// `--size` as `predict`, `eval` and `adapt` declare it.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct SizeArg {
    /// The size the network runs at: `native` (the pair's own size, padded as the network needs;
    /// the default of predict, adapt and eval --split pairs), `train` (the checkpoint's training
    /// size, the pair resized to it and the depth back; the default of the KITTI and Cityscapes
    /// protocols) or WIDTHxHEIGHT.
    #[arg(long, value_name = "native|train|WxH")]
    pub size: Option<crate::inference::InputSize>,
}

/// `--json [FILE]` as every subcommand declares it.
#[derive(clap::Args, Debug, Clone)]
pub struct JsonArg {
    /// Write the results as JSON to FILE; `--json` alone (or `--json -`) prints the JSON to
    /// standard output instead of the text.
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = JsonOut::parse)]
    pub json: Option<JsonOut>,
}

#[derive(Parser, Debug)]
#[command(
    name = "hnet",
    version = concat!(env!("CARGO_PKG_VERSION"), " (", env!("HNET_LIBTORCH"), ")"),
    about = "H-Net: unsupervised stereo depth estimation (train, evaluate, predict) on libtorch",
    long_about = "H-Net (Huang et al., ICCV 2021): a Siamese ResNet18 encoder-decoder with Mutual Epipolar \
Attention and optimal-transport matching, trained without depth labels by view synthesis on rectified \
stereo pairs. Start with `hnet demo`; see README.md."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Convolution precision: bf16 (channels-last; fast only where the CPU has AMX or AVX512-BF16,
    /// emulated and slower elsewhere) or fp32. Default: bf16 where the CPU has amx_bf16 or avx512_bf16, else fp32. Weights, optimiser
    /// state, losses and Sinkhorn stay fp32 either way, and checkpoints load under both.
    #[arg(long, global = true, value_enum)]
    pub precision: Option<crate::model::precision::Precision>,
    /// CPU threads for libtorch (default: libtorch's choice, the physical cores).
    #[arg(long, global = true)]
    pub threads: Option<i32>,
    /// Device for the network: auto (CUDA where libtorch sees it, else the CPU), cpu or cuda.
    #[arg(long, global = true, value_enum, default_value_t = crate::device::DeviceChoice::Auto)]
    pub device: crate::device::DeviceChoice,
    /// More log output (-v: debug, -vv: trace); HNET_LOG, if set, takes precedence.
    #[arg(short, long, global = true, action = clap::ArgAction::Count, conflicts_with = "quiet")]
    pub verbose: u8,
    /// Less log output (-q: warnings and errors only, -qq: errors only).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub quiet: u8,
}

impl Cli {
    /// The log filter that -v / -q ask for (HNET_LOG overrides it).
    pub fn log_level(&self) -> &'static str {
        match (self.verbose, self.quiet) {
            (0, 0) => "info",
            (1, _) => "debug",
            (v, _) if v >= 2 => "trace",
            (_, 1) => "warn",
            _ => "error",
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Train on the synthetic world for a few minutes and show before/after metrics and depth maps.
    Demo(demo::DemoArgs),
    /// Does the matching find the true match, does the disparity follow it, and what does the post-processing make of the true disparity? (held-out synthetic pairs)
    Diagnose(diagnose::DiagnoseArgs),
    /// Self-supervised training (synthetic world, KITTI, Cityscapes or a folder of pairs).
    Train(train::TrainArgs),
    /// Depth maps (colour PNG, 16-bit PNG, .npy) for a pair or two folders of pairs.
    Predict(predict::PredictArgs),
    /// Fine-tune on one pair without labels (test-time adaptation), then predict and score it.
    Adapt(adapt::AdaptArgs),
    /// Average several checkpoints of one run into one (weights and BatchNorm statistics), for inference.
    Average(average::AverageArgs),
    /// Draw a run's metrics.jsonl as a PNG (training loss, validation metrics).
    Plot(plot::PlotArgs),
    /// Render the synthetic stereo world to disk (images, 16-bit depth, calib.json).
    #[command(long_about = synth::LONG_ABOUT)]
    Synth(synth::SynthArgs),
    /// Time a training step and an inference; report peak memory.
    Bench(bench::BenchArgs),
    /// Parameter counts of every variant next to the paper's Table 3.
    Params(params::ParamsArgs),
    /// Evaluate: KITTI Eigen protocol, Cityscapes, or a folder of pairs against disparity ground truth.
    Eval(eval::EvalArgs),
    /// Compute and cache a KITTI split's ground-truth depth.
    ExportGt(export_gt::ExportGtArgs),
}

pub fn run(cli: Cli) -> Result<()> {
    use crate::model::precision;
    if let Some(t) = cli.threads {
        anyhow::ensure!(t >= 1, "--threads must be at least 1, got {t}");
        tch::set_num_threads(t);
    }
    let device = crate::device::resolve(cli.device)?;
    crate::device::select(device);
    precision::set(cli.precision.unwrap_or_else(|| precision::detect_default(device)));
    match cli.command {
        Command::Demo(a) => demo::run(a),
        Command::Diagnose(a) => diagnose::run(a),
        Command::Train(a) => train::run(a),
        Command::Predict(a) => predict::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Adapt(a) => adapt::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Average(a) => average::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Params(a) => params::run(a),
        Command::Eval(a) => eval::run(a),
        Command::ExportGt(a) => export_gt::run(a),
    }
}
