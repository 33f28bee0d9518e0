cd /work/main
R=/tmp/s22/t1b/pt_runs
for seed in 1 2 3 4; do
  python -m vwarp.evaluate --planner op --terrain test --trials 50 --seed $seed --json /tmp/s22/sig/op_$seed.json > /dev/null 2>&1
  for m in vs vr mc; do for s in 0 1 2; do
    ck=$(ls $R/hmmwv_${m}_s$s/checkpoints/model_[0-9]*.pt | sort -V | tail -1)
    python -m vwarp.evaluate --policy $ck --terrain test --trials 50 --seed $seed --json /tmp/s22/sig/${m}_s${s}_$seed.json > /dev/null 2>&1
  done; done
done
echo done
