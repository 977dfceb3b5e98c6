#!/usr/bin/env bash
# Runs scripts/error-classes.py with the measurement Python (numpy, OpenCV); arguments pass through.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
exec "$("$here/tools-python.sh")" "$here/error-classes.py" "$@"
