//! The loss terms beyond Eq. 9 (the proxy, the left-right term, census, the candidates' choice)
//! and the frozen matcher that teaches the proxy.
use super::*;

#[test]
fn the_proxy_term_follows_proxy_full_only_and_proxy_unseen_sides() {
    // The first step's proxy term, against the teacher's distance to the full-resolution output
    // alone and to every output, computed here from the same start; and with
    // `proxy_unseen_sides`, the side strips added to what the teacher teaches.
    let config = |full_only: bool, unseen_sides: bool| {
        let mut cfg = tiny(Variant::HnetPlan);
        cfg.train.proxy_weight = 0.5;
        cfg.train.proxy_full_only = full_only;
        cfg.train.proxy_unseen_sides = unseen_sides;
        cfg.validate().unwrap();
        cfg
    };
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let stepped =
        |full_only: bool, unseen_sides: bool| first_step(&config(full_only, unseen_sides), None, &l, &r).proxy.unwrap();
    let cfg = config(false, false);
    let (_vs, net) = seeded(&cfg);
    let (out, teacher) = net.forward_with_teacher(&l, &r, 96, false);
    let checked = Proxy::new(&teacher, 96, cfg.train.proxy_check_px);
    let outputs = out.loss_disps(cfg.train.scales);
    let by_hand = |o: &[(Tensor, Tensor)]| checked.loss(o).double_value(&[]);
    let (full, all) = (by_hand(&outputs[..1]), by_hand(&outputs));
    assert!((full - all).abs() > 1e-3, "the outputs are equally far from the teacher: {full} px");
    for (full_only, expected) in [(true, full), (false, all)] {
        let got = stepped(full_only, false).0;
        assert!((got - expected).abs() < 1e-4, "proxy_full_only {full_only}: {got} px, by hand {expected} px");
    }
    let with_sides = Proxy::new(&teacher, 96, cfg.train.proxy_check_px).teaching_unseen_sides();
    let (term, coverage) = stepped(false, true);
    assert!(coverage > checked.coverage(), "{coverage} vs {}", checked.coverage());
    assert!((coverage - with_sides.coverage()).abs() < 1e-6, "{coverage} vs {}", with_sides.coverage());
    assert!((term - with_sides.loss(&outputs).double_value(&[])).abs() < 1e-4, "{term}");
}

#[test]
fn proxy_decides_repeated_takes_taught_stripes_out_of_the_photometric_term() {
    // A pair of vertical stripes (period 8 px) over a faint texture, 4 px apart: the stripes repeat
    // within the band, so where the teacher is sure of them the first step's photometric term
    // leaves them out, exactly as the loss computed here by hand with that mask.
    let mut cfg = tiny(Variant::HnetPlan);
    cfg.train.proxy_weight = 0.5;
    cfg.train.proxy_decides_repeated = true;
    cfg.validate().unwrap();
    tch::manual_seed(5);
    let x = Tensor::arange(100, (tch::Kind::Float, Device::Cpu));
    let stripes = (x * (2.0 * std::f64::consts::PI / 8.0)).sin().view([1, 1, 1, 100]) * 0.3 + 0.5;
    let wide = stripes + Tensor::rand([1, 3, 64, 100], (tch::Kind::Float, Device::Cpu)) * 0.1;
    let (l, r) = (wide.narrow(3, 4, 96).contiguous(), wide.narrow(3, 0, 96).contiguous());
    let step = first_step(&cfg, None, &l, &r);
    let (_vs, net) = seeded(&cfg);
    let (out, teacher) = net.forward_with_teacher(&l, &r, 96, false);
    let taught = Proxy::new(&teacher, 96, cfg.train.proxy_check_px).mask.gt(0.0);
    let mask = repeated_in_pairs(&l, &r, cfg.model.disparity_band).logical_and(&taught);
    let share = mask.to_kind(tch::Kind::Float).mean(tch::Kind::Float).double_value(&[]);
    assert!(share > 0.2, "the teacher should be sure of some stripes: {share}");
    let outputs = out.loss_disps(cfg.train.scales);
    let photometric = |m: Option<&Tensor>| {
        stereo_loss_by(PhotometricPath::for_images(&l, &r), &loss_config(&cfg), &outputs, &l, &r, m).photometric
    };
    let (by_hand, everywhere) = (photometric(Some(&mask)), photometric(None));
    assert!((step.photometric - by_hand).abs() < 1e-5, "{} vs by hand {by_hand}", step.photometric);
    assert!(by_hand < 0.9 * everywhere, "{by_hand} vs {everywhere} with every pixel");
    // A batch that carries where its images repeat (as the loader does with a matcher) is read,
    // not searched again: marked nowhere, no pixel leaves the photometric term.
    let (vs, net) = seeded(&cfg);
    let batch = Batch { repeated: Some(mask.zeros_like()), ..Batch::plain(&l, &r) };
    let carried = train_step(&net, None, &mut Adam::new(&vs, 1e-4), &loss_config(&cfg), &batch).unwrap();
    assert!((carried.photometric - everywhere).abs() < 1e-5, "{} vs {everywhere}", carried.photometric);
}

/// A loss term beyond Eq. 9 that `set` switches on at a weight: the first step logs it (`logged`)
/// as `by_hand` computes it on the fresh network's outputs, and adds it to the total at its weight.
fn check_added_term(
    set: fn(&mut RunConfig, f64),
    logged: fn(&StepLoss) -> Option<f64>,
    by_hand: impl Fn(&hnet::model::HNetOutput, &Tensor, &Tensor) -> f64,
    floor: f64,
) {
    let config = |weight: f64| {
        let mut cfg = tiny(Variant::Backbone);
        set(&mut cfg, weight);
        cfg.validate().unwrap();
        cfg
    };
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let stepped = |weight: f64| first_step(&config(weight), None, &l, &r);
    let (_vs, net) = seeded(&config(0.0));
    let expected = by_hand(&net.forward_crop(&l, &r, hnet::model::Mode::Train, 96), &l, &r);
    assert!(expected > floor, "a fresh network's term should be above {floor}: {expected}");
    let (off, on) = (stepped(0.0), stepped(2.0));
    assert_eq!(logged(&off), None);
    let term = logged(&on).expect("the term is logged when it is on");
    assert!((term - expected).abs() < 1e-4, "{term}, by hand {expected}");
    assert!((on.total - off.total - 2.0 * term).abs() < 1e-4, "{} vs {} + 2 × {term}", on.total, off.total);
}

#[test]
fn train_lr_consistency_adds_the_left_right_term_of_the_network_s_outputs() {
    // A fresh network's views disagree somewhat (in pixels).
    let scales = tiny(Variant::Backbone).train.scales;
    check_added_term(
        |cfg, w| cfg.train.lr_consistency = w,
        |step| step.lr_consistency,
        |out, _, _| lr_consistency(&out.loss_disps(scales), 64, 96, 96).double_value(&[]),
        1e-3,
    );
}

#[test]
fn train_census_adds_the_census_term_of_the_full_resolution_output() {
    // A fresh network's reconstructions differ from the views.
    check_added_term(
        |cfg, w| cfg.train.census_weight = w,
        |step| step.census,
        |out, l, r| census_loss(&out.trained_full_res(), l, r, 96).double_value(&[]),
        0.05,
    );
}

#[test]
fn census_trains_the_decoder_under_learned_features() {
    // The learned features' matches pass no gradient, so the term is on the decoder's own output.
    let mut cfg = tiny(Variant::HnetPlan);
    cfg.model = cfg.model.with_plan(|p| (p.fine_features, p.fine_propagation_rounds) = (8, 1));
    let (vs, net) = seeded(&cfg);
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let out = net.forward_crop(&l, &r, hnet::model::Mode::Train, 96);
    assert!(!out.disps[0].requires_grad(), "the learned features' matches are detached");
    census_loss(&out.trained_full_res(), &l, &r, 96).backward();
    let reached: f64 = vs
        .variables()
        .iter()
        .filter(|(name, _)| name.starts_with("decoder"))
        .map(|(_, t)| if t.grad().defined() { t.grad().abs().sum(tch::Kind::Float).double_value(&[]) } else { 0.0 })
        .sum();
    assert!(reached > 0.0, "no gradient reached the decoder");
}

#[test]
fn train_candidate_choice_teaches_the_fine_features_their_candidates_regret() {
    // `train.candidate_choice` with learned full-resolution features and no proxy: the first
    // step's term against `candidate_choice` computed here from the same start, added to the
    // total at its weight, and the only thing that moves the feature CNN.
    let mut cfg = tiny(Variant::HnetPlan);
    cfg.model = cfg.model.with_plan(|p| (p.fine_features, p.fine_propagation_rounds) = (8, 1));
    cfg.train.candidate_choice = 2.0;
    cfg.validate().unwrap();
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let (_vs, net) = seeded(&cfg);
    let out = net.forward_crop(&l, &r, hnet::model::Mode::Train, 96);
    let plan = cfg.model.plan.as_ref().unwrap();
    let px = disp_to_pixels(out.decoder_full.as_ref().unwrap(), 96);
    let images = Tensor::cat(&[&l, &r], 0);
    let feats = out.fine_features.as_ref().unwrap();
    let by_hand =
        candidate_choice(feats, &images, &px, &plan.propagation_jumps, plan.refine_radius, cfg.train.ssim_weight)
            .double_value(&[]);
    assert!(by_hand > 1e-4, "random features should choose worse than the best candidate: {by_hand}");
    let on = first_step(&cfg, None, &l, &r);
    let term = on.candidate_choice.expect("the term is logged when it is on");
    assert!((term - by_hand).abs() < 1e-5, "{term}, by hand {by_hand}");
    // Without the term nothing teaches the features (the config refuses it), so compare the
    // feature CNN's weights before and after one step with it.
    let (vs, net) = seeded(&cfg);
    let fine = |vs: &nn::VarStore| -> Vec<Tensor> {
        vs.variables().into_iter().filter(|(k, _)| k.starts_with("fine.")).map(|(_, v)| v.copy()).collect()
    };
    let before = fine(&vs);
    let mut opt = Adam::new(&vs, 1e-3);
    train_step(&net, None, &mut opt, &loss_config(&cfg), &Batch::plain(&l, &r)).unwrap();
    let moved = before.iter().zip(fine(&vs)).filter(|(a, b)| !a.equal(b)).count();
    assert_eq!(moved, before.len(), "every fine-feature variable should move");
}

#[test]
fn the_paper_s_hnet_learns_from_the_matcher_s_confident_matches() {
    // `train.proxy_teacher = "matcher"`: the paper's `hnet`, which has no post-processing stages of
    // its own, is pulled towards a frozen, untrained `hnet-plan`'s checked disparities. The first
    // step's proxy term is computed here by hand from the same start.
    let mut cfg = tiny(Variant::Hnet);
    cfg.train.proxy_weight = 0.5;
    cfg.train.proxy_teacher = ProxyTeacher::Matcher;
    cfg.validate().unwrap();
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let (vs, net) = seeded(&cfg);
    let out = net.forward_crop(&l, &r, hnet::model::Mode::Train, 96);
    let taught = Matcher::new(cfg.train.seed, Device::Cpu).teach(&l, &r, 96, false);
    // A resumed run rebuilds its matcher from the seed: the same teacher.
    let again = Matcher::new(cfg.train.seed, Device::Cpu).teach(&l, &r, 96, false);
    assert_eq!(taught.size(), [2, 1, 64, 96]);
    assert!(taught.equal(&again), "the matcher is not the same when rebuilt from the seed");
    let checked = Proxy::new(&taught, 96, cfg.train.proxy_check_px);
    let by_hand = checked.loss(&out.loss_disps(cfg.train.scales)).double_value(&[]);
    assert!(checked.coverage() > 0.2, "the matcher is sure of only {} of the pixels", checked.coverage());

    let matcher = Matcher::for_run(&cfg, Device::Cpu).expect("the config asks for the matcher");
    let (term, coverage) = first_step(&cfg, Some(&matcher), &l, &r).proxy.unwrap();
    assert!((coverage - checked.coverage()).abs() < 1e-6, "{coverage} vs {}", checked.coverage());
    assert!((term - by_hand).abs() < 1e-4, "{term} px, by hand {by_hand} px");
    assert!(term > 0.5, "a fresh hnet should be far from the matcher: {term} px");
    // Without its matcher the step refuses instead of teaching nothing.
    let mut opt = Adam::new(&vs, 1e-4);
    let err = train_step(&net, None, &mut opt, &loss_config(&cfg), &Batch::plain(&l, &r)).unwrap_err();
    assert!(format!("{err:#}").contains("proxy_teacher"), "{err:#}");
}

#[test]
fn a_pair_s_taught_disparities_follow_its_flip_and_shift() {
    // The loader teaches each pair once, before augmentation, and carries the answer through the
    // flip and the shift (`Applied::disparities`). The matcher run on the augmented pair itself
    // must agree with that on the pixels both are sure of: in each view the median gap is a
    // fraction of a pixel (a wrong sign or a missed view would put it at 6 px or more). On the
    // shifted pair the matcher reads about a quarter of those pixels more than 1 px short.
    use hnet::data::augmentation::{shift_left, Applied};
    use hnet::model::depth::{disp_to_pixels, pixels_to_disp};
    let (w, h) = (320, 96);
    let pair = render_pair(&SyntheticConfig { width: w, height: h, seed: 5, count: 1 }, 0);
    let matcher = Matcher::new(0, Device::Cpu);
    let taught = matcher.teach_pair(0, &pair.left, &pair.right, w, false);
    assert_eq!(taught.size(), [2, 1, h, w]);
    for applied in [Applied { flipped: true, shift: 0 }, Applied { flipped: false, shift: 6 }] {
        let (l, r) = match applied.flipped {
            true => (pair.right.flip([2]), pair.left.flip([2])),
            false => (pair.left.shallow_clone(), pair.right.shallow_clone()),
        };
        let direct = matcher.teach(&l.unsqueeze(0), &shift_left(&r, applied.shift).unsqueeze(0), w, false);
        let carried = applied.disparities(&taught, pixels_to_disp(1.0, w));
        let sure = (Proxy::new(&direct, w, 1.0).mask * Proxy::new(&carried, w, 1.0).mask).gt(0.5);
        let gap = disp_to_pixels(&direct, w) - disp_to_pixels(&carried, w);
        for view in 0..2 {
            let gap = gap.get(view).masked_select(&sure.get(view));
            let share = gap.numel() as f64 / (h * w) as f64;
            assert!(share > 0.4, "{applied:?}, view {view}: both are sure of only {share} of the pixels");
            let median = gap.median().double_value(&[]);
            assert!(median.abs() < 0.5, "{applied:?}, view {view}: median gap {median} px");
            let close = gap.abs().le(1.0).to_kind(tch::Kind::Float).mean(tch::Kind::Float).double_value(&[]);
            assert!(close > 0.7, "{applied:?}, view {view}: only {close} of the sure pixels agree within 1 px");
        }
    }
}

#[test]
fn a_pair_s_repeated_pattern_follows_its_flip_and_shift() {
    // Where a pair's images repeat is found once, before augmentation, and carried through the
    // flip and the shift as the taught disparities are. On the augmented pair itself the test
    // finds the same pixels: all of them after a flip (a mirrored row repeats as the row does);
    // after a shift, all of the left view and of the right view away from its sides: the columns
    // within the band of its right side, where the shifted view repeats its last column, and the
    // half window at its left side, which the test leaves out and the shift brought in.
    use hnet::data::augmentation::{shift_left, Applied};
    let (h, w) = (64, 96);
    tch::manual_seed(5);
    let x = Tensor::arange(w + 4, (tch::Kind::Float, Device::Cpu));
    let stripes = (x * (2.0 * std::f64::consts::PI / 8.0)).sin().view([1, 1, w + 4]) * 0.3 + 0.5;
    let wide = stripes + Tensor::rand([3, h, w + 4], (tch::Kind::Float, Device::Cpu)) * 0.1;
    let (l, r) = (wide.narrow(2, 4, w).contiguous(), wide.narrow(2, 0, w).contiguous());
    let matcher = Matcher::new(0, Device::Cpu);
    let band_share = matcher.disparity_band();
    let kept = matcher.repeated_pair(0, &l, &r, band_share);
    assert_eq!(kept.size(), [2, 1, h, w]);
    let share = |m: &Tensor| m.to_kind(tch::Kind::Float).mean(tch::Kind::Float).double_value(&[]);
    assert!(share(&kept) > 0.3, "the stripes should repeat: {}", share(&kept));
    let band = hnet::model::plan::band::band_pixels(band_share, w).unwrap();
    for applied in [Applied { flipped: true, shift: 0 }, Applied { flipped: false, shift: 6 }] {
        let (al, ar) = match applied.flipped {
            true => (r.flip([2]), l.flip([2])),
            false => (l.shallow_clone(), r.shallow_clone()),
        };
        let ar = shift_left(&ar, applied.shift);
        let direct = repeated_in_pairs(&al.unsqueeze(0), &ar.unsqueeze(0), band_share);
        let carried = applied.disparities(&kept.to_kind(tch::Kind::Float), 0.0).gt(0.5);
        let (first, last) = match applied.shift {
            0 => (0, w),
            k => (hnet::loss::repeated::WINDOW / 2, w - band - k),
        };
        let differ = |view: i64| {
            let cols = |m: &Tensor| m.get(view).narrow(2, first, last - first);
            share(&cols(&direct).ne_tensor(&cols(&carried)))
        };
        assert_eq!(differ(0), 0.0, "{applied:?}: the left view's repeated pixels moved");
        assert_eq!(differ(1), 0.0, "{applied:?}: the right view's repeated pixels moved");
    }
    // Asked again, the pair's answer is the kept one; within another band it is found afresh.
    assert!(matcher.repeated_pair(0, &l.zeros_like(), &r.zeros_like(), band_share).equal(&kept));
    assert!(!matcher.repeated_pair(0, &l.zeros_like(), &r.zeros_like(), 0.3).equal(&kept));
}

#[test]
fn the_matcher_teaches_each_training_pair_once() {
    // Three pairs drawn 18 times, flipped and shifted: the matcher runs once per pair.
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(Variant::Hnet);
    cfg.train.proxy_weight = 0.5;
    cfg.train.proxy_teacher = ProxyTeacher::Matcher;
    cfg.train.right_shift_px = 4;
    (cfg.train.synthetic_train, cfg.train.epochs, cfg.train.steps_per_epoch) = (3, 3, 3);
    cfg.validate().unwrap();
    let (train_set, _) = source::synthetic(&cfg.train);
    let opts = TrainOptions { run_dir: dir.path().to_path_buf(), max_steps: None, max_minutes: None, progress: false };
    let mut trainer = Trainer::new(&cfg, Device::Cpu).unwrap();
    assert_eq!(train(&opts, &mut trainer, train_set.as_ref(), None).unwrap().steps, 9);
    assert_eq!(trainer.matcher.as_ref().unwrap().pairs_taught(), 3);
}
