# CPU evaluations of lease 11's checkpoints (run from the repository root): the latest checkpoint after the second call on
# test and val, and the val-selected one (model_best) on test; 50 trials, start/goal seed 12345. (OP: 14 on test, 13 on val.)
set -u
L=benchmarks/results/h200_lease11
E=$L/eval_cpu
for r in k1 ar5s0 ar5s1 ar10; do
  ck=$(ls -v $L/call2/$r/checkpoints/model_[0-9]*.pt | tail -n 1)
  for terr in test val; do
    f=$E/${r}_$terr.json
    [ -f $f ] || python -m vwarp.evaluate --policy $ck --terrain $terr --trials 50 --device cpu --json $f > /dev/null 2> $E/${r}_$terr.err
  done
  f=$E/best_${r}_test.json
  [ -f $f ] || python -m vwarp.evaluate --policy $L/call2/$r/checkpoints/model_best.pt --terrain test --trials 50 --device cpu --json $f > /dev/null 2> $E/best_${r}_test.err
done
echo done
