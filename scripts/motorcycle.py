#!/usr/bin/env python3
"""Middlebury 2014 "Motorcycle" (shipped in the scikit-image wheel): the SGBM reference and
`hnet adapt` on the same pair, scored as `hnet adapt --gt-disp-file` scores (EPE, bad-1/2/3 over pixels
with known disparity). --breakdown also predicts the adapted network alone and splits each
method's bad-3 by where the pixels are: seen by the left camera only (their match is hidden in the
right view or outside it, from the true disparity), within 3 px of a disparity edge (a jump over
1 px in a 7×7 window), and the rest, and each region's bad-3 into pixels read too near and too
far; and draws those pixels (DIR/bad3_regions.png).

    scripts/motorcycle.sh [--steps 200] [--variant hnet-plan | --config CFG | --checkpoint RUN] [--out DIR] [--sgbm-only] [--breakdown]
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


def regions(gt):
    """Masks of the pixels with known disparity: (left camera only, near an edge, the rest)."""
    from scipy.ndimage import maximum_filter, minimum_filter
    valid = np.isfinite(gt) & (gt > 0)
    g = np.where(valid, gt, 0.0)
    match = np.arange(g.shape[1])[None, :] - g
    # Hidden in the right view: a pixel farther right lands left of this one's match.
    hidden = np.zeros_like(valid)
    nearest = np.full(g.shape[0], np.inf)
    for x in range(g.shape[1] - 1, -1, -1):
        hidden[:, x] = nearest < match[:, x] - 0.5
        nearest = np.minimum(nearest, np.where(valid[:, x], match[:, x], np.inf))
    one_view = (hidden | (match < 0)) & valid
    jump = maximum_filter(np.where(valid, g, 0.0), size=7) - minimum_filter(np.where(valid, g, 1e9), size=7)
    edge = (jump > 1) & valid & ~one_view
    return [("left camera only", one_view), ("near an edge", edge), ("the rest", valid & ~one_view & ~edge)]


def print_breakdown(gt, masks, preds):
    n = sum(m.sum() for _, m in masks)
    print("bad-3 by region        share    " + "  ".join(f"{name:>22}" for name, _ in preds))
    for region, m in masks:
        cells = []
        for _, d in preds:
            bad = (np.abs(d - gt) > 3) & m
            cells.append(f"{100 * bad.sum() / max(m.sum(), 1):6.1f} % ({100 * bad.sum() / n:5.2f} pts)")
        print(f"  {region:<18} {100 * m.sum() / n:5.1f} %   " + "  ".join(f"{c:>22}" for c in cells))
    # A disparity read too large puts the pixel nearer than it is (a halo of the near surface),
    # one read too small farther (the background copied onto the near surface).
    print("bad-3 points read too near / too far " + "  ".join(f"{name:>22}" for name, _ in preds))
    for region, m in masks:
        cells = [f"{100 * ((d - gt > 3) & m).sum() / n:5.2f} / {100 * ((gt - d > 3) & m).sum() / n:5.2f}" for _, d in preds]
        print(f"  {region:<35}" + "  ".join(f"{c:>22}" for c in cells))


# Bad-3 pixels in the picture, by region (BGR): magenta, orange, red.
REGION_COLOURS = {"left camera only": (255, 80, 255), "near an edge": (0, 160, 255), "the rest": (0, 0, 255)}


def draw_breakdown(path, left, gt, masks, preds):
    """The left image, then each prediction's pixels more than 3 px off coloured by region on the
    darkened left image, side by side at half size."""
    dark = cv2.cvtColor(cv2.cvtColor(left, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR) // 3
    panels = [("left image", left)]
    for name, d in preds:
        panel = dark.copy()
        bad = np.abs(d - gt) > 3
        for region, m in masks:
            panel[bad & m] = REGION_COLOURS[region]
        share = sum((bad & m).sum() for _, m in masks) / sum(m.sum() for _, m in masks)
        panels.append((f"{name}: {100 * share:.1f} % bad-3", panel))
    for text, img in panels:
        cv2.putText(img, text, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2, cv2.LINE_AA)
    row = np.concatenate([img for _, img in panels], 1)
    cv2.imwrite(path, cv2.resize(row, (row.shape[1] // 2, row.shape[0] // 2), interpolation=cv2.INTER_AREA))


def global_options(extra):
    """`--threads` and `--precision` among the adapt arguments, so that predict runs as adapt did."""
    out = []
    for key in ("--threads", "--precision"):
        if key in extra[:-1]:
            out += [key, extra[extra.index(key) + 1]]
    return out


def disparity_from_depth(path):
    depth = np.load(path).squeeze().astype(np.float64)
    return CALIB["fx"] * CALIB["baseline"] / np.maximum(depth, 1e-9) - CALIB["doffs"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hnet", default="target/debug/hnet")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--variant", default="hnet-plan")
    ap.add_argument("--config", help="start from scratch with this config (model and loss keys) instead of the variant's preset")
    ap.add_argument("--checkpoint", help="start from this run instead of from scratch")
    ap.add_argument("--out", default="runs/motorcycle")
    ap.add_argument("--sgbm-only", action="store_true")
    ap.add_argument("--breakdown", action="store_true", help="bad-3 by region, with the adapted network alone and with its occlusion fills alone (--fills-only)")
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
    adapted = os.path.join(a.out, "adapted")
    print(open(os.path.join(adapted, "adapt_metrics.json")).read())
    if a.breakdown:
        def predict(stages, folder):
            out = os.path.join(a.out, folder)
            subprocess.run([a.hnet, "predict", "--checkpoint", adapted, stages, "--left", left, "--right", right,
                            "--calib", calib, "--out", out, *global_options(a.extra)], check=True)
            return disparity_from_depth(os.path.join(out, "motorcycle_left_depth.npy"))
        full = disparity_from_depth(os.path.join(adapted, "motorcycle_left_depth.npy"))
        net, fills = predict("--network-only", "network_alone"), predict("--fills-only", "network_and_fills")
        s = score(fills, gt)
        print(f"network and its occlusion fills (--fills-only): EPE {s['epe']:.2f} px, bad-3 {s['bad3']:.2f} %")
        masks = regions(gt)
        print_breakdown(gt, masks, [("SGBM", d), ("full inference", full), ("network and fills", fills),
                                    ("network alone", net)])
        picture = os.path.join(a.out, "bad3_regions.png")
        draw_breakdown(picture, cv2.imread(left), gt, masks,
                       [("network alone", net), ("network and fills", fills), ("full inference", full)])
        print(f"bad-3 pixels by region (magenta: the right camera does not see them, orange: near an edge, red: the rest): {picture}")


if __name__ == "__main__":
    main()
