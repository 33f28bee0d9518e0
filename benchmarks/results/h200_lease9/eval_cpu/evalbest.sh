cd /tmp/s23
python -m vwarp.evaluate --planner op --terrain test --trials 50 --device cpu --json ev/op_test.json > /dev/null 2>&1
python -m vwarp.evaluate --planner op --terrain val --trials 50 --device cpu --json ev/op_val.json > /dev/null 2>&1
for r in b1s0 b1s1 b1s2 lits0 lits1 lits2 pcs0 pcs1 pcs2; do
  python -m vwarp.evaluate --policy c3/$r/checkpoints/model_best.pt --terrain test --trials 50 --device cpu --json ev/best_${r}_test.json > /dev/null 2>&1
done
echo done
