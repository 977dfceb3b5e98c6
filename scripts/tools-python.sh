#!/usr/bin/env bash
# Prints the path of a Python with numpy, OpenCV (SGBM reference) and scikit-image (Middlebury
# Motorcycle), in $HNET_CACHE/tools (installed on first use). Measurement scripts only: the hnet
# binary never needs Python.
set -euo pipefail
cache="${HNET_CACHE:-$HOME/.cache/hnet}"
venv="$cache/tools"
if ! "$venv/bin/python" -c "import numpy, cv2, skimage" 2>/dev/null; then
  echo "hnet scripts: installing numpy, opencv-python-headless, scikit-image into $venv (once)" >&2
  python3 -m venv "$venv" >&2
  "$venv/bin/pip" install -q numpy opencv-python-headless scikit-image >&2
fi
echo "$venv/bin/python"
