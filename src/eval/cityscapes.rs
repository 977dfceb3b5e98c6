//! Cityscapes depth evaluation: GT depth = baseline·fx / disparity, the bottom 25% of rows
//! (car bonnet) dropped as is customary, and each image's own fx and baseline for metric depth.
use super::protocol::{evaluate_frames, DispToDepth, EvalReport, Protocol};
use super::DisparityPredictor;
use crate::data::cityscapes::Cityscapes;
use crate::data::StereoDataset;
use anyhow::{bail, Result};
use tch::Tensor;

/// Predictions of the network: from an `N×H×W` array in frame order, or a predictor.
pub enum Predictions<'a> {
    Array(Tensor),
    Predictor(&'a mut dyn DisparityPredictor),
}

/// Evaluates Cityscapes frames; frames with missing files are an error listing them, or
/// skipped with `skip_missing`.
/// `keep` keeps the disparities in the report.
pub fn evaluate(
    ds: &Cityscapes,
    preds: Predictions<'_>,
    p: &Protocol,
    skip_missing: bool,
    keep: bool,
) -> Result<EvalReport> {
    let frames = ds.frames();
    let need_images = matches!(preds, Predictions::Predictor(_));
    let missing: Vec<_> = frames.iter().map(|f| ds.missing_files(f, need_images)).collect();
    let bad = crate::data::check_missing("Cityscapes frames", &missing, skip_missing)?;
    if let Predictions::Array(a) = &preds {
        if a.dim() != 3 || a.size()[0] as usize != frames.len() {
            bail!(
                "predicted disparities have shape {:?}; expected {}×H×W (frames sorted by city, then name)",
                a.size(),
                frames.len()
            );
        }
    }
    let mut gts = Vec::with_capacity(frames.len());
    let mut rigs = Vec::with_capacity(frames.len());
    for i in 0..frames.len() {
        if bad.contains(&i) {
            gts.push(None);
            rigs.push(DispToDepth::StereoScale(1.0));
            continue;
        }
        let (depth, fx, baseline) = ds.depth(i)?;
        gts.push(Some(depth));
        rigs.push(DispToDepth::Rig { fx, baseline });
    }
    let names: Vec<String> = frames.iter().map(|f| format!("{}/{}", f.city, f.name)).collect();
    let mut preds = preds;
    let mut disp_for = |i: usize| -> Result<Tensor> {
        match &mut preds {
            Predictions::Array(a) => Ok(a.get(i as i64)),
            Predictions::Predictor(pr) => {
                let pair = ds.get(i)?;
                tch::no_grad(|| pr.predict_left(&pair.left, &pair.right))
            }
        }
    };
    evaluate_frames(&gts, &names, &mut disp_for, &|i| rigs[i], p, keep)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::cityscapes::write_fixture;
    use tch::{Device, Kind};

    #[test]
    fn oracle_scores_zero_and_bonnet_rows_are_ignored() {
        let dir = tempfile::tempdir().unwrap();
        write_fixture(
            dir.path(),
            "test",
            &[("bonn", "bonn_000001_000019", 12.0), ("bonn", "bonn_000002_000019", 25.0)],
            64,
            32,
        )
        .unwrap();
        let ds = Cityscapes::open(dir.path(), "test").unwrap();
        // Network disparity whose metric depth through each frame's own rig is the GT; the
        // bottom quarter is garbage that the protocol must not see.
        let mut maps = Vec::new();
        for i in 0..2 {
            let (gt, fx, b) = ds.depth(i).unwrap();
            let d = (gt.reciprocal() * (fx * b / (0.058 * 64.0))).to_kind(Kind::Float);
            let _ = d.narrow(0, 24, 8).fill_(1e-4);
            maps.push(d);
        }
        let r =
            evaluate(&ds, Predictions::Array(Tensor::stack(&maps, 0)), &Protocol::cityscapes(), false, false).unwrap();
        assert!(r.mean.abs_rel < 1e-5 && r.mean.a1 == 1.0, "{:?}", r.mean);
        assert_eq!(r.frames[0].pixels, 24 * 64);
        let r = evaluate(&ds, Predictions::Array(Tensor::stack(&maps, 0)), &Protocol::eigen_benchmark(), false, false)
            .unwrap();
        assert!(r.mean.abs_rel > 0.1, "without the crop the bonnet rows count");
        // Missing files and a wrong count.
        std::fs::remove_file(dir.path().join("camera/test/bonn/bonn_000002_000019_camera.json")).unwrap();
        let ones = Tensor::ones([2, 8, 16], (Kind::Float, Device::Cpu));
        let msg = format!(
            "{:#}",
            evaluate(&ds, Predictions::Array(ones.shallow_clone()), &Protocol::cityscapes(), false, false)
                .err()
                .unwrap()
        );
        assert!(msg.contains("1 of 2") && msg.contains("bonn_000002_000019_camera.json"), "{msg}");
        let r = evaluate(&ds, Predictions::Array(ones), &Protocol::cityscapes(), true, false).unwrap();
        assert_eq!((r.frames.len(), r.skipped.len()), (1, 1));
        let three = Tensor::ones([3, 8, 16], (Kind::Float, Device::Cpu));
        assert!(evaluate(&ds, Predictions::Array(three), &Protocol::cityscapes(), true, false).is_err());
    }

    #[test]
    fn predictor_path_uses_each_frames_rig() {
        let dir = tempfile::tempdir().unwrap();
        write_fixture(
            dir.path(),
            "val",
            &[("bonn", "bonn_000001_000019", 12.0), ("ulm", "ulm_000003_000019", 30.0)],
            256,
            16,
        )
        .unwrap();
        let ds = Cityscapes::open(dir.path(), "val").unwrap();
        /// Stand-in: finds the integer shift between left and right and converts it to network units.
        struct Shift;
        impl DisparityPredictor for Shift {
            fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
                let (_, h, w) = left.size3()?;
                let best = (1..20)
                    .map(|s| {
                        (
                            s,
                            (left.narrow(2, s, w - s) - right.narrow(2, 0, w - s))
                                .abs()
                                .mean(Kind::Float)
                                .double_value(&[]),
                        )
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap()
                    .0;
                Ok(Tensor::full([h, w], best as f64 / (0.058 * w as f64), (Kind::Float, Device::Cpu)))
            }
        }
        let r = evaluate(&ds, Predictions::Predictor(&mut Shift), &Protocol::cityscapes(), false, false).unwrap();
        // fx·B at 256 px is 59.2 px·m: 12 m → 4.93 px, 30 m → 1.97 px; integer matching finds 5 and 2.
        let fxb = 2262.52 * 256.0 / 2048.0 * 0.209313;
        let err = |d: f64| (fxb / (fxb / d).round() - d).abs() / d;
        let expect = (err(12.0) + err(30.0)) / 2.0;
        assert!(expect > 0.005, "the rounding error is visible");
        assert!((r.mean.abs_rel - expect).abs() < 2e-3, "{} vs {expect}", r.mean.abs_rel);
    }
}
