#!/usr/bin/env bash
# `hnet bench` next to a plain PyTorch eager twin of the same
# networks (scripts/twin.py), variant by variant, alternating the two so that the machine's drift
# hits both alike, and a table of the ratios hnet / PyTorch (below 1: hnet is faster).
#
#   scripts/twin-bench.sh [--height H] [--width W] [--batch B] [--reps N] [--threads T] [--precisions "fp32 bf16"]
#
# The twin needs a full torch==2.13.0 (with its CUDA wheels, about 4.7 GB, installed once into
# $HNET_CACHE/twin-venv): hnet's own venv holds only the libraries the binary loads. Precisions
# default to "fp32 bf16" where the CPU has amx_bf16 or avx512_bf16 and "fp32" elsewhere (bf16 is
# emulated there, several times slower for both). Writes the JSON lines to $OUT (default
# target/twin-bench.jsonl) and the table to standard output.
set -euo pipefail
cd "$(dirname "$0")/.."
HEIGHT=192 WIDTH=640 BATCH=2 REPS=3 THREADS=2
if grep -qw -e amx_bf16 -e avx512_bf16 /proc/cpuinfo; then PRECISIONS="fp32 bf16"; else PRECISIONS=fp32; fi
while [ $# -gt 0 ]; do
  case "$1" in
    --height) HEIGHT=$2; shift 2 ;;
    --width) WIDTH=$2; shift 2 ;;
    --batch) BATCH=$2; shift 2 ;;
    --reps) REPS=$2; shift 2 ;;
    --threads) THREADS=$2; shift 2 ;;
    --precisions) PRECISIONS=$2; shift 2 ;;
    *) echo "twin-bench: unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
  esac
done
CACHE="${HNET_CACHE:-$HOME/.cache/hnet}"
VENV="$CACHE/twin-venv"
if [ ! -f "$VENV/.torch-2.13.0" ]; then
  echo "twin-bench: installing torch==2.13.0 with its dependencies into $VENV (once; about 4.7 GB)" >&2
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q torch==2.13.0 numpy >&2
  touch "$VENV/.torch-2.13.0"
fi
HNET=target/debug/hnet
[ -x "$HNET" ] || { echo "twin-bench: $HNET missing; run make build first" >&2; exit 1; }
OUT="${OUT:-target/twin-bench.jsonl}"
: > "$OUT"
size=(--height "$HEIGHT" --width "$WIDTH" --batch "$BATCH" --reps "$REPS" --warmup 1)
for p in $PRECISIONS; do
  for v in backbone se-sd hnet; do
    echo "twin-bench: $v $p" >&2
    "$HNET" -q --threads "$THREADS" --precision "$p" bench --variant "$v" "${size[@]}" --json \
      | "$VENV/bin/python" -c 'import json,sys; d=json.load(sys.stdin); d["impl"]="hnet"; print(json.dumps(d))' >> "$OUT"
    "$VENV/bin/python" scripts/twin.py --variant "$v" --precision "$p" --threads "$THREADS" "${size[@]}" >> "$OUT"
  done
done
"$VENV/bin/python" - "$OUT" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
by = {(r["impl"], r["variant"], r["precision"]): r for r in rows}
print("| variant | precision | hnet step | PyTorch step | ratio | hnet inference | PyTorch inference | ratio | hnet peak RSS |")
print("|---|---|---|---|---|---|---|---|---|")
for (impl, v, p), h in by.items():
    if impl != "hnet":
        continue
    t = by[("pytorch", v, p)]
    print(f"| {v} | {p} | {h['train_step_s']:.2f} s | {t['train_step_s']:.2f} s | {h['train_step_s'] / t['train_step_s']:.2f} "
          f"| {h['infer_s']:.3f} s | {t['infer_s']:.3f} s | {h['infer_s'] / t['infer_s']:.2f} | {h['peak_rss_bytes'] / 2**30:.2f} GiB |")
for p in sorted({k[2] for k in by}):
    for impl in ("hnet", "pytorch"):
        s, o = by.get((impl, "se-sd", p)), by.get((impl, "hnet", p))
        if s and o:
            print(f"OT-MEA overhead over SE-SD ({impl}, {p}): {100 * (o['train_step_s'] / s['train_step_s'] - 1):+.1f} %")
EOF
