//! KITTI Eigen-split evaluation: ground truth from the cache or velodyne/benchmark maps,
//! predictions from a `.npy` (split order) or any [`DisparityPredictor`]; depth = 5.4 / d.
use super::protocol::{evaluate_frames, DispToDepth, EvalReport, Protocol, KITTI_STEREO_SCALE};
use super::DisparityPredictor;
use crate::data::check_missing;
use crate::data::kitti::gt::GroundTruth;
use crate::data::kitti::KittiRaw;
use crate::data::StereoDataset;
use anyhow::{bail, Result};
use tch::Tensor;

/// Evaluates an `N×H×W` disparity array (N = split length, split order) against `gt`.
pub fn evaluate_npy(ds: &KittiRaw, gt: &GroundTruth, disps: &Tensor, p: &Protocol) -> Result<EvalReport> {
    let n = ds.entries().len();
    if disps.dim() != 3 || disps.size()[0] as usize != n {
        bail!("predicted disparities have shape {:?}; expected {n}×H×W (one per split frame)", disps.size());
    }
    let names: Vec<String> = ds.entries().iter().map(|e| e.name()).collect();
    evaluate_frames(
        &gt.maps,
        &names,
        &mut |i| Ok(disps.get(i as i64)),
        &|_| DispToDepth::StereoScale(KITTI_STEREO_SCALE),
        p,
        false,
    )
}

/// Runs `predictor` on every frame that has GT and evaluates it. Frames whose images are missing
/// are an error listing them, or skipped with `skip_missing`. `keep` keeps the disparities.
pub fn evaluate_predictor(
    ds: &KittiRaw,
    gt: &GroundTruth,
    predictor: &mut dyn DisparityPredictor,
    p: &Protocol,
    skip_missing: bool,
    keep: bool,
) -> Result<EvalReport> {
    let entries = ds.entries();
    let missing: Vec<_> = entries
        .iter()
        .enumerate()
        .map(|(i, e)| if gt.maps[i].is_some() { ds.missing_files(e, true, false) } else { vec![] })
        .collect();
    let skipped = check_missing("test frames", &missing, skip_missing)?;
    let maps: Vec<Option<Tensor>> = gt
        .maps
        .iter()
        .enumerate()
        .map(|(i, m)| if skipped.contains(&i) { None } else { m.as_ref().map(|t| t.shallow_clone()) })
        .collect();
    let names: Vec<String> = entries.iter().map(|e| e.name()).collect();
    let mut disp_for = |i: usize| -> Result<Tensor> {
        let pair = ds.get(i)?;
        let d = tch::no_grad(|| predictor.predict_left(&pair.left, &pair.right))?;
        // `r` targets are mirrored for the network; mirror the answer back to camera 3's view.
        Ok(if entries[i].side == crate::data::kitti::split::Side::Right { d.flip([-1]) } else { d })
    };
    evaluate_frames(&maps, &names, &mut disp_for, &|_| DispToDepth::StereoScale(KITTI_STEREO_SCALE), p, keep)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::kitti::fixture::write_fixture;
    use crate::data::kitti::gt::{compute_ground_truth, GtKind};
    use crate::image_io::to_vec_f32;
    use tch::{Device, Kind};

    const SPLIT: &str = "2011_09_26/2011_09_26_drive_0002_sync 0000000001 l\n\
                         2011_09_26/2011_09_26_drive_0002_sync 0000000004 l\n\
                         2011_10_03/2011_10_03_drive_0047_sync 7 l\n";

    fn setup() -> (tempfile::TempDir, KittiRaw, GroundTruth) {
        let dir = tempfile::tempdir().unwrap();
        let entries =
            write_fixture(dir.path(), SPLIT, &[("2011_09_26", 1242, 375), ("2011_10_03", 1241, 376)]).unwrap();
        let ds = KittiRaw::new(dir.path(), entries).unwrap();
        let (gt, _) = compute_ground_truth(&ds, GtKind::Velodyne, false).unwrap();
        (dir, ds, gt)
    }

    /// 5.4 / (gt · factor) where GT exists, at `size` (the fixture's wall is one depth per frame,
    /// so a resized constant map is still exact).
    fn oracle_disps(gt: &GroundTruth, factor: f64, size: (i64, i64)) -> Tensor {
        let maps: Vec<Tensor> = gt
            .maps
            .iter()
            .map(|m| {
                let depth = m.as_ref().unwrap().max().double_value(&[]);
                Tensor::full([size.0, size.1], 5.4 / (depth * factor), (Kind::Float, Device::Cpu))
            })
            .collect();
        Tensor::stack(&maps, 0)
    }

    #[test]
    fn perfect_prediction_scores_zero_error() {
        let (_d, ds, gt) = setup();
        let r = evaluate_npy(&ds, &gt, &oracle_disps(&gt, 1.0, (96, 320)), &Protocol::eigen()).unwrap();
        assert_eq!(r.frames.len(), 3);
        assert!(r.mean.abs_rel < 1e-6 && r.mean.rmse < 1e-4, "{:?}", r.mean);
        assert_eq!((r.mean.a1, r.mean.a2, r.mean.a3), (1.0, 1.0, 1.0));
        assert!(r.frames.iter().all(|f| f.pixels > 100));
    }

    #[test]
    fn prediction_scaled_by_1_1_gives_abs_rel_0_1_and_median_scaling_undoes_it() {
        let (_d, ds, gt) = setup();
        let disps = oracle_disps(&gt, 1.1, (375, 1242));
        let r = evaluate_npy(&ds, &gt, &disps, &Protocol::eigen()).unwrap();
        assert!((r.mean.abs_rel - 0.1).abs() < 1e-5, "{}", r.mean.abs_rel);
        assert!((r.mean.rmse_log - 1.1f64.ln()).abs() < 1e-5);
        let mut p = Protocol::eigen();
        p.median_scaling = true;
        let r = evaluate_npy(&ds, &gt, &disps, &p).unwrap();
        assert!(r.mean.abs_rel < 1e-5);
        let (m, s) = r.ratio_mean_std.unwrap();
        assert!((m - 1.0 / 1.1).abs() < 1e-5 && s < 1e-6, "{m} {s}");
    }

    #[test]
    fn a_coarse_ramp_is_resized_bilinearly_with_half_pixel_centres() {
        // Bilinear interpolation reproduces a linear ramp exactly, so the full-size prediction is
        // d(x) = d₀ · (0.8 + 0.4 · s(x) / (w_s − 1)) with s(x) = clamp((x + ½) · w_s / W − ½, 0, w_s − 1)
        // (align_corners = false). A nearest or corner-aligned resize moves s by up to half a
        // coarse pixel, which this 40-column map turns into a visible error.
        let (_d, ds, gt) = setup();
        let (hs, ws) = (12i64, 40i64);
        let ramp = |d0: f64, s: &Tensor| (s * (0.4 / (ws - 1) as f64) + 0.8) * d0;
        let mut coarse = Vec::new();
        let mut expected = 0.0;
        for m in &gt.maps {
            let g = m.as_ref().unwrap();
            let (h, w) = g.size2().unwrap();
            let d0 = 5.4 / g.max().double_value(&[]);
            let s = Tensor::arange(ws, (Kind::Float, Device::Cpu));
            coarse.push(ramp(d0, &s).view([1, ws]).expand([hs, ws], false).contiguous());
            let x = Tensor::arange(w, (Kind::Float, Device::Cpu));
            let s = ((x + 0.5) * (ws as f64 / w as f64) - 0.5).clamp(0.0, (ws - 1) as f64);
            let pred = (ramp(d0, &s).reciprocal() * 5.4).clamp(1e-3, 80.0).view([1, w]).expand([h, w], false);
            // Eigen crop and valid ground truth, as the protocol defines them.
            let (r0, r1) = ((0.40810811 * h as f64) as i64, (0.99189189 * h as f64) as i64);
            let (c0, c1) = ((0.03594771 * w as f64) as i64, (0.96405229 * w as f64) as i64);
            let (g, p) =
                (g.narrow(0, r0, r1 - r0).narrow(1, c0, c1 - c0), pred.narrow(0, r0, r1 - r0).narrow(1, c0, c1 - c0));
            let valid = g.gt(1e-3).logical_and(&g.lt(80.0));
            let rel = (&p - &g).abs() / g.clamp_min(1e-3);
            expected += rel.masked_select(&valid).mean(Kind::Double).double_value(&[]) / 3.0;
        }
        let r = evaluate_npy(&ds, &gt, &Tensor::stack(&coarse, 0), &Protocol::eigen()).unwrap();
        assert!(expected > 0.01, "the ramp must matter: {expected}");
        assert!(
            (r.mean.abs_rel - expected).abs() < 1e-5 * expected,
            "eval {} vs bilinear by hand {expected}",
            r.mean.abs_rel
        );
    }

    #[test]
    fn metrics_agree_with_a_direct_computation() {
        let (_d, ds, gt) = setup();
        // A noisy prediction at GT size, some pixels pushed past the clamp range.
        let mut rng = crate::rng::Rng::new(7);
        let mut disps = Vec::new();
        let mut expected = [0.0f64; 7];
        for m in &gt.maps {
            let g = m.as_ref().unwrap();
            let (h, w) = g.size2().unwrap();
            let gv = to_vec_f32(g).unwrap();
            let dv: Vec<f32> = gv
                .iter()
                .map(
                    |&x| if rng.chance(0.05) { 100.0 } else { 5.4 / (x.max(1.0) * (0.7 + 0.6 * rng.uniform() as f32)) },
                )
                .collect();
            // Direct: crop, mask, clamp, metrics.
            let (r0, r1) = ((0.40810811 * h as f64) as usize, (0.99189189 * h as f64) as usize);
            let (c0, c1) = ((0.03594771 * w as f64) as usize, (0.96405229 * w as f64) as usize);
            let mut acc = [0.0f64; 7];
            let mut n = 0.0;
            let (mut se, mut sle) = (0.0, 0.0);
            for r in r0..r1 {
                for c in c0..c1 {
                    let i = r * w as usize + c;
                    let gt = gv[i] as f64;
                    if !(gt > 1e-3 && gt < 80.0) {
                        continue;
                    }
                    let pred = ((5.4 / dv[i]) as f64).clamp(1e-3, 80.0);
                    n += 1.0;
                    acc[0] += (gt - pred).abs() / gt;
                    acc[1] += (gt - pred).powi(2) / gt;
                    se += (gt - pred).powi(2);
                    sle += (gt.ln() - pred.ln()).powi(2);
                    let t = (gt / pred).max(pred / gt);
                    acc[4] += (t < 1.25) as i32 as f64;
                    acc[5] += (t < 1.5625) as i32 as f64;
                    acc[6] += (t < 1.953125) as i32 as f64;
                }
            }
            let per = [acc[0] / n, acc[1] / n, (se / n).sqrt(), (sle / n).sqrt(), acc[4] / n, acc[5] / n, acc[6] / n];
            for k in 0..7 {
                expected[k] += per[k] / 3.0;
            }
            disps.push(Tensor::from_slice(&dv).view([h, w]));
        }
        // Frames differ in size: stack after padding is not possible, so evaluate via the predictor path.
        struct Replay(Vec<Tensor>, usize);
        impl DisparityPredictor for Replay {
            fn predict_left(&mut self, _l: &Tensor, _r: &Tensor) -> Result<Tensor> {
                self.1 += 1;
                Ok(self.0[self.1 - 1].shallow_clone())
            }
        }
        let mut pred = Replay(disps, 0);
        let r = evaluate_predictor(&ds, &gt, &mut pred, &Protocol::eigen(), false, false).unwrap();
        assert_eq!(pred.1, 3);
        for (got, want) in r.mean.values().iter().zip(expected) {
            assert!((got - want).abs() < 1e-4 * want.abs().max(1.0), "{got} vs {want}");
        }
        assert!(r.mean.a1 < 0.9 && r.mean.abs_rel > 0.05, "the noise should matter: {:?}", r.mean);
    }

    /// Stand-in: disparity from the horizontal shift between left and right (the fixture's
    /// texture moves by fx·B/z px), converted to network units by d = px / (0.58 · 0.1 · W).
    struct BlockMatch;
    impl DisparityPredictor for BlockMatch {
        fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
            let (_, h, w) = left.size3()?;
            // Right = texture(u + shift): right[u] = left[u + shift], so compare left shifted the other way.
            let best = (1..120)
                .map(|s| {
                    let a = left.narrow(2, s, w - s);
                    let b = right.narrow(2, 0, w - s);
                    (s, (a - b).abs().mean(Kind::Float).double_value(&[]))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap()
                .0;
            Ok(Tensor::full([h, w], best as f64 / (0.058 * w as f64), (Kind::Float, Device::Cpu)))
        }
    }

    #[test]
    fn predictor_sees_the_pair_and_missing_images_are_listed_or_skipped() {
        let (dir, ds, gt) = setup();
        let r = evaluate_predictor(&ds, &gt, &mut BlockMatch, &Protocol::eigen(), false, false).unwrap();
        // Integer-pixel matching of a 0.27 m-offset wall: within a few percent.
        assert!(r.mean.abs_rel < 0.05 && r.mean.a1 == 1.0, "{:?}", r.mean);
        std::fs::remove_file(dir.path().join("2011_10_03/2011_10_03_drive_0047_sync/image_03/data/0000000007.png"))
            .unwrap();
        let msg = format!(
            "{:#}",
            evaluate_predictor(&ds, &gt, &mut BlockMatch, &Protocol::eigen(), false, false).err().unwrap()
        );
        assert!(msg.contains("1 of 3") && msg.contains("image_03/data/0000000007.png"), "{msg}");
        let r = evaluate_predictor(&ds, &gt, &mut BlockMatch, &Protocol::eigen(), true, false).unwrap();
        assert_eq!((r.frames.len(), r.skipped.len()), (2, 1));
    }

    #[test]
    fn wrong_disparity_count_or_shape_is_an_error() {
        let (dir, ds, gt) = setup();
        let two = Tensor::ones([2, 10, 30], (Kind::Float, Device::Cpu));
        assert!(evaluate_npy(&ds, &gt, &two, &Protocol::eigen()).is_err());
        let p = dir.path().join("p.npy");
        two.write_npy(&p).unwrap();
        let msg = format!("{:#}", super::super::protocol::load_pred_disps(&p, 3).err().unwrap());
        assert!(msg.contains("hold 2 maps") && msg.contains("3 frames"), "{msg}");
        Tensor::ones([3, 10], (Kind::Float, Device::Cpu)).write_npy(&p).unwrap();
        assert!(format!("{:#}", super::super::protocol::load_pred_disps(&p, 3).err().unwrap()).contains("N×H×W"));
        let nan = Tensor::ones([3, 10, 30], (Kind::Float, Device::Cpu));
        let _ = nan.get(1).get(4).get(7).fill_(f64::NAN);
        nan.write_npy(&p).unwrap();
        let msg = format!("{:#}", super::super::protocol::load_pred_disps(&p, 3).err().unwrap());
        assert!(msg.contains("map 1") && msg.contains("NaN"), "{msg}");
        Tensor::ones([3, 10, 30], (Kind::Int64, Device::Cpu)).write_npy(&p).unwrap();
        let msg = format!("{:#}", super::super::protocol::load_pred_disps(&p, 3).err().unwrap());
        assert!(msg.contains("float32"), "{msg}");
        std::fs::write(&p, b"not a numpy file").unwrap();
        assert!(format!("{:#}", super::super::protocol::load_pred_disps(&p, 3).err().unwrap()).contains("p.npy"));
    }

    #[test]
    fn right_target_lines_are_mirrored_into_a_valid_pair() {
        let dir = tempfile::tempdir().unwrap();
        let split = "2011_09_26/2011_09_26_drive_0002_sync 3 r\n";
        let entries = write_fixture(dir.path(), split, &[("2011_09_26", 1242, 375)]).unwrap();
        let ds = KittiRaw::new(dir.path(), entries).unwrap();
        let (gt, _) = compute_ground_truth(&ds, GtKind::Velodyne, false).unwrap();
        // GT of an `r` line is camera 3's projection: a point 20 m ahead sits fx·B/z px further left.
        let point = [[20.0f32, 1.0, 0.0, 1.0]];
        let col = |cam: u8| {
            let d = crate::data::kitti::velodyne::project_to_depth(&point, &ds.calib("2011_09_26", cam).unwrap());
            d.depth.iter().position(|&v| v > 0.0).unwrap() % d.width
        };
        let shift = col(2) as f64 - col(3) as f64;
        assert!((shift - 721.5377 * 0.54 / (20.0 - 0.27)).abs() < 1.5, "{shift}");
        assert!(gt.maps[0].as_ref().unwrap().max().double_value(&[]) > 0.0);
        // Block matching finds the true disparity only if the mirrored pair is a real left/right pair.
        let r = evaluate_predictor(&ds, &gt, &mut BlockMatch, &Protocol::eigen(), false, false).unwrap();
        assert!(r.mean.abs_rel < 0.05 && r.mean.a1 == 1.0, "{:?}", r.mean);

        // The answer is mirrored back: a predictor right on the first half of the (mirrored) image
        // it was given and 3× too far on the rest is right on camera 3's second half, which is
        // all the ground truth keeps here. Without the flip-back its wrong half would be scored.
        struct Lopsided;
        impl DisparityPredictor for Lopsided {
            fn predict_left(&mut self, left: &Tensor, right: &Tensor) -> Result<Tensor> {
                let d = BlockMatch.predict_left(left, right)?;
                let w = d.size()[1];
                let _ = d.narrow(1, w / 2, w - w / 2).g_div_scalar_(3.0);
                Ok(d)
            }
        }
        let mut gt = gt;
        let map = gt.maps[0].as_mut().unwrap();
        let w = map.size()[1];
        let _ = map.narrow(1, 0, w / 2 + 20).fill_(0.0);
        assert!(map.max().double_value(&[]) > 0.0, "ground truth left on camera 3's second half");
        let r = evaluate_predictor(&ds, &gt, &mut Lopsided, &Protocol::eigen(), false, false).unwrap();
        assert!(r.mean.abs_rel < 0.05 && r.mean.a1 == 1.0, "scored the wrong half: {:?}", r.mean);
    }
}
