cd /work/main
for r in pcs0 pcs1 pcs2; do
  ck=$(ls -v /tmp/s23/c3/$r/checkpoints/model_[0-9]*.pt | tail -n 1)
  echo "== $r $ck"
  python benchmarks/results/h100_lease8/more_trials/training_map_vs_new_layouts.py $ck 20,30 7,8 2>/dev/null
done
