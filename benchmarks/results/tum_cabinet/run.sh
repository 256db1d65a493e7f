#!/usr/bin/env bash
# Reproduce benchmarks/results/tum_cabinet (run from the repository root):
#   bash benchmarks/results/tum_cabinet/run.sh [work-dir]
# For each perception seed: record the real frames with the RGB-D tracker (estimated pose), replay from
# track with the ground-truth backbone (GT pose), then evaluate all six logs into results.json / README.md.
set -euo pipefail
OUT=${1:-/tmp/fslam_tum_cabinet}
mkdir -p "$OUT"
HERE=benchmarks/results/tum_cabinet
for seed in 0 1 2; do
  rm -f "$OUT/s$seed.rgbd.mcap" "$OUT/s$seed.gt.mcap"
  fslam record "$HERE/record.toml" -o "$OUT/s$seed.rgbd.mcap" --set run.seed=$seed
  fslam replay "$OUT/s$seed.rgbd.mcap" --from track --set track.backbone=ground_truth -o "$OUT/s$seed.gt.mcap"
done
python "$HERE/make_table.py" "$OUT"
