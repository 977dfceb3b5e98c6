#!/usr/bin/env python3
"""Middlebury 2014 "Motorcycle" (shipped in the scikit-image wheel): the SGBM reference and
`hnet adapt` on the same pair, scored as `hnet adapt --gt-disp-file` scores (EPE, bad-1/2/3 over pixels
with known disparity).

    scripts/motorcycle.sh [--steps 200] [--variant hnet-plan | --config CFG | --checkpoint RUN] [--out DIR] [--sgbm-only]
"""
import argparse, json, os, subprocess, sys
import numpy as np
import cv2
import skimage

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from accuracy import fill_from_left, sgbm_disparity  # noqa: E402

CALIB = {"fx": 994.978, "baseline": 0.193001, "doffs": 31.086}


def score(pred, gt):
    m = np.isfinite(gt) & (gt > 0)
    e = np.abs(pred[m] - gt[m])
    return {"pixels": int(m.sum()), "epe": float(e.mean()), "bad1": float(100 * (e > 1).mean()),
            "bad2": float(100 * (e > 2).mean()), "bad3": float(100 * (e > 3).mean())}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hnet", default="target/debug/hnet")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--variant", default="hnet-plan")
    ap.add_argument("--config", help="start from scratch with this config (model and loss keys) instead of the variant's preset")
    ap.add_argument("--checkpoint", help="start from this run instead of from scratch")
    ap.add_argument("--out", default="runs/motorcycle")
    ap.add_argument("--sgbm-only", action="store_true")
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more `hnet adapt` arguments")
    a = ap.parse_args()
    data = os.path.join(os.path.dirname(skimage.__file__), "data")
    left, right = os.path.join(data, "motorcycle_left.png"), os.path.join(data, "motorcycle_right.png")
    gt = np.load(os.path.join(data, "motorcycle_disp.npz"))
    gt = gt[gt.files[0]].astype(np.float32)
    os.makedirs(a.out, exist_ok=True)
    d = sgbm_disparity(cv2.imread(left), cv2.imread(right), 96)
    s = score(d, gt)
    print(f"SGBM (blockSize 5, 3-way, 96 disparities, holes filled from the left): EPE {s['epe']:.2f} px, bad-3 {s['bad3']:.1f} %")
    if a.sgbm_only:
        return
    calib = os.path.join(a.out, "calib.json")
    json.dump(CALIB, open(calib, "w"))
    gt_path = os.path.join(a.out, "motorcycle_disp.npy")
    np.save(gt_path, gt)
    if a.checkpoint:
        start = ["--checkpoint", a.checkpoint]
    elif a.config:
        start = ["--from-scratch", "--config", a.config]
    else:
        start = ["--from-scratch", "--variant", a.variant]
    subprocess.run([a.hnet, "adapt", *start, "--left", left, "--right", right, "--gt-disp-file", gt_path,
                    "--calib", calib, "--steps", str(a.steps), "--out", os.path.join(a.out, "adapted"), *a.extra], check=True)
    print(open(os.path.join(a.out, "adapted", "adapt_metrics.json")).read())


if __name__ == "__main__":
    main()
