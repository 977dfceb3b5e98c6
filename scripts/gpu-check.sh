#!/usr/bin/env bash
# For a machine with an NVIDIA GPU: builds hnet against the full torch wheel (its CUDA libraries
# included, HNET_TORCH_FULL=1, in a cache and a target folder of their own so the CPU build stays
# as it is), checks that libtorch sees the GPU, runs the test suite (the command-line tests then
# run the network on the GPU: --device defaults to auto) and benchmarks three variants on it.
#
#   scripts/gpu-check.sh          # first run: about 5 GB of wheels into ~/.cache/hnet-cuda
set -euo pipefail
cd "$(dirname "$0")/.."
export HNET_TORCH_FULL=1
export HNET_CACHE="${HNET_CACHE:-$HOME/.cache/hnet-cuda}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/cuda}"
if command -v nvidia-smi >/dev/null; then nvidia-smi -L; else echo "gpu-check: no nvidia-smi on this machine" >&2; fi
scripts/cargo.sh build --bins
bin="$CARGO_TARGET_DIR/debug/hnet"
# `--device cuda` is refused with a clear error where libtorch sees no GPU: stop here then.
"$bin" --device cuda params >/dev/null || { echo "gpu-check: libtorch sees no CUDA device" >&2; exit 1; }
scripts/cargo.sh test --all-targets -- --test-threads=1
for variant in backbone hnet hnet-plan; do
  "$bin" --device cuda bench --variant "$variant" --height 192 --width 640 --batch 2
done
echo "gpu-check: passed"
