#!/usr/bin/env bash
# lease16.sh: the measurements of GPU lease 16 (session 29), one section per device call on the warm machine of
# gpu_parts.sh's staging (PYTHONPATH must hold /tmp/vw/site). Results land in $OUT.
#
#   bash benchmarks/lease16.sh sim        # the package's step: sim_throughput.py at 65,536 / 262,144 / 1,048,576 envs
#   bash benchmarks/lease16.sh check      # fastmath_check.py: the CUDA fused step (fast math) against the CPU's
#   bash benchmarks/lease16.sh variants   # gpu_profile.sh over lease16/'s variants (states, ncu of base, timings)
#   bash benchmarks/lease16.sh sim ROOT   # sim_throughput.py of the package copy in ROOT (e.g. /tmp/variants/NAME)
set -u
out=${OUT:?OUT}
mkdir -p "$out"
case "${1:?section}" in
  sim)
    root=${2:-$PWD}
    tag=$(basename "$root")
    [ -d "$root/benchmarks" ] || cp -r benchmarks "$root/"
    for preset in hmmwv v4w; do
      (cd "$root" && PYTHONPATH="/tmp/vw/site:$root" python benchmarks/sim_throughput.py --device cuda --envs 65536,262144,1048576 \
        --preset "$preset" --no-mujoco --no-graph --min-time 2 --json) > "$out/sim_${tag}_$preset.json" 2> "$out/sim_${tag}_$preset.err"
      python -c "import json,sys; d=json.load(open(sys.argv[1])); print(sys.argv[2], d['device'], [(r['envs'], round(r['env_steps_per_s'])) for r in d['results']])" \
        "$out/sim_${tag}_$preset.json" "$tag/$preset" || tail -5 "$out/sim_${tag}_$preset.err"
    done
    ;;
  check)
    python benchmarks/fastmath_check.py --device cuda:0 --envs 4096 --steps 10 --json "$out/fastmath_check.json"
    ;;
  variants)
    OUT=$out NCU=${NCU:-1} ROUNDS=${ROUNDS:-3} TIME_S=${TIME_S:-1.5} bash benchmarks/gpu_profile.sh lease16 hmmwv 65536
    # keep the variant copies' package trees for a later `sim` call on the same machine
    ;;
  *)
    echo "unknown section $1" >&2
    exit 2
    ;;
esac
