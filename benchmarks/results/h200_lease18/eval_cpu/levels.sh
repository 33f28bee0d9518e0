#!/usr/bin/env bash
# levels.sh: the val-selected checkpoint and OP on the test terrain's levels 2-6 (level 4 is the paper's), five draws of
# 50 start/goal pairs each (seeds 12345, 1-4), CPU, paired. Run from the repository root: bash .../levels.sh OUTDIR
out=$1; mkdir -p "$out"
ck=benchmarks/results/h200_lease18/big/checkpoints/model_best.pt
for level in 2 3 5 6; do
  for seed in 12345 1 2 3 4; do
    python -m vwarp.evaluate --policy $ck --terrain test:$level --trials 50 --seed $seed --device cpu --torch-threads 1 --compare op \
      --json "$out/big_best_test${level}_$seed.json" > /dev/null 2>&1 || echo "failed: $level $seed"
  done
done
