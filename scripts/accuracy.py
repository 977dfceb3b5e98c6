#!/usr/bin/env python3
"""Held-out accuracy benchmark: renders synthetic pairs with a seed that training never
uses (training uses the run's seed, validation seed + 1000003), predicts them with each hnet run
given and with OpenCV SGBM (blockSize 5, 3-way mode, holes filled from the left), and prints one
table of the standard depth metrics (per-image means, ground truth in (1e-3, 80) m, predictions
clamped to that range, as `hnet eval` does), and abs_log, the mean |ln(pred / gt)|, which unlike
abs_rel charges depth read k times too far and k times too near alike.

    scripts/accuracy.sh [--count 32] [--seed 424242] [--width 320 --height 96] [--network-only] [--json out.json]
                        [--pictures out.png] RUN...
"""
import argparse, json, os, subprocess, sys, tempfile
import numpy as np
import cv2

MIN_D, MAX_D = 1e-3, 80.0
BAND = 0.2  # the presets' model.disparity_band: largest disparity as a fraction of the width


def metrics(gt, pred):
    m = (gt > MIN_D) & (gt < MAX_D) & np.isfinite(gt)
    g = gt[m].astype(np.float64)
    p = np.clip(np.nan_to_num(pred[m].astype(np.float64), nan=MAX_D, posinf=MAX_D), MIN_D, MAX_D)
    thresh = np.maximum(g / p, p / g)
    return {
        "abs_rel": float(np.mean(np.abs(g - p) / g)),
        "sq_rel": float(np.mean((g - p) ** 2 / g)),
        "rmse": float(np.sqrt(np.mean((g - p) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        # Mean |ln(pred / gt)|: weighs a depth read k times too far and k times too near alike,
        # where abs_rel charges the too-far one more.
        "abs_log": float(np.mean(np.abs(np.log(g) - np.log(p)))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25 ** 2)),
        "a3": float(np.mean(thresh < 1.25 ** 3)),
    }


FLAT = 0.006  # 5x5 horizontal texture below which a window is flat (train.proxy_min_texture's scale)


def is_textured(left_grey):
    """The 5x5 RMS of the grey left image's horizontal central difference, as
    `model::plan::window::horizontal_texture`, at least FLAT."""
    gx = np.zeros_like(left_grey); gx[:, 1:-1] = (left_grey[:, 2:] - left_grey[:, :-2]) / 2
    return np.sqrt(cv2.blur(gx * gx, (5, 5))) >= FLAT


def pixel_classes(gt, left_grey, fb):
    """Pixel classes from the truth: within 3 px of a depth edge (a true disparity jump over 1 px
    to a neighbour), 3-8 px from one, and farther, textured or flat (the 5x5 RMS of the grey left
    image's horizontal central difference, `is_textured`)."""
    disp = fb / np.maximum(gt, MIN_D)
    jump = np.zeros(disp.shape, bool)
    big_x, big_y = np.abs(np.diff(disp, axis=1)) > 1.0, np.abs(np.diff(disp, axis=0)) > 1.0
    jump[:, 1:] |= big_x; jump[:, :-1] |= big_x; jump[1:] |= big_y; jump[:-1] |= big_y
    dist = cv2.distanceTransform((~jump).astype(np.uint8), cv2.DIST_L2, 3)
    textured = is_textured(left_grey)
    return [dist <= 3, (dist > 3) & (dist <= 8), (dist > 8) & textured, (dist > 8) & ~textured]


REPEAT_PEAK, REPEAT_DIP, REPEAT_WINDOW = 0.9, 0.3, 9


def repeated(left_grey, band_px):
    """Pixels of a repeated pattern: textured pixels whose 9x9 window of the grey left image
    matches the same image shifted left within the disparity band a second time (ZNCC >= 0.9 at
    some shift, after it fell to 0.3 or less at a smaller one). The right view then matches there at a
    wrong disparity as well as at the true one (stripes, tiles); the dip leaves out smooth shading,
    which matches itself at every small shift."""
    k = (REPEAT_WINDOW, REPEAT_WINDOW)
    mean_a = cv2.blur(left_grey, k)
    var_a = cv2.blur(left_grey * left_grey, k) - mean_a * mean_a
    lowest = np.ones(left_grey.shape, np.float32)
    second_peak = np.zeros(left_grey.shape, bool)
    for s in range(1, int(band_px) + 1):
        b = np.empty_like(left_grey)
        b[:, s:] = left_grey[:, :-s]
        b[:, :s] = left_grey[:, :1]
        mean_b = cv2.blur(b, k)
        cov = cv2.blur(left_grey * b, k) - mean_a * mean_b
        var_b = cv2.blur(b * b, k) - mean_b * mean_b
        zncc = cov / np.sqrt(np.maximum(var_a * var_b, 1e-8))
        second_peak |= (lowest <= REPEAT_DIP) & (zncc >= REPEAT_PEAK)
        lowest = np.minimum(lowest, zncc)
    return is_textured(left_grey) & second_peak


def breakdown(gts, preds, fb, greys):
    """Where the abs_rel comes from: each group's share of the mean per-image abs_rel (summed over
    images, each image's pixels weighted as in the mean) and its share of the pixels."""
    groups = ["disparity < 3 px", "3-6 px", "6-10 px", "10-15 px", ">= 15 px", "first 16 columns",
              "predicted too far", "gross (> 2 px off)", "within 2 px",
              "<= 3 px from an edge", "3-8 px from an edge", "farther, textured", "farther, flat",
              "repeated pattern"]
    share = {g: [0.0, 0] for g in groups}
    total, count = 0.0, 0
    for gt, pred, grey in zip(gts, preds, greys):
        m = (gt > MIN_D) & (gt < MAX_D) & np.isfinite(gt)
        p = np.clip(np.nan_to_num(pred, nan=MAX_D, posinf=MAX_D), MIN_D, MAX_D)
        rel = np.where(m, np.abs(p - gt) / np.maximum(gt, MIN_D), 0.0) / m.sum() / len(gts)
        gd, pd = fb / np.maximum(gt, MIN_D), fb / p
        cols = np.arange(gt.shape[1])[None, :]
        sel = dict(zip(groups, [gd < 3, (gd >= 3) & (gd < 6), (gd >= 6) & (gd < 10), (gd >= 10) & (gd < 15), gd >= 15,
                                np.broadcast_to(cols < 16, gt.shape), p > gt, np.abs(gd - pd) > 2, np.abs(gd - pd) <= 2]
                                + pixel_classes(gt, grey, fb) + [repeated(grey, BAND * gt.shape[1])]))
        for g in groups:
            s = m & sel[g]
            share[g][0] += rel[s].sum()
            share[g][1] += s.sum()
        total += rel.sum()
        count += m.sum()
    return {g: (v / total, v, n / count) for g, (v, n) in share.items()}


def mean(ms):
    return {k: float(np.mean([m[k] for m in ms])) for k in ms[0]}


def fill_from_left(disp):
    """Invalid disparities (<= 0) take the last valid value to their left (the first to the right at
    the start of a row): SGBM leaves occlusions at the left of objects empty."""
    out = disp.copy()
    for row in out:
        valid = np.flatnonzero(row > 0)
        if valid.size == 0:
            row[:] = 0.1
            continue
        idx = np.where(row > 0, np.arange(row.size), 0)
        np.maximum.accumulate(idx, out=idx)
        filled = row[idx]
        filled[: valid[0]] = row[valid[0]]
        row[:] = filled
    return out


def sgbm_disparity(left, right, num_disp):
    block = 5
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num_disp, blockSize=block,
                                 P1=8 * 3 * block * block, P2=32 * 3 * block * block,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 disp12MaxDiff=1, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    d = sgbm.compute(left, right).astype(np.float32) / 16.0
    return fill_from_left(d)


def colour(depth, fb):
    """Disparity (fb / depth) as a magma picture, 0 to the nearest object's (3 m) disparity."""
    d = np.clip(fb / np.maximum(np.nan_to_num(depth, nan=MAX_D), MIN_D) / (fb / 3.0), 0.0, 1.0)
    return cv2.applyColorMap((d * 255).astype(np.uint8), cv2.COLORMAP_MAGMA)


def pictures(path, lefts, columns, fb, rows=4):
    """One row per pair (the first `rows`): the left image, then each column's depth, labelled."""
    out = []
    for i in range(min(rows, len(lefts))):
        out.append(np.concatenate([lefts[i]] + [colour(c[1][i], fb) for c in columns], 1))
    grid = np.concatenate(out, 0)
    w = lefts[0].shape[1]
    head = np.zeros((18, grid.shape[1], 3), np.uint8)
    for k, label in enumerate(["left image"] + [c[0] for c in columns]):
        cv2.putText(head, label[-40:], (k * w + 3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
    cv2.imwrite(path, np.concatenate([head, grid], 0))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="*", help="hnet run or checkpoint folders")
    ap.add_argument("--hnet", default="target/debug/hnet")
    ap.add_argument("--count", type=int, default=32)
    ap.add_argument("--seed", type=int, default=424242)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--no-sgbm", action="store_true")
    ap.add_argument("--network-only", action="store_true",
                    help="also score each run with only its trained stages (hnet predict --network-only)")
    ap.add_argument("--fills-only", action="store_true",
                    help="also score each run with only its occlusion fills after the network (hnet predict --fills-only)")
    ap.add_argument("--breakdown", action="store_true", help="also print where each run's abs_rel comes from")
    ap.add_argument("--json", help="write the table as JSON here")
    ap.add_argument("--pictures", help="write the first 4 pairs' depth, truth, SGBM and each run, to this PNG")
    ap.add_argument("--work", help="folder for the rendered pairs and predictions (default: a temporary one)")
    a = ap.parse_args()
    work = a.work or tempfile.mkdtemp(prefix="hnet-accuracy-")
    data = os.path.join(work, "pairs")
    subprocess.run([a.hnet, "synth", "--out", data, "--count", str(a.count), "--seed", str(a.seed),
                    "--width", str(a.width), "--height", str(a.height)], check=True)
    calib = json.load(open(os.path.join(data, "calib.json")))
    fx, baseline = calib["fx"], calib["baseline"]
    names = sorted(f[:-4] for f in os.listdir(os.path.join(data, "left")) if f.endswith(".png"))
    gts = [cv2.imread(os.path.join(data, "depth_left", n + ".png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0 for n in names]
    greys = [cv2.imread(os.path.join(data, "left", n + ".png"), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255.0
             for n in names] if a.breakdown else []
    rows = {}
    columns = [("ground truth", [np.where(g > 0, g, MAX_D) for g in gts])]
    if not a.no_sgbm:
        max_disp = fx * baseline / 3.0  # nearest object 3 m
        num_disp = int(np.ceil((max_disp + 8) / 16.0) * 16)
        ms, sgbm = [], []
        for n, gt in zip(names, gts):
            l = cv2.imread(os.path.join(data, "left", n + ".png"))
            r = cv2.imread(os.path.join(data, "right", n + ".png"))
            d = sgbm_disparity(l, r, num_disp)
            sgbm.append(fx * baseline / np.maximum(d, 0.1))
            ms.append(metrics(gt, sgbm[-1]))
        rows[f"SGBM (blockSize 5, 3-way, {num_disp} disparities)"] = mean(ms)
        columns.append(("SGBM", sgbm))
    modes = [("", [])] + [(label, [flag]) for on, label, flag in [
        (a.fills_only, " (network and fills)", "--fills-only"),
        (a.network_only, " (network only)", "--network-only")] if on]
    for i, run in enumerate(a.runs):
        for j, (label, flags) in enumerate(modes):
            out = os.path.join(work, f"pred{i}-{j}")
            subprocess.run([a.hnet, "predict", "--checkpoint", run, "--left", os.path.join(data, "left"),
                            "--right", os.path.join(data, "right"), "--out", out, "--fx", str(fx),
                            "--baseline", str(baseline)] + flags, check=True, stdout=subprocess.DEVNULL)
            preds = [np.load(os.path.join(out, n + "_depth.npy")) for n in names]
            name = run + label
            rows[name] = mean([metrics(gt, p) for gt, p in zip(gts, preds)])
            columns.append((os.path.basename(os.path.normpath(run)) + label, preds))
            if a.breakdown:
                print(f"\nwhere {name}'s abs_rel {rows[name]['abs_rel']:.4f} comes from:")
                for g, (frac, part, pixels) in breakdown(gts, preds, fx * baseline, greys).items():
                    print(f"  {g:20s} {part:.4f} ({100 * frac:4.1f} % of it) on {100 * pixels:4.1f} % of the pixels")
    print(f"\n{a.count} held-out synthetic pairs, {a.width}x{a.height}, seed {a.seed} ({data})\n")
    keys = ["abs_rel", "sq_rel", "rmse", "rmse_log", "abs_log", "a1", "a2", "a3"]
    print("| method | " + " | ".join(keys) + " |")
    print("|---|" + "---|" * len(keys))
    for name, m in rows.items():
        print(f"| {name} | " + " | ".join(f"{m[k]:.4f}" if k != "sq_rel" else f"{m[k]:.3f}" for k in keys) + " |")
    if a.json:
        json.dump(rows, open(a.json, "w"), indent=2)
    if a.pictures:
        lefts = [cv2.imread(os.path.join(data, "left", n + ".png")) for n in names]
        pictures(a.pictures, lefts, columns, fx * baseline)
        print(f"\npictures: {a.pictures}")


if __name__ == "__main__":
    sys.exit(main())
