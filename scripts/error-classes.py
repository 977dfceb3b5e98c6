#!/usr/bin/env python3
"""Where the error is: splits the abs_rel of `scripts/accuracy.sh --work WORK` predictions into
pixel classes taken from the truth: within 3 px of a depth edge (a true disparity jump over 1 px
to a neighbour), 3-8 px from one, and farther, textured or flat (the 5x5 RMS of the grey left
image's horizontal central difference under 0.006, as `model::plan::window::horizontal_texture`).
Each class's part is its share of the per-pixel mean over all pairs (not accuracy.py's per-image
mean, so the totals differ slightly).

    scripts/error-classes.sh WORK            # every WORK/pred{run}-{0 full, 1 network only}
"""
import json, os, sys
import numpy as np
import cv2

MIN_D, MAX_D, FLAT = 1e-3, 80.0, 0.006
CLASSES = ["within 3 px of a depth edge", "3-8 px from one", "farther, textured", "farther, flat"]


def classes(gt_depth, left_grey, fb):
    disp = fb / np.maximum(gt_depth, MIN_D)
    jump = np.zeros(disp.shape, bool)
    for axis in (0, 1):
        big = np.abs(np.diff(disp, axis=axis)) > 1.0
        lo = [slice(None)] * 2; hi = [slice(None)] * 2
        lo[axis] = slice(1, None); hi[axis] = slice(None, -1)
        jump[tuple(lo)] |= big; jump[tuple(hi)] |= big
    dist = cv2.distanceTransform((~jump).astype(np.uint8), cv2.DIST_L2, 3)
    gx = np.zeros_like(left_grey); gx[:, 1:-1] = (left_grey[:, 2:] - left_grey[:, :-2]) / 2
    texture = np.sqrt(cv2.blur(gx * gx, (5, 5)))
    far = dist > 8
    return [dist <= 3, (dist > 3) & ~far, far & (texture >= FLAT), far & (texture < FLAT)]


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    work = sys.argv[1]
    pairs = os.path.join(work, "pairs")
    calib = json.load(open(os.path.join(pairs, "calib.json")))
    fb = calib["fx"] * calib["baseline"]
    names = sorted(f[:-4] for f in os.listdir(os.path.join(pairs, "left")) if f.endswith(".png"))
    truth = []
    for n in names:
        gt = cv2.imread(os.path.join(pairs, "depth_left", n + ".png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256
        grey = cv2.imread(os.path.join(pairs, "left", n + ".png"), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255
        truth.append((gt, (gt > MIN_D) & (gt < MAX_D), classes(gt, grey, fb)))
    runs = sorted(d for d in os.listdir(work) if d.startswith("pred"))
    if not runs:
        sys.exit(f"no pred* folders in {work}: run scripts/accuracy.sh --work {work} first")
    print(f"| {os.path.basename(os.path.normpath(work))} | " + " | ".join(CLASSES) + " | all |")
    print("|---" * (len(CLASSES) + 2) + "|")
    for run in runs:
        part, count, total = np.zeros(len(CLASSES)), np.zeros(len(CLASSES)), 0
        for n, (gt, valid, masks) in zip(names, truth):
            p = np.clip(np.load(os.path.join(work, run, n + "_depth.npy")), MIN_D, MAX_D)
            rel = np.abs(p - gt) / np.maximum(gt, MIN_D)
            total += valid.sum()
            for k, m in enumerate(masks):
                part[k] += rel[m & valid].sum(); count[k] += (m & valid).sum()
        cells = [f"{c / total:.0%} / {s / total:.4f}" for c, s in zip(count, part)]
        print(f"| {run} (share / abs_rel part) | " + " | ".join(cells) + f" | {part.sum() / total:.4f} |")


if __name__ == "__main__":
    main()
