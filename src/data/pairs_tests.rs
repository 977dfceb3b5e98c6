//! Tests of the folder-of-pairs dataset (kept beside pairs.rs to keep that file on one idea).
use super::*;

fn rgb(path: &Path, w: u32, h: u32, shade: u8) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([shade, (x * 10) as u8, (y * 10) as u8]));
    img.save(path).unwrap();
}

fn grey(path: &Path, w: u32, h: u32, shade: u8) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::GrayImage::from_pixel(w, h, image::Luma([shade])).save(path).unwrap();
}

fn open(dir: &Path) -> Result<PairsDataset> {
    PairsDataset::open(dir, &PairsOptions::default())
}

fn err_text(r: Result<PairsDataset>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

#[test]
fn matching_names_load_in_order_with_default_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    rgb(&d.join("left/b.png"), 8, 6, 200);
    rgb(&d.join("right/b.png"), 8, 6, 100);
    rgb(&d.join("left/a.jpg"), 10, 4, 50);
    rgb(&d.join("right/a.jpg"), 10, 4, 60);
    std::fs::write(d.join("left/notes.txt"), "not an image").unwrap();
    let ds = open(d).unwrap();
    assert_eq!(ds.len(), 2);
    assert_eq!(ds.skipped(), 0);
    let a = ds.get(0).unwrap();
    assert_eq!(a.name, "a");
    assert_eq!(a.left.size(), vec![3, 4, 10]);
    assert!((a.fx - 0.58 * 10.0).abs() < 1e-12);
    assert_eq!(a.baseline, 0.54);
    assert!(a.depth_left.is_none());
    let b = ds.get(1).unwrap();
    assert_eq!(b.name, "b");
    assert_eq!(b.right.size(), vec![3, 6, 8]);
    // channel 0 of the right image holds the shade written
    assert!((b.right.double_value(&[0, 2, 3]) - 100.0 / 255.0).abs() < 1e-6);
    assert!(ds.describe().contains("2 pairs"));
    assert!(ds.get(2).is_err());
}

#[test]
fn greyscale_is_replicated_and_calib_and_depth_are_read() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    grey(&d.join("left/f.png"), 5, 3, 51);
    grey(&d.join("right/f.png"), 5, 3, 102);
    std::fs::write(d.join("calib.json"), r#"{"fx": 700.0, "baseline": 0.12, "doffs": 2.5, "width": 5, "height": 3}"#)
        .unwrap();
    let depth = Tensor::full([3, 5], 2.0, (tch::Kind::Float, tch::Device::Cpu));
    image_io::save_png16(&d.join("depth_left/f.png"), &depth, 256.0).unwrap();
    let ds = open(d).unwrap();
    let p = ds.get(0).unwrap();
    assert_eq!(p.left.size(), vec![3, 3, 5]);
    for c in 0..3 {
        assert!((p.left.double_value(&[c, 1, 1]) - 0.2).abs() < 1e-6);
        assert!((p.right.double_value(&[c, 1, 1]) - 0.4).abs() < 1e-6);
    }
    assert_eq!((p.fx, p.baseline), (700.0, 0.12));
    assert_eq!(ds.calib().doffs, 2.5);
    assert_eq!(p.depth_left.unwrap().double_value(&[2, 4]), 2.0);
}

#[test]
fn partnerless_names_are_all_listed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    rgb(&d.join("left/ok.png"), 4, 4, 0);
    rgb(&d.join("right/ok.png"), 4, 4, 0);
    rgb(&d.join("left/only_left.png"), 4, 4, 0);
    rgb(&d.join("right/only_right.png"), 4, 4, 0);
    let err = err_text(open(d));
    assert!(err.contains("2 bad pair"), "{err}");
    assert!(err.contains("left/only_left.png has no partner"), "{err}");
    assert!(err.contains("right/only_right.png has no partner"), "{err}");
    assert!(!err.contains("ok.png"), "{err}");
    let ds = PairsDataset::open(d, &PairsOptions { skip_bad: true, ..Default::default() }).unwrap();
    assert_eq!((ds.len(), ds.skipped()), (1, 2));
    assert!(ds.describe().contains("2 bad skipped"));
}

#[test]
fn mismatched_sizes_and_corrupt_files_error_or_are_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    rgb(&d.join("left/good.png"), 4, 4, 0);
    rgb(&d.join("right/good.png"), 4, 4, 0);
    rgb(&d.join("left/wide.png"), 6, 4, 0);
    rgb(&d.join("right/wide.png"), 4, 4, 0);
    std::fs::write(d.join("left/broken.png"), b"not a png").unwrap();
    rgb(&d.join("right/broken.png"), 4, 4, 0);
    let err = err_text(open(d));
    assert!(err.contains("wide.png is 6x4 but") && err.contains("is 4x4"), "{err}");
    assert!(err.contains("cannot read image") && err.contains("left/broken.png"), "{err}");
    let ds = PairsDataset::open(d, &PairsOptions { skip_bad: true, ..Default::default() }).unwrap();
    assert_eq!((ds.len(), ds.skipped()), (1, 2));
    assert_eq!(ds.files()[0].stem(), "good");
}

#[test]
fn long_problem_lists_are_cut_at_ten_with_a_count() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for i in 0..13 {
        rgb(&d.join(format!("left/{i:02}.png")), 2, 2, 0);
    }
    std::fs::create_dir_all(d.join("right")).unwrap();
    let err = err_text(open(d));
    assert!(err.contains("13 bad pair"), "{err}");
    assert!(err.contains("09.png") && !err.contains("10.png"), "{err}");
    assert!(err.contains("and 3 more"), "{err}");
    // skipping everything leaves no pairs, which is an error of its own
    let err = err_text(PairsDataset::open(d, &PairsOptions { skip_bad: true, ..Default::default() }));
    assert!(err.contains("no stereo pairs"), "{err}");
}

#[test]
fn patterns_find_partners_by_substitution() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    rgb(&d.join("cam/0001_L.png"), 4, 3, 0);
    rgb(&d.join("cam/0001_R.png"), 4, 3, 0);
    rgb(&d.join("cam/0002_L.png"), 4, 3, 0);
    rgb(&d.join("cam/0002_R.png"), 4, 3, 0);
    let opts =
        PairsOptions { skip_bad: false, left_glob: Some("cam/*_L.png".into()), right_glob: Some("cam/*_R.png".into()) };
    let ds = PairsDataset::open(d, &opts).unwrap();
    assert_eq!(ds.len(), 2);
    assert!(ds.files()[1].right.ends_with("cam/0002_R.png"));
    let bad =
        PairsOptions { left_glob: Some("cam/*_*.png".into()), right_glob: Some("cam/*".into()), ..Default::default() };
    assert!(err_text(PairsDataset::open(d, &bad)).contains("exactly one `*`"));
    let half = PairsOptions { left_glob: Some("cam/*_L.png".into()), ..Default::default() };
    assert!(err_text(PairsDataset::open(d, &half)).contains("or neither"));
    assert!(err_text(open(d)).contains("left"));
}

#[test]
fn calib_unknown_key_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    rgb(&d.join("left/a.png"), 4, 4, 0);
    rgb(&d.join("right/a.png"), 4, 4, 0);
    std::fs::write(d.join("calib.json"), r#"{"fx": 500, "base_line": 0.1}"#).unwrap();
    let err = err_text(open(d));
    assert!(err.contains("unknown key \"base_line\"") && err.contains("calib.json"), "{err}");
}

#[test]
fn split_is_deterministic_disjoint_and_complete() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for i in 0..20 {
        rgb(&d.join(format!("left/{i:02}.png")), 2, 2, 0);
        rgb(&d.join(format!("right/{i:02}.png")), 2, 2, 0);
    }
    let ds = open(d).unwrap();
    let names = |s: &PairsDataset| s.files().iter().map(PairFiles::stem).collect::<Vec<_>>();
    let (train, val) = ds.split(0.25, 7).unwrap();
    assert_eq!((train.len(), val.len()), (15, 5));
    let (train2, val2) = ds.split(0.25, 7).unwrap();
    assert_eq!((names(&train), names(&val)), (names(&train2), names(&val2)));
    let mut all = [names(&train), names(&val)].concat();
    all.sort();
    assert_eq!(all, names(&ds));
    let (_, val3) = ds.split(0.25, 8).unwrap();
    assert_ne!(names(&val), names(&val3), "another seed should choose other pairs");
    let mut sorted = names(&val);
    sorted.sort();
    assert_eq!(sorted, names(&val));
    assert_eq!(ds.split(0.0, 1).unwrap().1.len(), 0);
    assert_eq!(ds.split(0.01, 1).unwrap().1.len(), 1);
    assert!(ds.split(1.0, 1).is_err());
}
