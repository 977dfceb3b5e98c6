#!/usr/bin/env bash
# Runs cargo with LIBTORCH pointing at the project's libtorch (installed on first use).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
LIBTORCH="$("$here/setup.sh")"
export LIBTORCH
exec cargo "$@"
