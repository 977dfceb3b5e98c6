//! Every reader of outside files is fed random, truncated and bit-flipped versions of a
//! valid file: each must return (an error or a value) without panicking and without hanging, a
//! file cut in half must be refused with an error that names it, and the valid file must read.
use hnet::checkpoint::{load_meta, CheckpointMeta};
use hnet::config::{RunConfig, Variant};
use hnet::data::calib::RigCalib;
use hnet::data::kitti::calib::CameraCalib;
use hnet::data::kitti::velodyne::{read_velodyne, write_velodyne};
use hnet::eval::disparity_gt::{load_gt_disparity, write_pfm};
use hnet::eval::protocol::load_pred_disps;
use hnet::image_io::{load_rgb, save_rgb};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;
use tch::{Device, Kind, Tensor};

/// xorshift64: a fixed sequence, so a failing case can be replayed.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Empty, truncated, bit-flipped, overwritten and random versions of `valid`.
fn mutations(valid: &[u8], rng: &mut Rng) -> Vec<Vec<u8>> {
    let mut out = vec![vec![], valid[..valid.len() / 2].to_vec(), valid[..valid.len().min(8)].to_vec()];
    for _ in 0..10 {
        out.push(valid[..rng.below(valid.len())].to_vec());
    }
    for _ in 0..20 {
        let mut v = valid.to_vec();
        // Headers hold the interesting bytes: flip mostly within the first 64.
        for _ in 0..1 + rng.below(8) {
            let i = if rng.below(4) > 0 { rng.below(v.len().min(64)) } else { rng.below(v.len()) };
            v[i] ^= 1 << rng.below(8);
        }
        out.push(v);
    }
    for _ in 0..5 {
        let mut v = valid.to_vec();
        let i = rng.below(v.len().min(64));
        for b in v.iter_mut().skip(i).take(8) {
            *b = if rng.below(2) == 0 { 0xFF } else { b'9' };
        }
        out.push(v);
    }
    for _ in 0..5 {
        out.push((0..rng.below(512)).map(|_| rng.next() as u8).collect());
    }
    out
}

/// What a reader made of a file: `Err` carries the error's whole chain as text.
type Verdict = Result<(), String>;

/// Runs `read` on `valid` (which must read) and on every mutation of it written to `path`, each
/// in a thread that must finish within a few seconds without panicking. The file cut in half
/// must be refused, with an error naming the file where `names_file`.
fn fuzz(name: &str, path: &Path, valid: &[u8], names_file: bool, read: fn(&Path) -> Verdict) {
    std::fs::write(path, valid).unwrap();
    if let Err(e) = read(path) {
        panic!("{name}: the valid file is refused: {e}");
    }
    let file_name = path.file_name().unwrap().to_string_lossy().into_owned();
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ name.len() as u64);
    for (i, bytes) in mutations(valid, &mut rng).into_iter().enumerate() {
        std::fs::write(path, &bytes).unwrap();
        let (tx, rx) = mpsc::channel();
        let p = path.to_path_buf();
        std::thread::spawn(move || {
            let outcome = std::panic::catch_unwind(|| read(&p));
            let _ = tx.send(outcome.ok());
        });
        let verdict = match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(Some(v)) => v,
            Ok(None) => panic!("{name}: case {i} ({} bytes) panicked", bytes.len()),
            Err(_) => panic!("{name}: case {i} ({} bytes) did not finish in 20 s", bytes.len()),
        };
        // Case 1 is the first half of the valid file.
        if i == 1 {
            match verdict {
                Ok(()) => panic!("{name}: the file cut in half ({} bytes) was accepted", bytes.len()),
                Err(e) if names_file && !e.contains(&file_name) => {
                    panic!("{name}: the error does not name {file_name}: {e}")
                }
                Err(_) => {}
            }
        }
    }
    std::fs::write(path, valid).unwrap();
}

/// An error's whole chain, for [`Verdict`].
fn verdict<T, E: std::fmt::Debug>(r: Result<T, E>) -> Verdict {
    r.map(|_| ()).map_err(|e| format!("{e:?}"))
}

fn dir() -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().to_path_buf();
    (d, p)
}

/// A fixed disparity map (no random generator: the test is the same on every run).
fn disparity() -> Tensor {
    (Tensor::arange(54, (Kind::Float, Device::Cpu)).view([6, 9]) * 0.73).remainder(40.0) + 1.0
}

#[test]
fn ground_truth_readers_pfm_npy_npz_png() {
    let (_d, root) = dir();
    let pfm = root.join("gt.pfm");
    write_pfm(&pfm, &disparity()).unwrap();
    assert!(
        load_gt_disparity(&pfm).unwrap().allclose(&disparity(), 0.0, 0.0, false),
        "PFM reads back what was written"
    );
    fuzz("pfm", &pfm, &std::fs::read(&pfm).unwrap(), true, |p| verdict(load_gt_disparity(p)));
    let npy = root.join("gt.npy");
    disparity().write_npy(&npy).unwrap();
    assert!(
        load_gt_disparity(&npy).unwrap().allclose(&disparity(), 0.0, 0.0, false),
        ".npy reads back what was written"
    );
    fuzz("npy", &npy, &std::fs::read(&npy).unwrap(), true, |p| verdict(load_gt_disparity(p)));
    let npz = root.join("gt.npz");
    Tensor::write_npz(&[("disp", disparity())], &npz).unwrap();
    assert!(
        load_gt_disparity(&npz).unwrap().allclose(&disparity(), 0.0, 0.0, false),
        ".npz reads back what was written"
    );
    fuzz("npz", &npz, &std::fs::read(&npz).unwrap(), true, |p| verdict(load_gt_disparity(p)));
    let png = root.join("gt.png");
    hnet::image_io::save_png16(&png, &disparity(), 256.0).unwrap();
    let back = load_gt_disparity(&png).unwrap();
    assert!((back - disparity()).abs().max().double_value(&[]) <= 0.5 / 256.0, "16-bit PNG reads back to 1/256 px");
    fuzz("png16", &png, &std::fs::read(&png).unwrap(), true, |p| verdict(load_gt_disparity(p)));
}

#[test]
fn predicted_disparities_and_images() {
    let (_d, root) = dir();
    let npy = root.join("pred.npy");
    let pred = (Tensor::arange(70, (Kind::Float, Device::Cpu)) / 70.0).view([2, 5, 7]);
    pred.write_npy(&npy).unwrap();
    assert!(load_pred_disps(&npy, 2).unwrap().allclose(&pred, 0.0, 0.0, false));
    fuzz("pred-disps", &npy, &std::fs::read(&npy).unwrap(), true, |p| verdict(load_pred_disps(p, 2)));
    let png = root.join("left.png");
    let image = (Tensor::arange(288, (Kind::Float, Device::Cpu)) / 288.0).view([3, 8, 12]);
    save_rgb(&png, &image).unwrap();
    assert!(
        (load_rgb(&png).unwrap() - &image).abs().max().double_value(&[]) <= 0.5 / 255.0 + 1e-6,
        "8-bit PNG reads back"
    );
    fuzz("rgb png", &png, &std::fs::read(&png).unwrap(), true, |p| verdict(load_rgb(p)));
}

#[test]
fn calibrations_and_velodyne_scans() {
    let (_d, root) = dir();
    let rig = root.join("calib.json");
    std::fs::write(&rig, br#"{"fx": 721.5377, "baseline": 0.54, "doffs": 0.0}"#).unwrap();
    fuzz("calib.json", &rig, &std::fs::read(&rig).unwrap(), true, |p| verdict(RigCalib::load(p)));
    let date = root.join("2011_09_26");
    std::fs::create_dir_all(&date).unwrap();
    hnet::data::kitti::fixture::write_realistic_calib(&date, 1242, 375).unwrap();
    for file in ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt"] {
        let p = date.join(file);
        let valid = std::fs::read(&p).unwrap();
        fuzz(file, &p, &valid, true, |p| verdict(CameraCalib::read(p.parent().unwrap(), 2)));
    }
    let bin = root.join("scan.bin");
    write_velodyne(&bin, &[[5.0, 0.5, -1.0, 0.3], [12.0, -2.0, 0.1, 0.9], [30.0, 4.0, 1.0, 0.1]]).unwrap();
    fuzz("velodyne", &bin, &std::fs::read(&bin).unwrap(), true, |p| verdict(read_velodyne(p)));
}

#[test]
fn checkpoint_sidecar_and_safetensors() {
    let (_d, root) = dir();
    let ckpt = root.join("step-00000001");
    std::fs::create_dir_all(&ckpt).unwrap();
    let meta = CheckpointMeta::new(&RunConfig::for_variant(Variant::HnetPlan), 0, 1);
    let json = root.join("step-00000001/checkpoint.json");
    std::fs::write(&json, serde_json::to_string_pretty(&meta).unwrap()).unwrap();
    fuzz("checkpoint.json", &json, &std::fs::read(&json).unwrap(), true, |p| verdict(load_meta(p.parent().unwrap())));
    let st = root.join("model.safetensors");
    let named = [
        ("encoder.conv1.weight", Tensor::arange(108, (Kind::Float, Device::Cpu)).view([4, 3, 3, 3])),
        ("step", Tensor::from(3i64)),
    ];
    Tensor::write_safetensors(&named, &st).unwrap();
    // tch's own reader: its errors need not name the file (hnet's loaders add that context).
    fuzz("safetensors", &st, &std::fs::read(&st).unwrap(), false, |p| verdict(Tensor::read_safetensors(p)));
}
