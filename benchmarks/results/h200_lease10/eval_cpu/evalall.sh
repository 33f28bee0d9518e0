# CPU evaluations of lease 10's checkpoints (run from the repository root): the latest checkpoint after the last call on
# test and val (call 1's on test and val were begun the same way and left unfinished, for the CPU's time), the val-selected one (model_best) after the last call on test, OP on both; 50 trials, seed 12345.
set -u
L=benchmarks/results/h200_lease10
E=$L/eval_cpu
for c in call2; do for r in t8s t8s1 t8 t16s s; do
  ck=$(ls -v $L/$c/$r/checkpoints/model_[0-9]*.pt | tail -n 1)
  for terr in test val; do
    f=$E/${c}_${r}_$terr.json
    [ -f $f ] || python -m vwarp.evaluate --policy $ck --terrain $terr --trials 50 --device cpu --json $f > /dev/null 2> $E/${c}_${r}_$terr.err
  done
done; done
for r in t8s t8s1 t8 t16s s; do
  f=$E/best_${r}_test.json
  [ -f $f ] || python -m vwarp.evaluate --policy $L/call2/$r/checkpoints/model_best.pt --terrain test --trials 50 --device cpu --json $f > /dev/null 2> $E/best_${r}_test.err
done
for terr in test val; do
  python -m vwarp.evaluate --planner op --terrain $terr --trials 50 --device cpu --json $E/op_$terr.json > /dev/null 2>&1
done
echo done
