#!/usr/bin/env bash
# Installs the libtorch that tch 0.26 needs (PyPI's torch==2.13.0 wheel, CPU part only) into a
# virtual environment that is reused across builds, and prints the LIBTORCH folder.
#
# Why the wheel and not a libtorch zip: only package registries are reachable here. Why --no-deps:
# the binary loads libtorch_cpu, libc10, libgomp, libcudart and libcupti only; the CUDA runtime and
# CUPTI wheels provide the last two (about 1.3 GB in all instead of 4.7 GB). Set HNET_TORCH_FULL=1
# to install torch with all its CUDA dependencies (needed to run on a GPU).
set -euo pipefail
CACHE="${HNET_CACHE:-$HOME/.cache/hnet}"
VENV="$CACHE/venv"
TORCH_VERSION=2.13.0

torch_dir() { ls -d "$VENV"/lib/python3*/site-packages/torch 2>/dev/null | head -n1; }

if [ -z "$(torch_dir)" ] || [ ! -f "$VENV/.hnet-torch-$TORCH_VERSION" ]; then
  echo "hnet setup: installing torch==$TORCH_VERSION into $VENV (once; about a minute)" >&2
  mkdir -p "$CACHE"
  command -v python3 >/dev/null || { echo "hnet setup: python3 is required (apt-get install python3 python3-venv)" >&2; exit 1; }
  python3 -m venv "$VENV" >&2 || { echo "hnet setup: 'python3 -m venv' failed (apt-get install python3-venv)" >&2; exit 1; }
  if [ "${HNET_TORCH_FULL:-0}" = 1 ]; then
    "$VENV/bin/pip" install -q "torch==$TORCH_VERSION" >&2
  else
    "$VENV/bin/pip" install -q --no-deps "torch==$TORCH_VERSION" \
      'nvidia-cuda-runtime==13.0.96.*' 'nvidia-cuda-cupti==13.0.85.*' >&2
  fi
  touch "$VENV/.hnet-torch-$TORCH_VERSION"
fi
dir="$(torch_dir)"
[ -f "$dir/lib/libtorch_cpu.so" ] || { echo "hnet setup: $dir/lib/libtorch_cpu.so missing; remove $VENV and rerun" >&2; exit 1; }
echo "$dir"
