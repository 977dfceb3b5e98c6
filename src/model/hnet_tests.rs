//! Tests of [`super::HNet`]: shapes, starts, gradients and what each stage passes on.
use super::*;
use crate::model::config::{Stages, Variant};
use tch::{Device, Kind};

fn images(b: i64, h: i64, w: i64) -> (Tensor, Tensor) {
    let o = (Kind::Float, Device::Cpu);
    (Tensor::rand([b, 3, h, w], o), Tensor::rand([b, 3, h, w], o))
}

#[test]
fn output_shapes_for_every_variant_and_odd_sizes() {
    tch::manual_seed(0);
    // Every preset, and hnet-plan padded at the sides and refined on the image grid.
    let padded = ModelConfig { side_padding: 32, ..ModelConfig::preset(Variant::HnetPlan) }
        .with_plan(|p| p.refine_image_patch = 5);
    let iterative = ModelConfig::preset(Variant::HnetPlan).with_plan(|p| p.gru_iterations = 2);
    let configs = Variant::ALL
        .map(|v| (v.name(), ModelConfig::preset(v)))
        .into_iter()
        .chain([("hnet-plan padded", padded), ("hnet-plan iterative", iterative)]);
    for (v, cfg) in configs {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = HNet::new(&vs.root(), &cfg);
        for (h, w) in [(64, 96), (70, 100)] {
            let (l, r) = images(2, h, w);
            let out = net.forward_t(&l, &r, Mode::Infer);
            for s in 0..NUM_SCALES {
                let expect_h = if s == 0 { h } else { (h as f64 / 2f64.powi(s as i32)).ceil() as i64 };
                let expect_w = if s == 0 { w } else { (w as f64 / 2f64.powi(s as i32)).ceil() as i64 };
                assert_eq!(out.disps[s].size(), vec![4, 1, expect_h, expect_w], "{v} {h}x{w} scale {s}");
            }
            if let Some(readout) = &out.readout {
                let expect_w = (w as f64 / 2.0).ceil() as i64; // refined down to the 1/2 grid
                assert_eq!(readout.size()[3], expect_w, "{v} {h}x{w} read-out");
            }
            let (dl, _) = net.predict_disp(&l, &r);
            assert_eq!(dl.size(), vec![2, 1, h, w]);
        }
    }
}

#[test]
fn side_padding_keeps_the_disparity_units() {
    // A fresh hnet-plan (the same weights twice) reads a textured pair's constant 6 px shift in
    // the middle columns alike with and without padded sides: the crop and the disparity
    // units follow the real image (units of the padded width would read 7.2 px).
    tch::manual_seed(4);
    let (h, w, d) = (64, 320, 6.0);
    let wide = Tensor::rand([1, 3, h, w + 6], (Kind::Float, Device::Cpu))
        .upsample_nearest2d([h, 2 * (w + 6)], None, None)
        .narrow(3, 0, w + 6);
    let (l, r) = (wide.narrow(3, 0, w), wide.narrow(3, 6, w));
    let middle_mean = |side_padding: i64| {
        let vs = nn::VarStore::new(Device::Cpu);
        tch::manual_seed(5);
        let net = HNet::new(&vs.root(), &ModelConfig { side_padding, ..ModelConfig::preset(Variant::HnetPlan) });
        let (dl, _) = net.predict_disp(&l, &r);
        assert_eq!(dl.size(), vec![1, 1, h, w]);
        crate::model::depth::disp_to_pixels(&dl, w).narrow(3, 64, 192).mean(Kind::Float).double_value(&[])
    };
    let (bare, padded) = (middle_mean(0), middle_mean(32));
    assert!(
        (bare - d).abs() < 1.0 && (padded - d).abs() < 1.0,
        "middle reads {bare} px bare, {padded} px padded (truth {d})"
    );
    assert!((padded - bare).abs() < 0.5, "padding moved the middle from {bare} to {padded} px");
}

#[test]
fn heads_start_near_one_percent_of_width() {
    // With gated fusion and zero-started attention (the presets) the heads see the backbone's
    // features alone, so this is the heads' own start.
    let vs = nn::VarStore::new(Device::Cpu);
    let net = HNet::new(&vs.root(), &ModelConfig::preset(Variant::Hnet));
    let (l, r) = images(1, 64, 128);
    let (d, _) = net.predict_disp(&l, &r);
    let px = crate::model::depth::disp_to_pixels(&d, 128).mean(Kind::Float).double_value(&[]);
    assert!(px > 0.5 && px < 2.5, "mean starting disparity {px} px of 128");
}

#[test]
fn gradients_are_finite_for_every_variant() {
    tch::manual_seed(1);
    for v in Variant::ALL {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = HNet::new(&vs.root(), &ModelConfig::preset(v));
        let (l, r) = images(1, 64, 64);
        let out = net.forward_t(&l, &r, Mode::Train);
        let loss = out.disps.iter().map(|s| s.mean(Kind::Float)).fold(Tensor::from(0.0f32), |a, b| a + b);
        loss.backward();
        let mut with_grad = 0;
        for t in vs.trainable_variables() {
            let g = t.grad();
            if g.defined() {
                assert_eq!(g.isfinite().all().int64_value(&[]), 1, "{v}: non-finite gradient");
                with_grad += 1;
            }
        }
        assert!(with_grad > 10, "{v}: gradients reached only {with_grad} tensors");
    }
}

/// Gives the zero-initialised parts (fusion convolutions, attention output projections) small
/// random weights, as training would, so information can cross between the views.
fn perturb_zero_init(vs: &nn::VarStore) {
    tch::no_grad(|| {
        for (name, mut t) in vs.variables() {
            if name.starts_with("fusion") || name.contains(".out.") {
                t.copy_(&(Tensor::randn_like(&t) * 0.05));
            }
        }
    });
}

/// A network of `variant` from `seed` whose zero-initialised parts are perturbed.
fn perturbed_net(variant: Variant, seed: i64) -> (nn::VarStore, HNet) {
    tch::manual_seed(seed);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = HNet::new(&vs.root(), &ModelConfig::preset(variant));
    perturb_zero_init(&vs);
    (vs, net)
}

#[test]
fn views_exchange_information_and_pairs_stay_separate() {
    for v in Variant::ALL {
        let (_vs, net) = perturbed_net(v, 7);
        let (l, r) = images(2, 64, 96);
        let (d0, _) = net.predict_disp(&l, &r);
        // Change the right image of pair 0 only.
        let r2 = r.copy();
        let _ = r2.get(0).g_add_(&(Tensor::rand([3, 64, 96], (Kind::Float, Device::Cpu)) * 0.5));
        let (d1, _) = net.predict_disp(&l, &r2);
        let changed = (d1.get(0) - d0.get(0)).abs().max().double_value(&[]);
        if v == Variant::Backbone {
            assert_eq!(changed, 0.0, "backbone's left disparity must not see the right image");
        } else {
            assert!(changed > 1e-6, "{v}: left disparity ignores the right image ({changed})");
        }
        let other = (d1.get(1) - d0.get(1)).abs().max().double_value(&[]);
        assert_eq!(other, 0.0, "{v}: changing pair 0 changed pair 1");
    }
}

#[test]
fn the_papers_concatenating_fusion_sees_the_right_view_from_the_start() {
    tch::manual_seed(9);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = ModelConfig {
        fusion: crate::model::config::Fusion::Concat,
        zero_start_attention: false,
        ..ModelConfig::preset(Variant::Hnet)
    };
    let net = HNet::new(&vs.root(), &cfg);
    let (l, r) = images(1, 64, 96);
    let (a, _) = net.predict_disp(&l, &r);
    let (b, _) = net.predict_disp(&l, &l);
    assert!((a - b).abs().max().double_value(&[]) > 1e-4, "a fresh concatenating fusion ignores the right image");
}

#[test]
fn fresh_se_sd_computes_the_backbone() {
    tch::manual_seed(3);
    let vs = nn::VarStore::new(Device::Cpu);
    let se_sd = HNet::new(&vs.root(), &ModelConfig::preset(Variant::SeSd));
    let mut vb = nn::VarStore::new(Device::Cpu);
    let backbone = HNet::new(&vb.root(), &ModelConfig::preset(Variant::Backbone));
    vb.copy(&vs).unwrap(); // every backbone variable exists in SE-SD under the same name
    let (l, r) = images(1, 64, 96);
    let (a, b) = (se_sd.predict_disp(&l, &r), backbone.predict_disp(&l, &r));
    assert_eq!((a.0 - b.0).abs().max().double_value(&[]), 0.0);
    assert_eq!((a.1 - b.1).abs().max().double_value(&[]), 0.0);
}

#[test]
fn plan_variant_starts_at_its_read_out() {
    tch::manual_seed(5);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = HNet::new(&vs.root(), &ModelConfig::preset(Variant::HnetPlan));
    let (l, r) = images(1, 64, 128);
    let out = tch::no_grad(|| net.forward_t(&l, &r, Mode::Infer));
    let readout = out.readout.as_ref().expect("hnet-plan returns its read-out");
    let (h3, w3) = (out.disps[2].size()[2], out.disps[2].size()[3]);
    let base = readout.upsample_bilinear2d([h3, w3], false, None, None).clamp_min(0.01);
    let rel = ((&out.disps[2] - &base).abs() / (base.abs() + 1e-3)).max().double_value(&[]);
    assert!(rel < 1e-5, "scale 2 departs from the read-out by {rel}");
    assert!(readout.max().double_value(&[]) > 0.0, "read-out is all zero");
}

#[test]
fn bf16_forward_matches_fp32() {
    use crate::model::precision::{with, Precision};
    for v in [Variant::Backbone, Variant::Hnet, Variant::HnetPlan] {
        // `hnet-plan`'s inference-only choices (propagation's argmax, the left-right check's
        // fill) are discrete: on random images, a rounding difference flips a few of them and
        // carries a disparity from up to 32 px away. They are off here; the network's
        // continuous path, which bf16 changes, is what this compares.
        tch::manual_seed(8);
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = ModelConfig::preset(v).with_plan(|p| (p.propagation_rounds, p.lr_check) = (0, 0.0));
        let net = HNet::new(&vs.root(), &cfg);
        perturb_zero_init(&vs);
        let (l, r) = images(1, 64, 96);
        let (a, _) = net.predict_disp(&l, &r);
        let (b, _) = with(Precision::Bf16, || net.predict_disp(&l, &r));
        // bf16 keeps 8 bits of mantissa: a few parts in a thousand per layer.
        let rel = ((&a - &b).abs() / a.abs().clamp_min(1e-3)).mean(Kind::Float).double_value(&[]);
        assert!(rel < 0.03, "{v}: bf16 disparity differs from fp32 by {rel} on average");
    }
}

#[test]
fn learned_features_learn_from_the_hinge_alone_the_decoder_from_its_own_output() {
    tch::manual_seed(11);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg =
        ModelConfig::preset(Variant::HnetPlan).with_plan(|p| (p.fine_features, p.fine_propagation_rounds) = (8, 1));
    let net = HNet::new(&vs.root(), &cfg);
    let (l, r) = images(1, 64, 128);
    let fine: Vec<_> = vs.variables().into_iter().filter(|(n, _)| n.starts_with("fine.")).collect();
    assert_eq!(fine.len(), 8, "four convolutions' weights and biases");
    let grad = |t: &Tensor| match t.grad() {
        g if g.defined() => g.abs().sum(Kind::Float).double_value(&[]),
        _ => 0.0,
    };
    let fine_grad = || fine.iter().map(|(_, t)| grad(t)).sum::<f64>();
    // The matched output passes no gradient, to the features or to the decoder (without an
    // edge refinement after it, nothing of it trains), so the loss also sees the decoder's own
    // full-resolution output: four scales, the read-out and that one.
    let (out, teacher) = net.forward_with_teacher(&l, &r, 128, false);
    assert!(!out.disps[0].requires_grad(), "the matched output passes a gradient");
    let head = vs.variables().into_iter().find(|(n, _)| n == "decoder.dispconv_0.conv.weight").unwrap().1;
    let outputs = out.loss_disps(4);
    assert_eq!(outputs.len(), 6);
    outputs[5].0.sum(Kind::Float).backward();
    assert!(grad(&head) > 0.0, "the decoder's own output is not in the loss");
    assert_eq!(fine_grad(), 0.0, "the decoder's output passed a gradient to the fine features");
    // The hinge on the features reaches every fine weight.
    let teacher = crate::loss::proxy::Proxy::new(&teacher, 128, 1.0);
    teacher.feature_margin(out.fine_features.as_ref().unwrap()).backward();
    for (name, t) in &fine {
        assert!(grad(t) > 0.0, "{name} gets no gradient from the hinge");
    }
    // The stage moves the output off the decoder's: without it the same weights read otherwise.
    let plain = cfg.clone().with_plan(|p| (p.fine_features, p.fine_propagation_rounds) = (0, 0));
    let with = tch::no_grad(|| net.forward_inner(&cfg, &l, &r, Mode::Infer, 128, None)).disps[0].copy();
    let without = {
        let stripped = HNet { fine: None, ..net };
        tch::no_grad(|| stripped.forward_inner(&plain, &l, &r, Mode::Infer, 128, None)).disps[0].copy()
    };
    assert!((with - without).abs().max().double_value(&[]) > 1e-4, "fine features left the output unchanged");
}

#[test]
fn inference_sweeps_and_jumps_of_the_learned_propagation_change_inference_and_leave_training_alone() {
    tch::manual_seed(12);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg =
        ModelConfig::preset(Variant::HnetPlan).with_plan(|p| (p.fine_features, p.fine_propagation_rounds) = (8, 1));
    let net = HNet::new(&vs.root(), &cfg);
    let (l, r) = images(1, 64, 128);
    let more = cfg.clone().with_plan(|p| p.fine_inference_rounds = 4);
    let run = |c: &ModelConfig, mode: Mode| {
        let stages = c.network_only();
        tch::no_grad(|| net.forward_inner(&stages, &l, &r, mode, 128, None)).disps[0].copy()
    };
    let moved = |a: Tensor, b: Tensor| (a - b).abs().max().double_value(&[]);
    assert!(moved(run(&cfg, Mode::Infer), run(&more, Mode::Infer)) > 1e-4, "four sweeps read as one does");
    assert_eq!(moved(run(&cfg, Mode::Train), run(&more, Mode::Train)), 0.0, "training ran the inference sweeps");
    // Four sweeps at inference are four sweeps in training too: the key is a number of sweeps.
    let four = cfg.clone().with_plan(|p| p.fine_propagation_rounds = 4);
    assert_eq!(moved(run(&four, Mode::Infer), run(&more, Mode::Infer)), 0.0);
    // The same for the jumps: 1 px jumps at inference only.
    let ones = cfg.clone().with_plan(|p| p.fine_inference_jumps = vec![1, 1, 1]);
    assert!(moved(run(&cfg, Mode::Infer), run(&ones, Mode::Infer)) > 1e-4, "the inference jumps were not used");
    assert_eq!(moved(run(&cfg, Mode::Train), run(&ones, Mode::Train)), 0.0, "training ran the inference jumps");
    let trained_on_ones = cfg.clone().with_plan(|p| p.propagation_jumps = vec![1, 1, 1]);
    assert_eq!(moved(run(&trained_on_ones, Mode::Infer), run(&ones, Mode::Infer)), 0.0);
}

#[test]
fn the_iterative_refinement_gives_the_output_and_every_iteration_reaches_the_loss() {
    tch::manual_seed(13);
    let vs = nn::VarStore::new(Device::Cpu);
    // No side padding, so that the cropped 1/4 output is the grid the refinement started on.
    let cfg =
        ModelConfig { side_padding: 0, ..ModelConfig::preset(Variant::HnetPlan) }.with_plan(|p| p.gru_iterations = 3);
    let net = HNet::new(&vs.root(), &cfg);
    let (l, r) = images(1, 64, 128);
    // Fresh, the output is the decoder's 1/4 disparity, each cell its 3×3 mean (edges
    // repeated) spread over its 4×4 pixels: network units do not change with the grid.
    let out = tch::no_grad(|| net.forward_t(&l, &r, Mode::Train));
    let quarter = out.disps[ITERATIVE_SCALE].pad([1, 1, 1, 1], "replicate", None);
    let mean = quarter.avg_pool2d([3, 3], [1, 1], [0, 0], false, true, None::<i64>);
    let expect = mean.upsample_nearest2d([64, 128], None, None);
    let off = (&out.disps[0] - &expect).abs().max().double_value(&[]);
    assert!(off < 1e-6, "a fresh refinement moved the 1/4 disparity by up to {off}");
    // Four scales, the read-out and the two earlier iterations.
    tch::no_grad(|| {
        for (name, mut t) in vs.variables() {
            if name.starts_with("iterative.delta.b") || name.starts_with("iterative.mask.b") {
                t.copy_(&(Tensor::randn_like(&t) * 0.1));
            }
        }
    });
    let out = net.forward_t(&l, &r, Mode::Train);
    let outputs = out.loss_disps(4);
    assert_eq!(outputs.len(), 7);
    let gru: Vec<_> = vs.variables().into_iter().filter(|(n, _)| n.starts_with("iterative.")).collect();
    outputs[5].0.mean(Kind::Float).backward();
    for (name, t) in &gru {
        let g = t.grad();
        assert!(g.defined() && g.abs().sum(Kind::Float).double_value(&[]) > 0.0, "{name}: no gradient");
    }
    let encoder = vs.variables().into_iter().find(|(n, _)| n == "encoder.layer1.0.conv1.weight").unwrap().1;
    assert!(encoder.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "the correlation's gradient stops");
}

#[test]
fn mismatched_inputs_are_rejected() {
    let o = (Kind::Float, Device::Cpu);
    let (l, r) = (Tensor::rand([3, 64, 64], o), Tensor::rand([3, 64, 96], o));
    assert!(format!("{}", HNet::check_pair(&l, &r).unwrap_err()).contains("differ"));
    let gray = Tensor::rand([1, 64, 64], o);
    assert!(format!("{}", HNet::check_pair(&gray, &gray).unwrap_err()).contains("[3, H, W]"));
    let small = Tensor::rand([3, 20, 30], o);
    assert!(HNet::check_pair(&small, &small).is_ok(), "small pairs are padded, not refused");
}

#[test]
fn fills_only_keeps_the_network_s_disparity_wherever_its_two_views_agree() {
    // `--fills-only` on a fresh hnet-plan and a synthetic pair: the network's own disparity,
    // except on the pixels the left-right check rejects and the edge strips, which the fills move.
    use crate::data::synthetic::{render_pair, SyntheticConfig};
    use crate::model::depth::disp_to_pixels;
    use crate::model::plan::band::band_pixels;
    use crate::model::plan::consistency::consistent;
    tch::manual_seed(4);
    let cfg = ModelConfig::preset(Variant::HnetPlan);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = HNet::new(&vs.root(), &cfg);
    let (h, w) = (64, 160);
    let pair = render_pair(&SyntheticConfig { width: w, height: h, seed: 9, count: 1 }, 0);
    let both = |stages: &ModelConfig| {
        let (dl, dr) = net.predict_pair_with(stages, &pair.left, &pair.right, (h, w), Device::Cpu);
        disp_to_pixels(&Tensor::stack(&[dl, dr], 0).unsqueeze(1), w)
    };
    let (alone, filled) = (both(&cfg.network_only()), both(&cfg.with_stages(Stages::Fills)));
    let plan = cfg.plan.as_ref().expect("hnet-plan has a plan");
    let d_max = band_pixels(cfg.disparity_band, w).expect("a band");
    // Left-view columns whose match cannot reach the strips either view's border fill may change.
    let inner = |t: &Tensor| t.get(0).narrow(2, d_max, w - 2 * d_max);
    let agree = inner(&consistent(&alone, plan.lr_check));
    let agreed = agree.to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
    assert!((0.2..0.98).contains(&agreed), "the views agree on {agreed} of the inner pixels");
    let kept = inner(&alone).masked_select(&agree);
    // Post-processing works in pixels and converts back: equal up to rounding.
    let drift = (&kept - inner(&filled).masked_select(&agree)).abs().max().double_value(&[]);
    assert!(drift < 1e-4, "a pixel both views agree on moved by {drift} px");
    let moved = (inner(&alone) - inner(&filled)).abs().gt(0.5).logical_and(&agree.logical_not());
    let moved = moved.to_kind(Kind::Float).sum(Kind::Float).double_value(&[]);
    assert!(moved > 0.0, "the fills moved none of the rejected pixels");
    assert!(!both(&cfg).equal(&filled), "the full inference matches image windows as well");
}
