#!/usr/bin/env bash
# gpu_profile.sh: Nsight Compute's view of the fused vehicle kernel, and an A/B timing of package variants, in one
# device call (the warm machine of gpu_parts.sh's staging; PYTHONPATH must hold /tmp/vw/site).
#
#   OUT=... bash benchmarks/gpu_profile.sh VARIANTS_DIR [PRESET] [ENVS]
#
# VARIANTS_DIR holds one folder per variant with the files of vwarp/vehicle/ it replaces (e.g. kernels.py, fused.py) and
# subfolders for other subpackages (terrain/device.py replaces vwarp/terrain/device.py);
# "base" is the working tree's package. Each variant is a copy of vwarp/ with those files over it, in /tmp/variants.
# (The lease records under benchmarks/results/*/variants/ keep each variant as patches against the commit it was
# measured on, NAME.patch for vwarp/vehicle/NAME.py: `git apply` them to a checkout of that commit and copy the files out
# to run them again.)
# 1. every variant steps the same scene 6 control steps (benchmarks/fused_profile.py) and saves its state: the first
#    call compiles its modules (base first, alone; the others side by side), and the states are compared with base's;
# 2. ncu profiles one fused launch of base (cap 128, source line info, --set full) unless NCU=0;
# 3. the variants are timed in turns (ROUNDS rounds, TIME_S seconds each, the register caps CAPS; a variant's file
#    "caps" overrides them), one process per timing; SKIP_TIMING=1 leaves this out.
# DEVICE=cpu for a smoke run. Everything lands in $OUT: card.txt, state_*.npz, states.txt, ncu_*.txt, fused.ncu-rep, timing.jsonl, timing.txt.
set -u
out=${OUT:-/tmp/gpu_profile_out}
vdir=${1:?VARIANTS_DIR}
preset=${2:-hmmwv}
envs=${3:-65536}
rounds=${ROUNDS:-2}
time_s=${TIME_S:-1.5}
caps=${CAPS:-128}
mkdir -p "$out"
repo=$PWD
{ date -u; nvidia-smi -L; nvidia-smi --query-gpu=clocks.max.sm,clocks.sm --format=csv; uname -r; command -v ncu; } > "$out/card.txt" 2>&1
cat "$out/card.txt"
vroot=/tmp/variants
rm -rf "$vroot"
mkdir -p "$vroot/base"
cp -r vwarp "$vroot/base/"
names=base
for d in "$vdir"/*/; do
  [ -d "$d" ] || continue  # (an empty VARIANTS_DIR: the unmatched pattern itself)
  n=$(basename "$d")
  [ "$n" = base ] && continue
  mkdir -p "$vroot/$n"
  cp -r vwarp "$vroot/$n/"
  for f in "$d"*.py; do [ -f "$f" ] && cp "$f" "$vroot/$n/vwarp/vehicle/"; done
  # a subfolder (e.g. terrain/) holds files of that subpackage of vwarp/
  for sub in "$d"*/; do [ -d "$sub" ] && cp "$sub"*.py "$vroot/$n/vwarp/$(basename "$sub")/"; done
  names="$names $n"
done
echo "variants: $names"
run_variant() {  # name cap extra-args...
  local n=$1 cap=$2
  shift 2
  PYTHONPATH="/tmp/vw/site:$vroot/$n" python benchmarks/fused_profile.py --preset "$preset" --envs "$envs" --register-cap "$cap" --device "${DEVICE:-cuda:0}" --json "$@"
}
t0=$(date +%s)
run_variant base 128 --save-state "/tmp/gp_state_base.npz" > "/tmp/gp_warm_base.json" 2> "/tmp/gp_warm_base.err"
echo "base compiled and stepped in $(( $(date +%s) - t0 )) s"
for n in $names; do
  [ "$n" = base ] && continue
  run_variant "$n" 128 --save-state "/tmp/gp_state_$n.npz" > "/tmp/gp_warm_$n.json" 2> "/tmp/gp_warm_$n.err" &
done
wait
echo "variants compiled and stepped at $(( $(date +%s) - t0 )) s"
python - /tmp $names > "$out/states.txt" <<'PY'
import sys
import numpy as np
out, names = sys.argv[1], sys.argv[2:]
ref = np.load(f"{out}/gp_state_base.npz")
for n in names[1:]:
    try:
        s = np.load(f"{out}/gp_state_{n}.npz")
    except OSError as e:
        print(n, "no state:", e)
        continue
    diff = {k: float(np.nanmax(np.abs(s[k].astype(np.float64) - ref[k]))) for k in ref if not np.array_equal(s[k], ref[k])}
    print(n, "identical to base" if not diff else f"differs: max |diff| {diff}")
PY
cat "$out/states.txt"
if [ "${NCU:-1}" = 1 ] && command -v ncu > /dev/null; then
  # launches before the profiled one: the reset's kernels, then fused steps; skip the first fused step
  timeout 300 ncu --clock-control none --kernel-name regex:step_fused --launch-skip 1 --launch-count 1 --set full --import-source yes \
    -f -o "$out/fused" env PYTHONPATH="/tmp/vw/site:$vroot/base" python benchmarks/fused_profile.py --preset "$preset" --envs "$envs" \
    --register-cap 128 --steps 3 --lineinfo > "$out/ncu_run.txt" 2>&1
  echo "ncu exit $? at $(( $(date +%s) - t0 )) s"
  tail -5 "$out/ncu_run.txt"
  if [ -f "$out/fused.ncu-rep" ]; then
    ncu --import "$out/fused.ncu-rep" --page details > "$out/ncu_details.txt" 2>&1
    ncu --import "$out/fused.ncu-rep" --page raw --csv > "$out/ncu_raw.csv" 2>&1
    ncu --import "$out/fused.ncu-rep" --page source --csv --print-source cuda > "$out/ncu_source_cuda.csv" 2>&1 || true
    ncu --import "$out/fused.ncu-rep" --page source --csv --print-source sass > "$out/ncu_source_sass.csv" 2>&1 || true
    grep -i -A40 "Warp State Statistics" "$out/ncu_details.txt" | head -60
  fi
fi
: > "$out/timing.jsonl"
[ "${SKIP_TIMING:-0}" = 1 ] && rounds=0
for r in $(seq "$rounds"); do
  for n in $names; do
    vcaps=$caps
    [ -f "$vdir/$n/caps" ] && vcaps=$(cat "$vdir/$n/caps")
    for cap in ${vcaps//,/ }; do
      run_variant "$n" "$cap" --steps 2 --time "$time_s" 2>> /tmp/gp_timing.err | python -c "import json,sys; d=json.loads(sys.stdin.read()); d.update(variant='$n', round=$r); print(json.dumps(d))" >> "$out/timing.jsonl"
    done
  done
done
python - "$out/timing.jsonl" > "$out/timing.txt" <<'PY'
import json, sys, collections
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
by = collections.defaultdict(list)
for r in rows:
    by[(r["variant"], r["register_cap"])].append(r["env_steps_per_s"])
base = by.get(("base", 128))
for (n, cap), v in by.items():
    rel = f"{sum(v) / len(v) / (sum(base) / len(base)) - 1:+.1%}" if base else ""
    print(f"{n:16s} cap {cap:3d}: " + " / ".join(f"{x / 1e6:.3f}" for x in v) + f" M env-steps/s  {rel}")
PY
cat "$out/timing.txt"
echo "done at $(( $(date +%s) - t0 )) s"
