//! `hnet predict`: depth maps for one pair or two folders of pairs, as a colour-mapped PNG
//! (magma, near = bright), a 16-bit PNG (metres × 256, KITTI's format) and a float32 `.npy`.
use crate::data::calib::RigCalib;
use crate::data::pairs::is_image;
use crate::image_io::{colorize_inverse, load_rgb, require_file, save_rgb, write_bytes_atomic, write_depth_maps};
use crate::inference::{load_model, InputSize};
use crate::progress::Progress;
use crate::viz::attention::{attention_picture, attention_rows};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct PredictArgs {
    /// A checkpoint: a run folder (its latest checkpoint) or a checkpoint folder.
    #[arg(long)]
    pub checkpoint: PathBuf,
    #[command(flatten)]
    pub stages: super::StagesArg,
    #[command(flatten)]
    pub size: super::SizeArg,
    /// Left image, or a folder of left images.
    #[arg(long)]
    pub left: PathBuf,
    /// Right image, or a folder of right images with the same file names.
    #[arg(long)]
    pub right: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the right view's depth.
    #[arg(long)]
    pub both: bool,
    /// Your rig's calib.json (`fx`, `baseline`, Middlebury's `doffs`); --fx, --baseline and --doffs
    /// override its values.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Stereo baseline of your rig in metres (default: calib.json's, else KITTI's 0.54).
    #[arg(long)]
    pub baseline: Option<f64>,
    /// Focal length in pixels at the input size (default: calib.json's, else 0.58 × width, KITTI's ratio).
    #[arg(long)]
    pub fx: Option<f64>,
    /// Middlebury's doffs, the principal points' x offset in pixels: depth = fx·B/(d + doffs)
    /// (default: calib.json's, else 0).
    #[arg(long)]
    pub doffs: Option<f64>,
    /// Also draw, for the left pixel X,Y (input pixels), the attention weights / OT transport
    /// plan over the matching row of the right image at every attention level
    /// (`<name>_attention.png`, with the numbers in `<name>_attention.json`).
    #[arg(long, value_name = "X,Y", value_parser = parse_pixel)]
    pub attention: Option<(f64, f64)>,
}

fn parse_pixel(s: &str) -> Result<(f64, f64), String> {
    let (x, y) = s.split_once(',').ok_or_else(|| format!("expected X,Y, got {s:?}"))?;
    let num = |v: &str| v.trim().parse::<f64>().map_err(|_| format!("{v:?} is not a number"));
    Ok((num(x)?, num(y)?))
}

/// (left, right) files: the pair itself, or folders matched by file name. Checks every file
/// exists and that both images of a pair have the same size before anything is written.
pub fn collect_pairs(left: &Path, right: &Path) -> Result<Vec<(PathBuf, PathBuf)>> {
    let pairs = if left.is_dir() {
        if !right.is_dir() {
            bail!("--left {} is a folder, so --right {} must be one too", left.display(), right.display());
        }
        let mut lefts: Vec<PathBuf> = std::fs::read_dir(left)
            .with_context(|| format!("cannot list {}", left.display()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| is_image(p))
            .collect();
        lefts.sort();
        if lefts.is_empty() {
            bail!("no images in {}", left.display());
        }
        let missing: Vec<String> = lefts
            .iter()
            .filter(|l| !right.join(l.file_name().unwrap()).is_file())
            .map(|l| l.display().to_string())
            .collect();
        if !missing.is_empty() {
            bail!(
                "{} left images have no partner of the same name in {}: {}",
                missing.len(),
                right.display(),
                crate::listing::some_of(&missing)
            );
        }
        lefts
            .into_iter()
            .map(|l| {
                let r = right.join(l.file_name().unwrap());
                (l, r)
            })
            .collect()
    } else {
        require_file(left, "left image")?;
        require_file(right, "right image")?;
        vec![(left.to_path_buf(), right.to_path_buf())]
    };
    for (l, r) in &pairs {
        let dl = image::image_dimensions(l).with_context(|| format!("cannot read image {}", l.display()))?;
        let dr = image::image_dimensions(r).with_context(|| format!("cannot read image {}", r.display()))?;
        if dl != dr {
            bail!("pair sizes differ: {} is {}x{} but {} is {}x{}", l.display(), dl.0, dl.1, r.display(), dr.0, dr.1);
        }
    }
    Ok(pairs)
}

/// The rig: `--calib`'s file if given, with `--fx`, `--baseline` and `--doffs` overriding it.
fn rig_calib(args: &PredictArgs) -> Result<RigCalib> {
    let mut calib = args.calib.as_deref().map(RigCalib::load).transpose()?.unwrap_or_default();
    for (flag, value) in [("--fx", args.fx), ("--baseline", args.baseline)] {
        if value.is_some_and(|v| !(v > 0.0 && v.is_finite())) {
            bail!("{flag} must be a positive number, got {}", value.unwrap_or_default());
        }
    }
    calib.fx = args.fx.or(calib.fx);
    calib.baseline = args.baseline.or(calib.baseline);
    calib.doffs = args.doffs.unwrap_or(calib.doffs);
    Ok(calib)
}

pub fn run(args: PredictArgs) -> Result<()> {
    let pairs = collect_pairs(&args.left, &args.right)?;
    let calib = rig_calib(&args)?;
    let model =
        load_model(&args.checkpoint, crate::device::selected())?.at_size(args.size.size.unwrap_or(InputSize::Native));
    let model = model.with_stages(args.stages.stages());
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    // A bar for folders; each pair's line is printed above it.
    let bar = if pairs.len() > 1 { Progress::new("predicting", pairs.len(), "pairs") } else { Progress::hidden() };
    for (l, r) in &pairs {
        let (left, right) = (load_rgb(l)?, load_rgb(r)?);
        let w = left.size()[2];
        let started = std::time::Instant::now();
        let (dl, dr) = model.predict_pair(&left, &right)?;
        let seconds = started.elapsed().as_secs_f64();
        let stem = l.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "pair".into());
        let depth = calib.metric_depth(&dl, w);
        write_depth_maps(&args.out, &stem, &depth)?;
        if let Some((x, y)) = args.attention {
            let h = left.size()[1];
            if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
                bail!("--attention {x},{y} is outside {} ({w}x{h})", l.display());
            }
            let rows = attention_rows(&model.attention_for_pair(&left, &right)?, x, y, w, h);
            let colour = colorize_inverse(&depth.clamp_min(1e-3).reciprocal())?;
            save_rgb(
                &args.out.join(format!("{stem}_attention.png")),
                &attention_picture(&left, &right, &colour, &rows, x, y),
            )?;
            let text = serde_json::to_string_pretty(&serde_json::json!({"x": x, "y": y, "levels": rows}))?;
            write_bytes_atomic(&args.out.join(format!("{stem}_attention.json")), text)?;
        }
        if args.both {
            write_depth_maps(&args.out, &format!("{stem}_right"), &calib.metric_depth(&dr, w))?;
        }
        bar.println(&format!(
            "{} -> {} ({seconds:.2} s)",
            l.display(),
            args.out.join(format!("{stem}_depth.png")).display()
        ));
        bar.inc(String::new);
    }
    bar.finish();
    Ok(())
}
