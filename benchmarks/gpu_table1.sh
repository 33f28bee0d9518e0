#!/usr/bin/env bash
# Table I (issue #6) on one GPU within one device call of at most 10 minutes.
#
#   OUT=$OUT bash benchmarks/gpu_table1.sh [ITERATIONS] [NUM_ENVS]     (defaults 30 and 8192)
#
# Run on the lease machine with PYTHONPATH set (benchmarks/gpu_lease.py's header, ../shared/tools/gpu-stage).
# Everything is written under VWARP_WORK (default /tmp/gpu_table1; the runs in its pt/, the warm-up run in pt_warmup/):
# 1. a tiny warm-up run fills Warp's kernel cache (so nine processes do not compile the same modules at once);
# 2. VS, MC and VR x seeds 0 1 2 train as nine `gpu_lease.py --sections paper_table` processes side by side
#    on the one card, each into pt/ (tensorboard files and all checkpoints stay there) and each
#    bringing back only its own run (config, metrics, summary, last checkpoint) to pt_runs/ (afterwards every
#    run in pt/ is collected there again, so that a process stopped by VWARP_TRAIN_S is not missing); each
#    run also gets --max-minutes (VWARP_TRAIN_S less 90 s, at least 1 min), so that it stops itself with its
#    summary and export before the hard cap;
# 3. one `--skip-training` call evaluates all nine runs and the planners and writes the table to pt_all/.
# A device call returns at most 8 files of $OUT, 2 folders down: so with OUT set the work folder is packed
# into $OUT/table1.tgz (~7 MB, the nine checkpoints most of it; not pt/ and pt_warmup/, which hold every checkpoint and
# the tensorboard files), and the table is copied to $OUT/paper_table.md.
# Afterwards, on any machine: tar xzf table1.tgz, then
#   python benchmarks/train_efficiency.py --from-runs pt_runs --concurrent-runs 9 --out <dir>   (the #5 curves; run it
#   in a scratch directory: per-run minutes and throughput there are those of nine runs sharing the card)
# VWARP_PHASES (default "train table") splits the work over device calls on one warm machine (the work folder stays):
#   VWARP_PHASES=train ... (warm-up and the nine runs), then VWARP_PHASES=table ... (the evaluations); each call packs
#   what the work folder holds by then. VWARP_TABLE_S (default 540) caps the table step, so that the packing runs;
#   VWARP_DEADLINE_S (seconds since the script started; default none) shortens the training cap after the warm-up
#   (whose Warp compile on a fresh machine takes minutes) so that collecting and packing still fit in the call.
# VWARP_TRAIN_ARGS adds vwarp.train flags to every run (e.g. "--num-mini-batches 32"; a resumed run must repeat its own).
# VWARP_CHECKPOINT=best makes the table evaluate each run's model_best.pt (train with VWARP_TRAIN_ARGS="--select-on val").
# VWARP_RESUME=1 continues the runs already in the work folder by ITERATIONS more (paper_table.py --resume): a table of
#   ~100 M env-steps per run spread over several training calls (or leases, with the work folder carried back).
# VWARP_TRAIN_S (default 420) caps each training process in seconds, so that the table is still made (from the
# runs' last checkpoints) within the call; VWARP_DEVICE (default cuda:0) and VWARP_PLANNERS (default: all
# five) allow a CPU smoke run (on 2 cores: ~12.5 min of training, ~2.5 min for the table):
#   OUT=/tmp/t1 VWARP_DEVICE=cpu VWARP_PLANNERS=op VWARP_TRAIN_S=900 bash benchmarks/gpu_table1.sh 1 8
set -u
its=${1:-30}
envs=${2:-8192}
work=${VWARP_WORK:-/tmp/gpu_table1}
dev=${VWARP_DEVICE:-cuda:0}
planners=${VWARP_PLANNERS:-op np wmvct mppi lookahead}
train_s=${VWARP_TRAIN_S:-420}
phases=${VWARP_PHASES:-train table}
table_s=${VWARP_TABLE_S:-540}
deadline=${VWARP_DEADLINE_S:-0}
case "$deadline$train_s$table_s" in *[!0-9]*) echo "VWARP_DEADLINE_S, VWARP_TRAIN_S and VWARP_TABLE_S are whole seconds" >&2; exit 2;; esac
# seconds of the call left for a step that needs $2 s of it afterwards, capped at $1 (with no deadline: $1)
cap_by_deadline() { if [ "$deadline" -gt 0 ]; then l=$(( deadline - ($(date +%s) - t0) - $2 )); [ "$l" -lt "$1" ] && { echo "$l"; return; }; fi; echo "$1"; }
resume=""; [ "${VWARP_RESUME:-0}" = 1 ] && resume="--resume"
mkdir -p "$work"
t0=$(date +%s)
case " $phases " in *" train "*)
    python3 -m vwarp.train --device $dev --num-envs 64 --iterations 1 --eval-every 1 --eval-trials 2 --easy-trials 2 \
        --run-dir "$work/pt_warmup" --overwrite --quiet > "$work/warmup.log" 2>&1
    echo "warm-up: rc $? after $(( $(date +%s) - t0 )) s"
    # leave 45 s of the call for collecting and packing (and, with the table in the same call, 120 s for it)
    case " $phases " in *" table "*) after=165;; *) after=45;; esac
    capped=$(cap_by_deadline "$train_s" "$after")
    [ "$capped" != "$train_s" ] && echo "training capped at $capped s by VWARP_DEADLINE_S" && train_s=$capped
    max_min=$(python3 -c "print(max(1.0, ($train_s - 90) / 60.0))")
    if [ -n "$resume" ]; then  # runs carried back in pt_runs/ (a work folder unpacked from table1.tgz) continue from there
        mkdir -p "$work/pt"
        for r in "$work"/pt_runs/*_s[0-9]*; do [ -d "$r" ] && [ ! -d "$work/pt/$(basename "$r")" ] && cp -r "$r" "$work/pt/" && echo "resuming $(basename "$r") from pt_runs/"; done
    fi
    if [ "$train_s" -lt 60 ]; then echo "training skipped: only $train_s s of VWARP_DEADLINE_S left" >&2; else
    for m in VS MC VR; do
        for s in 0 1 2; do
            OUT="$work" VWARP_PT_ARGS="$resume --runs-dir $work/pt --device $dev --num-envs $envs --iterations $its '--train-args=--no-nan-check --max-minutes $max_min ${VWARP_TRAIN_ARGS:-}' --methods $m --seeds $s --planners --out $work/pt_${m}_$s" \
                timeout "$train_s" python3 benchmarks/gpu_lease.py --sections paper_table --out "$work/pt_${m}_$s.json" > "$work/pt_${m}_$s.log" 2>&1 &
        done
    done
    wait
    fi
    echo "training: done after $(( $(date +%s) - t0 )) s"
    # a process stopped by VWARP_TRAIN_S brought nothing back: collect every run's files from the runs directory
    python3 -c "import pathlib, sys; sys.path.insert(0, 'benchmarks'); import gpu_lease as G; [G._bring_back(str(r), '$work/pt_runs/' + r.name) for r in sorted(pathlib.Path('$work/pt').glob('*_s[0-9]*')) if r.is_dir()]" \
        || echo "collecting the runs failed"
;; esac
case " $phases " in *" table "*)
    table_s=$(cap_by_deadline "$table_s" 30)
    [ "$table_s" -lt 30 ] && table_s=30 && echo "the table step gets 30 s: VWARP_DEADLINE_S leaves less" >&2
    runs="$work/pt"; [ -d "$runs" ] || runs="$work/pt_runs"  # a work folder unpacked from table1.tgz has only pt_runs/
    OUT="$work" VWARP_PT_ARGS="--runs-dir $runs --device $dev --skip-training --checkpoint ${VWARP_CHECKPOINT:-latest} --planners $planners --out $work/pt_all" \
        timeout "$table_s" python3 benchmarks/gpu_lease.py --sections paper_table --out "$work/pt_all.json" > "$work/pt_all.log" 2>&1
    echo "table: rc $? after $(( $(date +%s) - t0 )) s"
    cat "$work/pt_all/paper_table.md" 2>/dev/null || tail -n 20 "$work/pt_all.log"
;; esac
if [ -n "${OUT:-}" ]; then
    cp "$work/pt_all/paper_table.md" "$OUT/" 2>/dev/null
    tar czf "$OUT/table1.tgz" -C "$work" --exclude=./pt --exclude=./pt_warmup . && echo "packed: $(du -h "$OUT/table1.tgz" | cut -f1) in $OUT/table1.tgz"
fi
