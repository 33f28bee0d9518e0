#!/usr/bin/env bash
# gpu_sweep.sh: train several variants of `python -m vwarp.train` side by side on one GPU, then re-evaluate each final
# policy on the test terrain (50 trials) and pack what matters into $OUT/sweep.tar.gz (one file: a device call brings
# back at most 8).
#
#   VWARP_SWEEP_MINUTES=6.5 VWARP_SWEEP_ENVS=4096 bash benchmarks/gpu_sweep.sh "base:" "stuck3:--stuck-end 3" ...
#
# Each argument is NAME:FLAGS (FLAGS appended to the common command line: hmmwv, VS, seed 0, evaluation every 10
# iterations). The runs share the card and its CPU cores, so compare their env-steps, not their minutes. Per run the
# archive holds config.json, metrics.csv, summary.json, the latest checkpoint, the training log and (unless
# VWARP_SWEEP_EVAL=0) the evaluation's JSON (test terrain, start/goal seed 12345).
#
# A flag in FLAGS overrides the common one of the same name (argparse keeps the last), e.g. "b1s1:--vs-beta 1 --seed 1".
# VWARP_SWEEP_ARGS adds flags to every run (before FLAGS). VWARP_SWEEP_RESUME=1 continues the runs already in the work folder (/tmp/vwarp_sweep, i.e. the same warm machine)
# by another VWARP_SWEEP_MINUTES, with the same arguments; VWARP_SWEEP_EVAL=0 skips the evaluation (then only the
# training is packed: e.g. a first call that trains, a second that resumes and evaluates).
set -u
out=${OUT:-/tmp}
minutes=${VWARP_SWEEP_MINUTES:-6.5}
envs=${VWARP_SWEEP_ENVS:-4096}
seed=${VWARP_SWEEP_SEED:-0}
device=${VWARP_SWEEP_DEVICE:-cuda:0}
work=/tmp/vwarp_sweep
resume=""
if [ "${VWARP_SWEEP_RESUME:-0}" = 1 ]; then
  resume="--resume"
  [ -d "$work" ] || { echo "gpu_sweep.sh: VWARP_SWEEP_RESUME=1 but $work holds no runs (a fresh machine?)" >&2; exit 3; }
  rm -f "$work"/*.eval.json "$work"/*.eval.txt  # an earlier call's evaluations scored older checkpoints
else
  rm -rf "$work" && mkdir -p "$work"
fi
pids=()
for spec in "$@"; do
  case "$spec" in *:*) ;; *) echo "gpu_sweep.sh: '$spec' is not NAME:FLAGS (give 'name:' for no flags)" >&2; exit 2 ;; esac
done
for spec in "$@"; do
  name=${spec%%:*}
  flags=${spec#*:}
  # shellcheck disable=SC2086
  python -m vwarp.train --preset hmmwv --sampler vs --seed "$seed" --num-envs "$envs" --max-minutes "$minutes" --eval-every 10 \
    --device "$device" --quiet --run-dir "$work/$name" $resume ${VWARP_SWEEP_ARGS:-} $flags >> "$work/$name.log" 2>&1 &
  pids+=($!)
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
for spec in "$@"; do
  [ "${VWARP_SWEEP_EVAL:-1}" = 0 ] && break
  name=${spec%%:*}
  python -m vwarp.evaluate --policy "$work/$name" --terrain test --trials ${VWARP_SWEEP_TRIALS:-50} --device "$device" --json "$work/$name.eval.json" > "$work/$name.eval.txt" 2>&1 || status=1
  echo "== $name"; tail -n 4 "$work/$name.eval.txt"
  python - "$work/$name" <<'EOF'
import json, sys
from pathlib import Path
run = Path(sys.argv[1])
try:
    s = json.loads((run / "summary.json").read_text())
    print(f"   iterations {s.get('iterations')}, env-steps {s.get('env_steps')}, easy {json.dumps(s.get('easy'))[:200]}")
except (OSError, ValueError) as e:
    print(f"   no summary: {e}")
EOF
done
keep=()
for spec in "$@"; do
  name=${spec%%:*}
  ck=$(ls -v "$work/$name"/checkpoints/model_[0-9]*.pt 2>/dev/null | tail -n 1)  # the latest iteration
  keep+=("$name.log" "$name/config.json" "$name/metrics.csv" "$name/summary.json")
  [ -f "$work/$name.eval.json" ] && keep+=("$name.eval.json" "$name.eval.txt")
  [ -n "$ck" ] && keep+=("${ck#"$work"/}")
  [ -f "$work/$name/selection.csv" ] && keep+=("$name/selection.csv" "$name/checkpoints/model_best.pt")  # --select-on
done
(cd "$work" && tar czf "$out/sweep.tar.gz" --ignore-failed-read "${keep[@]}" 2>/dev/null)
exit $status
