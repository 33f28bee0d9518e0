# The final checkpoints against OP on their own training terrain and on new layouts 7, 8 (levels 20, 30), as lease 9's.
# (Of the final checkpoints only t8's and t8s's are kept in the repository: call2/<run>/checkpoints/.)
set -u
L=benchmarks/results/h200_lease10
for r in t8s t8s1 t8 t16s s; do
  ck=$(ls -v $L/call2/$r/checkpoints/model_[0-9]*.pt | tail -n 1)
  echo "== $r $ck"
  python benchmarks/new_layouts.py $ck --levels 20,30 --layouts 7,8 --device cpu --json $L/eval_cpu/new_layouts_$r.json 2>/dev/null
done
