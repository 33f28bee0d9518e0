set -u
cd /tmp/s23
mkdir -p ev
for c in c1 c2 c3; do for r in b1s0 b1s1 b1s2 lits0 lits1 lits2 pcs0 pcs1 pcs2; do
  ck=$(ls -v $c/$r/checkpoints/model_[0-9]*.pt | tail -n 1)
  for terr in test val; do
    f=ev/${c}_${r}_$terr.json
    [ -f $f ] || python -m vwarp.evaluate --policy $ck --terrain $terr --trials 50 --device cpu --json $f > /dev/null 2>ev/${c}_${r}_$terr.err
  done
done; done
echo done
