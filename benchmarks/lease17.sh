#!/usr/bin/env bash
# lease17.sh: the measurements of GPU lease 17 (session 29), one section per device call on the warm machine of
# gpu_parts.sh's staging (PYTHONPATH must hold /tmp/vw/site). Results land in $OUT.
#
#   bash benchmarks/lease17.sh sim        # the package's step: sim_throughput.py at 65,536 / 262,144 / 1,048,576 envs
#   bash benchmarks/lease17.sh sim_base   # the same for 82b253f's vehicle and terrain files (base82/, carried for the lease)
#   bash benchmarks/lease17.sh validate   # python -m vwarp.validate on cuda:0 (all checks but determinism and gradient:
#                                         # the first is specified on the CPU, the second runs the differentiable module)
#   bash benchmarks/lease17.sh profile    # ncu of the package's fused launch, and its register caps 0 / 96 / 128 timed
#   bash benchmarks/lease17.sh train      # train_throughput.py (tuned) at 16,384 and 65,536 envs
set -u
out=${OUT:?OUT}
mkdir -p "$out"
case "${1:?section}" in
  sim) bash benchmarks/lease16.sh sim ;;
  sim_base)
    # the package at 82b253f (lease 16's base): this tree with base82/'s files (vwarp/vehicle, vwarp/terrain) over it
    rm -rf /tmp/b82 && mkdir -p /tmp/b82 && cp -r vwarp /tmp/b82/ && cp base82/vehicle/*.py /tmp/b82/vwarp/vehicle/ && cp base82/terrain/*.py /tmp/b82/vwarp/terrain/
    bash benchmarks/lease16.sh sim /tmp/b82
    ;;
  validate)
    python -m vwarp.validate --device cuda:0 --json \
      --checks rest_sag,speed_tracking,turn_radius,braking_distance,friction_slope,tip_over,step_climb,high_centre,no_nan,batch_independence \
      > "$out/validate_cuda.json" 2> "$out/validate_cuda.err"
    echo "validate exit $?"
    python -c "import json,sys; [print(r['name'], r['expected'], r['measured'], r['passed']) for r in json.load(open(sys.argv[1]))]" "$out/validate_cuda.json" || tail -5 "$out/validate_cuda.err"
    ;;
  profile)
    mkdir -p /tmp/no_variants
    OUT=$out NCU=1 CAPS=128,0,96 ROUNDS=2 TIME_S=1.5 bash benchmarks/gpu_profile.sh /tmp/no_variants hmmwv 65536 2>&1 | grep -v "^Module\|^Warp\|^   "
    # a call brings back at most 8 files: the report itself and the CUDA-source view stay on the machine
    rm -f "$out/fused.ncu-rep" "$out/ncu_source_cuda.csv"
    ;;
  train)
    python benchmarks/train_throughput.py --device cuda:0 --envs 16384,65536 --variants tuned --iterations 3 --out "$out/train_throughput.json" 2> "$out/train_throughput.err" | tail -30
    ;;
  *)
    echo "unknown section $1" >&2
    exit 2
    ;;
esac
