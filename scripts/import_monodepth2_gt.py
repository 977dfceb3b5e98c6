#!/usr/bin/env python3
"""Unpacks monodepth2's `gt_depths.npz` (an object array of H×W depth maps in metres under "data",
in split order, as its export_gt_depth.py writes) into OUT/000000.npy, 000001.npy, … for

    hnet export-gt --split eigen --data-path ROOT --from-npy OUT

which checks the count against the split and writes ROOT/gt_depths_eigen.safetensors, the cache
`hnet eval` reads. Needs only numpy:

    python3 scripts/import_monodepth2_gt.py splits/eigen/gt_depths.npz OUT
"""
import argparse
import os
import sys

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("npz", help="monodepth2's gt_depths.npz")
    ap.add_argument("out", help="folder to write 000000.npy … into (created)")
    a = ap.parse_args()
    try:
        # The maps differ in size, so monodepth2 pickles them as one object array (written by
        # Python 3, or by Python 2 with latin1 strings).
        maps = np.load(a.npz, allow_pickle=True, fix_imports=True, encoding="latin1")["data"]
    except (OSError, KeyError, ValueError) as e:
        sys.exit(f"cannot read {a.npz} as monodepth2's gt_depths.npz (an object array under 'data'): {e}")
    os.makedirs(a.out, exist_ok=True)
    for i, m in enumerate(maps):
        m = np.asarray(m, dtype=np.float32)
        if m.ndim != 2:
            sys.exit(f"{a.npz}: map {i} has shape {m.shape}; expected H×W")
        np.save(os.path.join(a.out, f"{i:06}.npy"), m)
    print(f"wrote {len(maps)} depth maps to {a.out}")


if __name__ == "__main__":
    main()
