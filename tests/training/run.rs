//! The training loop: steps that learn, checkpoints that reload and resume exactly, the rate's
//! decay, validation, and a clear stop on a non-finite loss.
use super::*;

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
