//! Every reader of outside files is fed random, truncated and bit-flipped versions of a
//! valid file: each must return (an error or a value) without panicking and without hanging.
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

/// Runs `read` on every mutation of `valid` written to `path`, each in a thread that must finish
/// within a few seconds without panicking.
fn fuzz(name: &str, path: &Path, valid: &[u8], read: fn(&Path) -> bool) {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ name.len() as u64);
    for (i, bytes) in mutations(valid, &mut rng).into_iter().enumerate() {
        std::fs::write(path, &bytes).unwrap();
        let (tx, rx) = mpsc::channel();
        let p = path.to_path_buf();
        std::thread::spawn(move || {
            let outcome = std::panic::catch_unwind(|| read(&p));
            let _ = tx.send(outcome.is_ok());
        });
        match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(true) => {}
            Ok(false) => panic!("{name}: case {i} ({} bytes) panicked", bytes.len()),
            Err(_) => panic!("{name}: case {i} ({} bytes) did not finish in 20 s", bytes.len()),
        }
    }
}

fn dir() -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().to_path_buf();
    (d, p)
}

fn disparity() -> Tensor {
    Tensor::rand([6, 9], (Kind::Float, Device::Cpu)) * 40.0
}

#[test]
fn ground_truth_readers_pfm_npy_npz_png() {
    let (_d, root) = dir();
    let pfm = root.join("gt.pfm");
    write_pfm(&pfm, &disparity()).unwrap();
    fuzz("pfm", &pfm, &std::fs::read(&pfm).unwrap(), |p| load_gt_disparity(p).is_ok());
    let npy = root.join("gt.npy");
    disparity().write_npy(&npy).unwrap();
    fuzz("npy", &npy, &std::fs::read(&npy).unwrap(), |p| load_gt_disparity(p).is_ok());
    let npz = root.join("gt.npz");
    Tensor::write_npz(&[("disp", disparity())], &npz).unwrap();
    fuzz("npz", &npz, &std::fs::read(&npz).unwrap(), |p| load_gt_disparity(p).is_ok());
    let png = root.join("gt.png");
    hnet::image_io::save_png16(&png, &disparity(), 256.0).unwrap();
    fuzz("png16", &png, &std::fs::read(&png).unwrap(), |p| load_gt_disparity(p).is_ok());
}

#[test]
fn predicted_disparities_and_images() {
    let (_d, root) = dir();
    let npy = root.join("pred.npy");
    Tensor::rand([2, 5, 7], (Kind::Float, Device::Cpu)).write_npy(&npy).unwrap();
    fuzz("pred-disps", &npy, &std::fs::read(&npy).unwrap(), |p| load_pred_disps(p, 2).is_ok());
    let png = root.join("left.png");
    save_rgb(&png, &Tensor::rand([3, 8, 12], (Kind::Float, Device::Cpu))).unwrap();
    fuzz("rgb png", &png, &std::fs::read(&png).unwrap(), |p| load_rgb(p).is_ok());
}

#[test]
fn calibrations_and_velodyne_scans() {
    let (_d, root) = dir();
    let rig = root.join("calib.json");
    std::fs::write(&rig, br#"{"fx": 721.5377, "baseline": 0.54, "doffs": 0.0}"#).unwrap();
    fuzz("calib.json", &rig, &std::fs::read(&rig).unwrap(), |p| RigCalib::load(p).is_ok());
    let date = root.join("2011_09_26");
    std::fs::create_dir_all(&date).unwrap();
    hnet::data::kitti::fixture::write_realistic_calib(&date, 1242, 375).unwrap();
    for file in ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt"] {
        let p = date.join(file);
        let valid = std::fs::read(&p).unwrap();
        fuzz(file, &p, &valid, |p| CameraCalib::read(p.parent().unwrap(), 2).is_ok());
        std::fs::write(&p, &valid).unwrap();
    }
    let bin = root.join("scan.bin");
    write_velodyne(&bin, &[[5.0, 0.5, -1.0, 0.3], [12.0, -2.0, 0.1, 0.9], [30.0, 4.0, 1.0, 0.1]]).unwrap();
    fuzz("velodyne", &bin, &std::fs::read(&bin).unwrap(), |p| read_velodyne(p).is_ok());
}

#[test]
fn checkpoint_sidecar_and_safetensors() {
    let (_d, root) = dir();
    let ckpt = root.join("step-00000001");
    std::fs::create_dir_all(&ckpt).unwrap();
    let meta = CheckpointMeta::new(&RunConfig::for_variant(Variant::HnetPlan), 0, 1);
    let json = root.join("step-00000001/checkpoint.json");
    std::fs::write(&json, serde_json::to_string_pretty(&meta).unwrap()).unwrap();
    fuzz("checkpoint.json", &json, &std::fs::read(&json).unwrap(), |p| load_meta(p.parent().unwrap()).is_ok());
    let st = root.join("model.safetensors");
    let named = [
        ("encoder.conv1.weight", Tensor::rand([4, 3, 3, 3], (Kind::Float, Device::Cpu))),
        ("step", Tensor::from(3i64)),
    ];
    Tensor::write_safetensors(&named, &st).unwrap();
    fuzz("safetensors", &st, &std::fs::read(&st).unwrap(), |p| Tensor::read_safetensors(p).is_ok());
}
