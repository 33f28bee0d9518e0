#!/usr/bin/env bash
# lease18.sh: measurements prepared in session 29 for the next GPU lease (not run: the session's device time was spent),
# on the warm machine of gpu_parts.sh's staging (PYTHONPATH must hold /tmp/vw/site). Results land in $OUT.
# Why: with the quad lookups the fused step waits on L1 misses first (Nsight, RESULTS "GPU lease 17": L1 hit rate 70 %),
# and 65,536 cars on the 150 x 150 map are ~3 per cell, so cars sorted by position would share cached cells.
#
#   bash benchmarks/lease18.sh order   # Simulator(spatial_order=True) against plain launches, and a key with the position
#                                      # first (spatial_key_kernel's key as Morton code, then level), sim_throughput.py, in turns
#   bash benchmarks/lease18.sh train   # train_throughput.py (tuned, tuned_compiled) at 16,384 and 65,536 envs
#   bash benchmarks/lease18.sh big     # one VS run with the card to itself: 65,536 envs on 16 x 16 rock layouts with the
#                                      # privileged critic, VWARP_BIG_MINUTES (default 8) of training; VWARP_BIG_RESUME=1
#                                      # continues it on the same warm machine. Packs $OUT/big.tar.gz (and the latest and best
#                                      # checkpoints in big_ckpt.tar.gz). VWARP_BIG_ARGS replaces "--train-tiles 16
#                                      # --privileged-critic" (e.g. "--privileged-critic --seed 1"); VWARP_BIG_ENVS the env count.
# Why big: earlier runs shared the card (8,192 envs, <= 43 M env-steps each) and plateaued near straight-to-goal on unseen
# rocks; since session 29's step the card trains ~1.2 M env-steps/s alone, so one run sees ~0.5 B env-steps in 8 minutes.
set -u
out=${OUT:?OUT}
mkdir -p "$out"
case "${1:?section}" in
  order)
    rm -rf /tmp/pos_first && mkdir -p /tmp/pos_first && cp -r vwarp benchmarks /tmp/pos_first/ && sed -i 's/keys\[e\] = (level << 24) | code/keys[e] = (code << 6) | level/' /tmp/pos_first/vwarp/vehicle/kernels.py
    grep -q "keys\[e\] = (code << 6) | level" /tmp/pos_first/vwarp/vehicle/kernels.py || { echo "the key line was not found"; exit 3; }
    for round in 1 2; do
      for v in plain order pos_first; do
        root=$PWD; flag=""
        [ $v = order ] && flag=--spatial-order
        [ $v = pos_first ] && { root=/tmp/pos_first; flag=--spatial-order; }
        (cd "$root" && PYTHONPATH="/tmp/vw/site:$root" python benchmarks/sim_throughput.py --device cuda --envs 65536,262144 --preset hmmwv \
          --no-mujoco --no-graph --min-time 2 $flag --json 2>/dev/null) > "$out/order_${v}_$round.json"
        python -c "import json,sys; d=json.load(open(sys.argv[1])); print(sys.argv[2], d['spatial_order'], [(r['envs'], round(r['env_steps_per_s'])) for r in d['results']])" "$out/order_${v}_$round.json" "$v/$round"
      done
    done
    ;;
  train)
    # #10's training throughput with the new step on an H100 (lease 17's 1.20 M env-steps/s was on an H200), with the
    # compiled encoder beside the tuned one
    python benchmarks/train_throughput.py --device cuda:0 --envs 16384,65536 --variants tuned,tuned_compiled --iterations 3 \
      --out "$out/train_throughput.json" 2> "$out/train_throughput.err" | tail -30
    ;;
  big)
    work=/tmp/vwarp_big
    resume=""
    if [ "${VWARP_BIG_RESUME:-0}" = 1 ]; then
      [ -d "$work/run" ] || { echo "lease18.sh big: VWARP_BIG_RESUME=1 but $work/run is missing (a fresh machine?)" >&2; exit 3; }
      resume=--resume
    else
      rm -rf "$work" && mkdir -p "$work"
    fi
    # shellcheck disable=SC2086
    python -m vwarp.train --preset hmmwv --sampler vs --seed 0 --num-envs "${VWARP_BIG_ENVS:-65536}" --max-minutes "${VWARP_BIG_MINUTES:-8}" \
      --eval-every 10 --device cuda:0 --quiet --run-dir "$work/run" ${VWARP_BIG_ARGS:---train-tiles 16 --privileged-critic} --select-on val \
      --no-nan-check $resume >> "$work/train.log" 2>&1
    rc=$?
    tail -n 25 "$work/train.log"
    (cd "$work" && tar czf "$out/big.tar.gz" --exclude='*.pt' train.log run && tar czf "$out/big_ckpt.tar.gz" $(ls run/checkpoints/model_[0-9]*.pt | sort -V | tail -n 1) $(ls run/checkpoints/model_best.pt 2>/dev/null))
    exit $rc
    ;;
  *)
    echo "unknown section $1" >&2
    exit 2
    ;;
esac
