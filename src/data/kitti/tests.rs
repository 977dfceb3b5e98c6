use super::fixture::{wall_depth, write_fixture};
use super::gt::{compute_ground_truth, GroundTruth, GtKind};
use super::*;

const SPLIT: &str = "2011_09_26/2011_09_26_drive_0002_sync 0000000001 l\n\
                     2011_09_26/2011_09_26_drive_0002_sync 2 r\n\
                     2011_10_03/2011_10_03_drive_0047_sync 3 l\n";

fn fixture() -> (tempfile::TempDir, Vec<SplitEntry>) {
    let dir = tempfile::tempdir().unwrap();
    let e = write_fixture(dir.path(), SPLIT, &[("2011_09_26", 1242, 375), ("2011_10_03", 1241, 376)]).unwrap();
    (dir, e)
}

#[test]
fn pairs_load_with_calibrated_fx_and_mirrored_right_targets() {
    let (dir, entries) = fixture();
    let ds = KittiRaw::new(dir.path(), entries).unwrap().with_depth(true);
    assert_eq!(ds.len(), 3);
    let p = ds.get(0).unwrap();
    assert_eq!(p.left.size(), vec![3, 375, 1242]);
    assert!((p.fx - 721.5377).abs() < 1e-9 && p.baseline == 0.54);
    let d = p.depth_left.unwrap();
    assert_eq!(d.size(), vec![375, 1242]);
    let max = d.max().double_value(&[]);
    assert!((max - wall_depth(1) as f64).abs() < 1e-5, "{max}");
    // An `r` line: left = mirrored image_03, right = mirrored image_02.
    let r = ds.get(1).unwrap();
    let img3 = crate::image_io::load_rgb(
        &dir.path().join("2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000002.png"),
    )
    .unwrap();
    assert!(r.left.equal(&img3.flip([2])));
    assert_eq!(ds.get(2).unwrap().left.size(), vec![3, 376, 1241]);
    assert!(ds.get(3).is_err());
}

#[test]
fn ground_truth_size_is_per_date_and_cache_round_trips() {
    let (dir, entries) = fixture();
    let ds = KittiRaw::new(dir.path(), entries.clone()).unwrap();
    let (gt, skipped) = compute_ground_truth(&ds, GtKind::Velodyne, false).unwrap();
    assert!(skipped.is_empty());
    assert_eq!(gt.maps[0].as_ref().unwrap().size(), vec![375, 1242]);
    assert_eq!(gt.maps[2].as_ref().unwrap().size(), vec![376, 1241]);
    let path = dir.path().join("gt.safetensors");
    gt.save(&path).unwrap();
    let back = GroundTruth::load(&path, &entries).unwrap();
    for (a, b) in gt.maps.iter().zip(&back.maps) {
        assert!(a.as_ref().unwrap().equal(b.as_ref().unwrap()));
    }
    let err = GroundTruth::load(&path, &entries[..2]).err().unwrap();
    assert!(format!("{err:#}").contains("re-run `hnet export-gt`"));
    let other = split::parse_split(
        "2011_09_26/2011_09_26_drive_0002_sync 1 l\n2011_09_26/2011_09_26_drive_0002_sync 9 r\n2011_10_03/2011_10_03_drive_0047_sync 3 l",
        "o",
    )
    .unwrap();
    assert!(format!("{:#}", GroundTruth::load(&path, &other).err().unwrap()).contains("different split"));
}

#[test]
fn missing_frames_are_listed_or_skipped() {
    let (dir, entries) = fixture();
    std::fs::remove_file(dir.path().join("2011_09_26/2011_09_26_drive_0002_sync/velodyne_points/data/0000000002.bin"))
        .unwrap();
    let ds = KittiRaw::new(dir.path(), entries.clone()).unwrap();
    let msg = format!("{:#}", compute_ground_truth(&ds, GtKind::Velodyne, false).err().unwrap());
    assert!(msg.contains("1 of 3 test frames") && msg.contains("velodyne_points/data/0000000002.bin"), "{msg}");
    let (gt, skipped) = compute_ground_truth(&ds, GtKind::Velodyne, true).unwrap();
    assert_eq!(skipped, vec![1]);
    assert!(gt.maps[1].is_none() && gt.maps[2].is_some());
    // Skipped frames survive the cache.
    let path = dir.path().join("gt.safetensors");
    gt.save(&path).unwrap();
    assert!(GroundTruth::load(&path, &entries).unwrap().maps[1].is_none());
}

#[test]
fn corrupt_scan_and_bad_calibration_are_named() {
    let (dir, entries) = fixture();
    let ds = KittiRaw::new(dir.path(), entries.clone()).unwrap();
    let scan = ds.velodyne_path(&entries[0]);
    std::fs::write(&scan, [1u8; 33]).unwrap();
    let msg = format!("{:#}", compute_ground_truth(&ds, GtKind::Velodyne, false).err().unwrap());
    assert!(msg.contains("0000000001.bin") && msg.contains("corrupt"), "{msg}");
    let cam = dir.path().join("2011_10_03/calib_cam_to_cam.txt");
    let text = std::fs::read_to_string(&cam).unwrap().replace("S_rect_02", "S_rect_x");
    std::fs::write(&cam, text).unwrap();
    let ds = KittiRaw::new(dir.path(), entries[2..].to_vec()).unwrap();
    let msg = format!("{:#}", compute_ground_truth(&ds, GtKind::Velodyne, false).err().unwrap());
    assert!(msg.contains("2011_10_03/calib_cam_to_cam.txt") && msg.contains("S_rect_02"), "{msg}");
}

#[test]
fn benchmark_maps_are_found_under_the_drive_folder() {
    let (dir, entries) = fixture();
    let e = &entries[0];
    let p = super::gt::benchmark_candidates(dir.path(), e)[0].clone();
    let d = tch::Tensor::full([375, 1242], 12.5, (tch::Kind::Float, tch::Device::Cpu));
    crate::image_io::save_png16(&p, &d, 256.0).unwrap();
    let ds = KittiRaw::new(dir.path(), vec![e.clone()]).unwrap();
    let (gt, _) = compute_ground_truth(&ds, GtKind::Benchmark, false).unwrap();
    assert_eq!(gt.maps[0].as_ref().unwrap().double_value(&[10, 10]), 12.5);
    let ds = KittiRaw::new(dir.path(), vec![entries[2].clone()]).unwrap();
    assert!(format!("{:#}", compute_ground_truth(&ds, GtKind::Benchmark, false).err().unwrap())
        .contains("proj_depth/groundtruth/image_02"));
}
