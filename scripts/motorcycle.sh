#!/usr/bin/env bash
# Runs scripts/motorcycle.py with the measurement Python (numpy, OpenCV, scikit-image).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
exec "$("$here/tools-python.sh")" "$here/motorcycle.py" "$@"
