#!/usr/bin/env bash
# lease19.sh: measurements prepared in session 30 for the next GPU lease (not run: the session's device time went to
# lease 18's billion-env-step run). Device sections run on the warm machine of gpu_parts.sh's staging (PYTHONPATH must
# hold /tmp/vw/site); results land in $OUT.
#
#   bash benchmarks/lease19.sh patch   # the patch cutter's threads per patch column (the GPU default since session 30)
#                                      # against per row (before), patch_throughput.py --orders auto,rows twice (the
#                                      # checksums must agree), then train_throughput.py tuned / tuned_patch_rows at 65,536
#                                      # envs for the phases (env_patch)
#
# Why: the cutter is 17 % of a training iteration (lease 17). Per row, a warp's 32 threads stored 32 pixels 256 B apart at
# every step of their loops (32 memory sectors per store); per column they store 32 neighbouring pixels of a row. The
# patches are bit-identical and the CPU keeps rows (columns were 4-9 % slower there); the GPU effect is what this measures.
#
# Then the controls of lease 18's run (65,536 envs, --train-tiles 16 --privileged-critic, 1.08 B env-steps alone on the
# card), side by side on the card at the same env count, so that each reaches ~0.4-0.5 B env-steps in three calls, to be
# read against lease 18's curve at the same env-steps (its test evaluations averaged ~20/50 from 0.23 B on):
#   VWARP_SWEEP_MINUTES=7.5 VWARP_SWEEP_ENVS=65536 VWARP_SWEEP_EVAL=0 VWARP_SWEEP_ARGS="--select-on val --no-nan-check" \
#     OUT=$OUT bash benchmarks/gpu_sweep.sh "t16pc_s1:--train-tiles 16 --privileged-critic --seed 1" \
#     "pc_map:--privileged-critic" "t16:--train-tiles 16"
#   then twice more with VWARP_SWEEP_RESUME=1 (the last with VWARP_SWEEP_EVAL=1); evaluate the checkpoints on the CPU
#   with benchmarks/results/h200_lease18/eval_cpu/evalmany.sh (ten draws of test and val against OP).
set -u
case "${1:?section}" in
  patch)
    out=${OUT:?OUT}
    mkdir -p "$out"
    for round in 1 2; do
      python benchmarks/patch_throughput.py --device cuda:0 --envs 16384,65536 --orders auto,rows --json 2>/dev/null > "$out/patch_$round.json"
      python -c "import json,sys; d=json.load(open(sys.argv[1])); print([(r['envs'], r['normalisation'], r['order'], round(r['patches_per_s']), r['checksum']) for r in d['results']])" "$out/patch_$round.json"
    done
    python benchmarks/train_throughput.py --device cuda:0 --envs 65536 --variants tuned,tuned_patch_rows --iterations 3 \
      --out "$out/train_throughput.json" 2> "$out/train_throughput.err" | tail -12
    ;;
  *)
    echo "unknown section $1" >&2
    exit 2
    ;;
esac
