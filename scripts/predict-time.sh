#!/usr/bin/env bash
# Times `hnet predict` on one 640x480 synthetic pair, full inference, --fills-only and --network-only, next to
# OpenCV SGBM (blockSize 5, 3-way, 64 disparities) on the same pair, all on 2 threads.
#   scripts/predict-time.sh CHECKPOINT [HNET_BINARY]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
ckpt="$1"; hnet="${2:-target/debug/hnet}"
work="$(mktemp -d)"
"$hnet" synth --out "$work/pair" --count 1 --width 640 --height 480 --seed 7 >/dev/null
for mode in "" "--fills-only" "--network-only"; do
  for rep in 1 2 3; do
    "$hnet" --threads 2 predict --checkpoint "$ckpt" --left "$work/pair/left" --right "$work/pair/right" --out "$work/out" $mode \
      | sed -n "s/.*(\(.*\) s)$/hnet predict ${mode:-(full)} run $rep: \1 s/p"
  done
done
"$("$here/tools-python.sh")" - "$work/pair" <<'PY'
import sys, time, cv2
d = sys.argv[1]
l = cv2.imread(f"{d}/left/000000.png"); r = cv2.imread(f"{d}/right/000000.png")
cv2.setNumThreads(2)
m = cv2.StereoSGBM_create(minDisparity=0, numDisparities=64, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25, uniquenessRatio=10,
                          speckleWindowSize=100, speckleRange=2, disp12MaxDiff=1, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
m.compute(l, r)
t = time.perf_counter(); [m.compute(l, r) for _ in range(5)]
print(f"OpenCV SGBM: {(time.perf_counter() - t) / 5:.3f} s")
PY
rm -rf "$work"
