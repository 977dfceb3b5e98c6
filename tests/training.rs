//! End-to-end training behaviour on the synthetic world at a tiny size: learning on a fixed batch,
//! exact save/load, exact resume, and a clear stop on a non-finite loss.
use anyhow::Result;
use hnet::checkpoint::CheckpointMeta;
use hnet::config::{RunConfig, Variant};
use hnet::data::synthetic::{render_pair, SyntheticConfig};
use hnet::data::{StereoDataset, StereoPair};
use hnet::inference::load_model;
use hnet::loss::candidates::candidate_choice;
use hnet::loss::census::census_loss;
use hnet::loss::consistency::lr_consistency;
use hnet::loss::proxy::{Proxy, ProxyTeacher};
use hnet::loss::repeated::repeated_in_pairs;
use hnet::loss::{stereo_loss_by, PhotometricPath};
use hnet::model::config::{FillPick, FillTeacher};
use hnet::model::depth::disp_to_pixels;
use hnet::model::plan::row_attention::signed_offsets;
use hnet::model::precision::{self, Precision};
use hnet::model::HNet;
use hnet::train::adam::Adam;
use hnet::train::checkpoint::resume_point;
use hnet::train::matcher::Matcher;
use hnet::train::source;
use hnet::train::trainer::{loss_config, train_step};
use hnet::train::{train, Batch, StepLoss, TrainOptions, Trainer};
use tch::{nn, Device, Tensor};

fn tiny(variant: Variant) -> RunConfig {
    let mut cfg = RunConfig::for_variant(variant);
    cfg.model.sinkhorn_iters = 3;
    let t = &mut cfg.train;
    t.height = 64;
    t.width = 96;
    t.batch_size = 2;
    t.epochs = 2;
    t.steps_per_epoch = 2;
    t.synthetic_train = 6;
    t.synthetic_val = 2;
    t.lr = 1e-3;
    cfg
}

/// `cfg`'s network initialised from seed 0: the same start on every call.
fn seeded(cfg: &RunConfig) -> (nn::VarStore, HNet) {
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = HNet::new(&vs.root(), &cfg.model);
    (vs, net)
}

/// The first training step of `cfg`'s network from seed 0 on the pair `l`, `r`.
fn first_step(cfg: &RunConfig, matcher: Option<&Matcher>, l: &Tensor, r: &Tensor) -> StepLoss {
    let (vs, net) = seeded(cfg);
    let mut opt = Adam::new(&vs, 1e-4);
    train_step(&net, matcher, &mut opt, &loss_config(cfg), &Batch::plain(l, r)).unwrap()
}

/// The loss of the first and the third step on a fixed batch.
fn first_and_third_loss(variant: Variant, precision: Precision) -> (f64, f64) {
    let cfg = tiny(variant);
    let (vs, net) = seeded(&cfg);
    let mut opt = Adam::new(&vs, 1e-4);
    let sc = SyntheticConfig { width: 96, height: 64, seed: 3, count: 2 };
    let pairs: Vec<StereoPair> = (0..2).map(|i| render_pair(&sc, i)).collect();
    let l = Tensor::stack(&pairs.iter().map(|p| p.left.shallow_clone()).collect::<Vec<_>>(), 0);
    let r = Tensor::stack(&pairs.iter().map(|p| p.right.shallow_clone()).collect::<Vec<_>>(), 0);
    let (lc, batch) = (loss_config(&cfg), Batch::plain(&l, &r));
    precision::with(precision, || {
        let first = train_step(&net, None, &mut opt, &lc, &batch).unwrap().total;
        train_step(&net, None, &mut opt, &lc, &batch).unwrap();
        (first, train_step(&net, None, &mut opt, &lc, &batch).unwrap().total)
    })
}

#[test]
fn two_steps_reduce_the_loss_on_a_fixed_batch() {
    for variant in [Variant::Hnet, Variant::HnetPlan] {
        let (first, third) = first_and_third_loss(variant, Precision::Fp32);
        assert!(third < first, "{variant}: loss did not fall: {first} -> {third}");
    }
}

#[test]
fn bf16_steps_reduce_the_loss_like_fp32() {
    let (f32_first, f32_third) = first_and_third_loss(Variant::Hnet, Precision::Fp32);
    let (bf_first, bf_third) = first_and_third_loss(Variant::Hnet, Precision::Bf16);
    assert!(bf_third < bf_first, "bf16: loss did not fall: {bf_first} -> {bf_third}");
    assert!((bf_first - f32_first).abs() < 0.02 * f32_first, "first losses differ: bf16 {bf_first} fp32 {f32_first}");
    let (drop_bf, drop_f32) = (bf_first - bf_third, f32_first - f32_third);
    assert!(drop_bf > 0.5 * drop_f32, "bf16 fell by {drop_bf}, fp32 by {drop_f32}");
}

fn weights(path: &std::path::Path) -> Vec<(String, Tensor)> {
    let m = load_model(path, Device::Cpu).unwrap();
    let mut v: Vec<(String, Tensor)> = m.vs.variables().into_iter().collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn resume_continues_exactly_and_checkpoints_reload_identically() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny(Variant::Hnet);
    let (train_set, _) = source::synthetic(&cfg.train);
    let opts = |run: &str, max: i64| TrainOptions {
        run_dir: dir.path().join(run),
        max_steps: Some(max),
        max_minutes: None,
        progress: false,
    };
    let fresh = || Trainer::new(&cfg, Device::Cpu).unwrap();
    let straight = train(&opts("straight", 4), &mut fresh(), train_set.as_ref(), None).unwrap();
    assert_eq!(straight.steps, 4);
    train(&opts("split", 2), &mut fresh(), train_set.as_ref(), None).unwrap();
    let (ckpt, meta) = resume_point(&dir.path().join("split")).unwrap();
    assert_eq!(meta.step, 2);
    let mut again = Trainer::resume(&cfg, &ckpt, &meta, Device::Cpu).unwrap();
    let resumed = train(&opts("split", 4), &mut again, train_set.as_ref(), None).unwrap();
    assert_eq!(resumed.steps, 4);
    let (a, b) = (weights(&dir.path().join("straight")), weights(&dir.path().join("split")));
    assert_eq!(a.len(), b.len());
    for ((na, ta), (nb, tb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        let diff = (ta - tb).abs().max().double_value(&[]);
        assert!(diff <= 1e-6, "{na} differs by {diff} after resume");
    }
    let m1 = load_model(&dir.path().join("straight"), Device::Cpu).unwrap();
    assert_eq!(m1.meta.step, 4);
    assert_eq!((m1.meta.height, m1.meta.width), (64, 96));
    let log = std::fs::read_to_string(dir.path().join("split/metrics.jsonl")).unwrap();
    assert_eq!(log.lines().filter(|l| l.contains("\"loss\"")).count(), 4);
}

#[test]
fn a_trained_network_in_memory_and_its_reloaded_checkpoint_predict_the_same() {
    // Two training steps move the weights and BatchNorm's running statistics away from their
    // initial values; the checkpoint must carry both.
    tch::manual_seed(5);
    let cfg = tiny(Variant::HnetPlan);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = HNet::new(&vs.root(), &cfg.model);
    let mut opt = Adam::new(&vs, 1e-3);
    let (train_set, _) = source::synthetic(&cfg.train);
    let p = train_set.get(0).unwrap();
    let (l, r) = (p.left.unsqueeze(0), p.right.unsqueeze(0));
    for _ in 0..2 {
        train_step(&net, None, &mut opt, &loss_config(&cfg), &Batch::plain(&l, &r)).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let saved = hnet::train::checkpoint::save(dir.path(), &vs, Some(&opt), &CheckpointMeta::new(&cfg, 0, 2)).unwrap();
    let loaded = load_model(&saved, Device::Cpu).unwrap();
    let (before, _) = net.predict_disp(&l, &r);
    let (after, _) = loaded.net.predict_disp(&l, &r);
    assert!(
        before.equal(&after),
        "reloaded prediction differs by {}",
        (&before - &after).abs().max().double_value(&[])
    );
    // And the check can fail: a fresh network predicts something else.
    let other = nn::VarStore::new(Device::Cpu);
    let fresh = HNet::new(&other.root(), &cfg.model);
    assert!(!fresh.predict_disp(&l, &r).0.equal(&before));
}

#[test]
fn the_loop_decays_the_rate_validates_each_epoch_and_keeps_the_newest_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(Variant::Backbone);
    cfg.train.epochs = 3;
    cfg.train.lr_decay_epoch = 2;
    cfg.train.lr_decay = 0.1;
    cfg.train.checkpoint_every = 1;
    let (train_set, val_set) = source::synthetic(&cfg.train);
    let opts = TrainOptions { run_dir: dir.path().to_path_buf(), max_steps: None, max_minutes: None, progress: false };
    let summary =
        train(&opts, &mut Trainer::new(&cfg, Device::Cpu).unwrap(), train_set.as_ref(), val_set.as_deref()).unwrap();
    assert_eq!((summary.steps, summary.epochs), (6, 3));
    let log: Vec<serde_json::Value> = std::fs::read_to_string(dir.path().join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let lrs: Vec<f64> = log.iter().filter_map(|v| v["lr"].as_f64()).collect();
    assert_eq!(lrs.len(), 6);
    assert!(lrs[..4].iter().all(|&lr| lr == 1e-3) && lrs[4..].iter().all(|&lr| (lr - 1e-4).abs() < 1e-12), "{lrs:?}");
    let val_steps: Vec<i64> =
        log.iter().filter(|v| v["val"].is_object()).map(|v| v["step"].as_i64().unwrap()).collect();
    assert_eq!(val_steps, [0, 2, 4, 6], "the untrained network, then one validation per epoch end");
    // A checkpoint every step, of which the two newest stay; `latest` names the last.
    let mut kept: Vec<String> = std::fs::read_dir(dir.path().join("checkpoints"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    kept.sort();
    assert_eq!(kept, ["latest", "step-00000005", "step-00000006"]);
    assert_eq!(std::fs::read_to_string(dir.path().join("checkpoints/latest")).unwrap().trim(), "step-00000006");
}

/// A dataset whose images are NaN.
struct Poisoned;
impl StereoDataset for Poisoned {
    fn len(&self) -> usize {
        4
    }
    fn get(&self, _: usize) -> Result<StereoPair> {
        let nan = Tensor::full([3, 64, 96], f64::NAN, (tch::Kind::Float, Device::Cpu));
        Ok(StereoPair {
            left: nan.copy(),
            right: nan,
            depth_left: None,
            depth_right: None,
            fx: 50.0,
            baseline: 0.54,
            name: "nan".into(),
        })
    }
    fn describe(&self) -> String {
        "poisoned".into()
    }
}

#[test]
fn non_finite_loss_stops_with_a_clear_message_and_keeps_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let opts =
        TrainOptions { run_dir: dir.path().to_path_buf(), max_steps: Some(2), max_minutes: None, progress: false };
    let mut trainer = Trainer::new(&tiny(Variant::Backbone), Device::Cpu).unwrap();
    let err = format!("{:#}", train(&opts, &mut trainer, &Poisoned, None).err().expect("training on NaN must fail"));
    assert!(err.contains("non-finite loss") && err.contains("step 0"), "{err}");
    assert!(err.contains("step-00000000"), "names the last good checkpoint: {err}");
    let m = load_model(dir.path(), Device::Cpu).unwrap();
    assert_eq!(m.meta.step, 0);
}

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

#[test]
fn the_learned_fill_learns_from_its_teacher_alone_and_leaves_the_network_s_training_as_it_was() {
    // `model.learned_fill` on a fresh hnet-plan: it is built last, so every other weight starts as
    // without it; its input is detached, so one step moves every other weight exactly as without
    // it, while its own weights learn; a fresh stage barely moves the network's own output (the
    // post-processing's argmaxes would turn that into whole pixels).
    let plain = tiny(Variant::HnetPlan);
    let mut with_fill = plain.clone();
    with_fill.model = with_fill.model.with_plan(|p| p.learned_fill = 8);
    with_fill.validate().unwrap();
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let stepped = |cfg: &RunConfig| {
        let (vs, net) = seeded(cfg);
        let before = weights_of(&vs);
        let alone = cfg.model.network_only();
        let inferred = tch::no_grad(|| net.infer_with(&alone, &l, &r, 96).disps.swap_remove(0));
        let step = train_step(&net, None, &mut Adam::new(&vs, 1e-4), &loss_config(cfg), &Batch::plain(&l, &r));
        (before, weights_of(&vs), inferred, step.unwrap())
    };
    let (_, plain_after, plain_inferred, plain_step) = stepped(&plain);
    let (fill_before, fill_after, fill_inferred, fill_step) = stepped(&with_fill);
    assert_eq!(plain_step.learned_fill, None);
    let error = fill_step.learned_fill.expect("the stage's distance to its label is logged");
    assert!(error > 0.0, "a fresh network's fills move some pixels, so the stage is off its label");
    for (name, w) in &plain_after {
        assert!(w.equal(&fill_after[name]), "{name} trained differently beside the learned fill");
    }
    let stage: Vec<&String> = fill_after.keys().filter(|n| n.starts_with("learned_fill.")).collect();
    assert_eq!(stage.len(), fill_after.len() - plain_after.len(), "the stage's weights are its own");
    assert!(stage.iter().any(|n| !fill_after[*n].equal(&fill_before[*n])), "the stage did not learn");
    let moved = disp_to_pixels(&(fill_inferred - plain_inferred).abs(), 96).max().double_value(&[]);
    assert!(moved < 0.01, "a fresh stage moved the inference by {moved} px");
    // Taught by the full post-processing, the same fresh stage is farther from its label:
    // propagation and the image-window refinement move pixels the fills leave alone.
    let mut taught_by_all = with_fill.clone();
    taught_by_all.model = taught_by_all.model.with_plan(|p| p.learned_fill_teacher = FillTeacher::Full);
    let full_error = stepped(&taught_by_all).3.learned_fill.expect("logged");
    assert!(full_error > error, "the full post-processing's label is {full_error} px away, the fills' {error} px");
}

#[test]
fn model_learned_fill_pick_decides_how_the_inference_reads_the_stage_s_choice() {
    // A fresh stage with its gate opened everywhere (bias 1: a logit of 10 − 8 = 2) and a fresh
    // query, so every candidate's score is its offset's bias: one favoured offset, 8 px to the
    // right. The top pick copies the disparity 8 px to the right; the mean blends all of them.
    let mut cfg = tiny(Variant::HnetPlan);
    cfg.model = cfg.model.with_plan(|p| p.learned_fill = 8);
    let (vs, net) = seeded(&cfg);
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let infer = |pick: FillPick| {
        let stages = cfg.model.network_only().with_plan(|p| p.learned_fill_pick = pick);
        let disp = tch::no_grad(|| net.infer_with(&stages, &l, &r, 96).disps.swap_remove(0));
        disp_to_pixels(&disp.get(0), 96)
    };
    let closed = infer(FillPick::Top);
    let mut variables = vs.variables();
    tch::no_grad(|| {
        let _ = variables.get_mut("learned_fill.gate.bias").expect("the gate's bias").fill_(1.0);
        let favoured = signed_offsets(false).iter().position(|&o| o == 8).expect("an offset of 8 px") as i64;
        let _ = variables["learned_fill.choice.offset_bias"].get(favoured).fill_(0.1);
    });
    let (top, mean) = (infer(FillPick::Top), infer(FillPick::Mean));
    let w = closed.size()[2];
    let shifted = closed.narrow(2, 8, w - 8);
    let gap = (top.narrow(2, 0, w - 8) - &shifted).abs().max().double_value(&[]);
    assert!(gap < 1e-4, "the top pick is {gap} px off the disparity 8 px to the right");
    let blend = (mean.narrow(2, 0, w - 8) - &shifted).abs().max().double_value(&[]);
    assert!(blend > 0.1, "the mean is the favoured candidate too ({blend} px off it)");
}

#[test]
fn model_learned_fill_stay_lets_the_choice_keep_a_pixel_its_gate_opens_on() {
    // The gate opened everywhere as above; the stay candidate (offset 0) favoured: the output is
    // the stage's input, as with the gate shut. Without the key there is no such candidate.
    let mut cfg = tiny(Variant::HnetPlan);
    cfg.model = cfg.model.with_plan(|p| (p.learned_fill, p.learned_fill_stay) = (8, true));
    let (vs, net) = seeded(&cfg);
    assert!(!signed_offsets(false).contains(&0), "offset 0 is a candidate without the key");
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let stages = cfg.model.network_only().with_plan(|p| p.learned_fill_pick = FillPick::Top);
    let infer = || tch::no_grad(|| net.infer_with(&stages, &l, &r, 96).disps.swap_remove(0));
    let closed = infer();
    let mut variables = vs.variables();
    let offsets = signed_offsets(true);
    let favour = |variables: &mut std::collections::HashMap<String, Tensor>, offset: i64| {
        let slot = offsets.iter().position(|&o| o == offset).expect("the offset") as i64;
        tch::no_grad(|| {
            let bias = variables.get_mut("learned_fill.choice.offset_bias").expect("the offsets' biases");
            let _ = bias.zero_();
            let _ = bias.get(slot).fill_(0.1);
        });
    };
    tch::no_grad(|| {
        let _ = variables.get_mut("learned_fill.gate.bias").expect("the gate's bias").fill_(1.0);
    });
    favour(&mut variables, 8);
    assert!(!infer().equal(&closed), "the open gate with the choice 8 px to the right changed nothing");
    favour(&mut variables, 0);
    assert!(infer().equal(&closed), "the open gate with the stay candidate favoured moved the disparity");
}

/// Every variable of `vs` by name, copied.
fn weights_of(vs: &nn::VarStore) -> std::collections::HashMap<String, Tensor> {
    vs.variables().into_iter().map(|(name, t)| (name, t.copy())).collect()
}
