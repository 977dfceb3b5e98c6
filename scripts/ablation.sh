#!/usr/bin/env bash
# The paper's ablation in miniature: backbone, se-sd, hnet, hnet with band-limited
# matching, and hnet-plan, each trained on the synthetic world for the same wall-clock time
# (320x96, batch 4, lr 1e-4, two runs at a time with one thread each; hnet-plan with two seeds), then scored on the held-out
# pairs of scripts/accuracy.sh next to SGBM.
#
#   scripts/ablation.sh [MINUTES (default 6)] [OUT (default runs/ablation)]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
minutes="${1:-6}"
out="${2:-runs/ablation}"
bin="${HNET_BIN:-target/debug/hnet}"
mkdir -p "$out"
train() { # name variant model-overrides-JSON [seed]
  cat > "$out/$1.json" <<JSON
{"variant": "$2", "model": $3, "train": {"height": 96, "width": 320, "batch_size": 4, "epochs": 100, "steps_per_epoch": 30, "lr": 0.0001, "synthetic_train": 2000, "synthetic_val": 16, "seed": ${4:-0}}}
JSON
  "$bin" --threads 1 train --config "$out/$1.json" --run-dir "$out/$1" --max-minutes "$minutes" --no-progress > "$out/$1.log" 2>&1
}
# Pairs run side by side so every run shares the machine the same way; hnet-plan twice (two seeds).
train backbone backbone '{}' & train se-sd se-sd '{}' & wait
train hnet hnet '{}' & train hnet-band hnet '{"disparity_band": 0.2}' & wait
train hnet-plan hnet-plan '{}' & train hnet-plan-seed1 hnet-plan '{}' 1 & wait
for r in backbone se-sd hnet hnet-band hnet-plan hnet-plan-seed1; do
  echo "$r: $(grep -c '"loss"' "$out/$r/metrics.jsonl") steps in $minutes min"
done
"$here/accuracy.sh" --hnet "$bin" --json "$out/accuracy.json" "$out"/{backbone,se-sd,hnet,hnet-band,hnet-plan,hnet-plan-seed1}
