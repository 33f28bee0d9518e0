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
# Then the controls of lease 18's run, one per lease (~22 min of training each, three calls of lease18.sh big):
#   VWARP_BIG_ARGS="--train-tiles 16 --privileged-critic --seed 1" VWARP_BIG_MINUTES=7 bash benchmarks/lease18.sh big
#   (then VWARP_BIG_RESUME=1 with the same VWARP_BIG_ARGS, twice), or "--privileged-critic" (one map), or "--train-tiles 16".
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
