#!/usr/bin/env bash
# gpu_parts.sh: cut the package archive of ../shared/tools/gpu-stage into carry folders that fit one device call
# beside this working tree.
#
#   ../shared/tools/gpu-stage          # once: downloads and packs the packages (cached in ~/.cache/vwarp-gpu-stage)
#   bash benchmarks/gpu_parts.sh       # .gpu/p0, .gpu/p1, ... sized for the tree as it is now
#
# A device call carries the tracked (and untracked, not ignored) files plus its carry folders, 64 MiB in all.
# gpu-stage cuts 46 MB parts, which stop fitting once the tree passes ~18 MB (benchmarks/results grows with every
# lease); this script measures the tree and cuts parts of (64 MiB - tree - 4 MiB margin), at most 46 MB, so the
# calls are as few as the tree allows. It prints the calls to make, back to back, as gpu-stage does.
# GPU_STAGE_CACHE names another cache folder (default: the only one under ~/.cache/vwarp-gpu-stage).
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
cache=${GPU_STAGE_CACHE:-}
if [ -z "$cache" ]; then
  n=$(find "$HOME/.cache/vwarp-gpu-stage" -mindepth 1 -maxdepth 1 -type d 2>/dev/null | wc -l)
  [ "$n" = 1 ] || { echo "gpu_parts.sh: $n caches under ~/.cache/vwarp-gpu-stage; run ../shared/tools/gpu-stage first, or name one with GPU_STAGE_CACHE" >&2; exit 2; }
  cache=$(find "$HOME/.cache/vwarp-gpu-stage" -mindepth 1 -maxdepth 1 -type d)
fi
[ -f "$cache/done" ] && [ -f "$cache/pkgs.tar.xz" ] || { echo "gpu_parts.sh: $cache holds no finished archive (run ../shared/tools/gpu-stage)" >&2; exit 2; }
# what a call carries of the tree: tracked files and untracked ones git does not ignore
tree=$( { git ls-files -z; git ls-files -z --others --exclude-standard; } | xargs -0 -r stat -c %s 2>/dev/null | awk '{s += $1} END {print s + 0}')
limit=$((64 * 1024 * 1024))
part=$((limit - tree - 4 * 1024 * 1024))
[ "$part" -gt $((46 * 1000 * 1000)) ] && part=$((46 * 1000 * 1000))
[ "$part" -ge $((8 * 1024 * 1024)) ] || { echo "gpu_parts.sh: the tree holds $((tree / 1048576)) MiB; less than 8 MiB is left for a part (prune benchmarks/results?)" >&2; exit 2; }
rm -rf .gpu
scratch=$(mktemp -d)
split -b "$part" -d "$cache/pkgs.tar.xz" "$scratch/part"
n=0
for p in "$scratch"/part*; do mkdir -p ".gpu/p$n"; mv "$p" ".gpu/p$n/"; n=$((n + 1)); done
rmdir "$scratch"
last=$((n - 1))
cat > ".gpu/p$last/unpack.sh" <<'UNPACK'
set -e
cd /tmp/vw
[ -d site ] || { cat part* | xz -d | tar xf -; }
echo "gpu-stage: packages unpacked in /tmp/vw/site"
UNPACK
grep -qx '/.gpu/' .git/info/exclude 2>/dev/null || echo '/.gpu/' >> .git/info/exclude
echo "tree $((tree / 1048576)) MiB; $n parts of at most $((part / 1048576)) MiB"
du -sh .gpu/*
echo
echo "Make these $n device calls back to back:"
for i in $(seq 0 $((last - 1))); do
  echo "  carry [\".gpu/p$i\"]   command: mkdir -p /tmp/vw && cp .gpu/p$i/* /tmp/vw/ && nvidia-smi -L"
done
echo "  carry [\".gpu/p$last\"]   command: mkdir -p /tmp/vw && cp .gpu/p$last/* /tmp/vw/ && sh /tmp/vw/unpack.sh && export PYTHONPATH=/tmp/vw/site:\$PWD && <your benchmark>"
