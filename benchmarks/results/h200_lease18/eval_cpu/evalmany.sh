#!/usr/bin/env bash
# evalmany.sh: checkpoints against OP on the same trials, 10 draws of 50 start/goal pairs (seeds 12345, 1-9) on test and
# val, CPU. Two streams side by side (one torch thread each). Run from the repository root:
#   bash benchmarks/results/h200_lease18/eval_cpu/evalmany.sh OUTDIR name=CKPT ...
set -u
out=$1; shift
mkdir -p "$out"
jobs_for() {
  for spec in "$@"; do
    name=${spec%%=*}; ck=${spec#*=}
    for terrain in test val; do
      for seed in 12345 1 2 3 4 5 6 7 8 9; do
        f="$out/${name}_${terrain}_${seed}.json"
        [ -f "$f" ] && continue
        python -m vwarp.evaluate --policy "$ck" --terrain "$terrain" --trials 50 --seed "$seed" --device cpu --torch-threads 1 \
          --compare op --json "$f" > /dev/null 2>&1 || echo "failed: $name $terrain $seed"
      done
    done
  done
}
half=$(( ($# + 1) / 2 ))
jobs_for "${@:1:$half}" &
jobs_for "${@:$((half + 1))}" &
wait
