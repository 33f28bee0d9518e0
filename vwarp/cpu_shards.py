"""Host-side helper: spread a batched Warp kernel over several CPU cores.

Warp runs a CPU kernel on one thread, one env after another, and releases the GIL while it runs. So a
batch of ``n`` envs can be cut into contiguous *shards* ``[lo, hi)``, each launched with array views of
its rows from its own Python thread: every env still runs the same code on the same inputs, so the
results are bit for bit those of one launch over all envs (tested), only the wall time changes.

Used by :class:`vwarp.vehicle.Simulator` (the fused step) and :class:`vwarp.env.patch.PatchSampler`
(the patch cutter) when they are given ``cpu_threads > 1``; on CUDA they never shard.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import warp as wp

_POOLS: dict[int, ThreadPoolExecutor] = {}


def default_cpu_threads() -> int:
    """Threads a CPU env uses for its Warp kernels by default: torch's intra-op thread count (what the
    encoder uses between the Warp launches), at most the cores this process may run on."""
    import torch

    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(int(torch.get_num_threads()), cores))


def check_cpu_threads(cpu_threads) -> int:
    """``cpu_threads`` as an int >= 1, or a ValueError naming the bad value."""
    if isinstance(cpu_threads, bool) or not isinstance(cpu_threads, int) or cpu_threads < 1:
        raise ValueError(f"cpu_threads must be an integer >= 1, got {cpu_threads!r}")
    return cpu_threads


def shard_ranges(n: int, shards: int) -> list[tuple[int, int]]:
    """``shards`` contiguous ranges ``(lo, hi)`` covering ``0..n`` with sizes differing by at most one
    (fewer when ``n < shards``; none when ``n == 0``)."""
    shards = max(1, min(int(shards), int(n)))
    if n <= 0:
        return []
    base, extra = divmod(int(n), shards)
    out, lo = [], 0
    for k in range(shards):
        hi = lo + base + (1 if k < extra else 0)
        out.append((lo, hi))
        lo = hi
    return out


def slice_struct(struct, lo: int, hi: int):
    """A new instance of ``struct``'s Warp struct type whose array fields are views of rows ``lo:hi`` of
    ``struct``'s (no copy; fields that are not arrays keep their defaults)."""
    out = type(struct)()
    for name, value in vars(struct).items():
        if not name.startswith("_") and isinstance(value, wp.array):
            setattr(out, name, value[lo:hi])
    return out


class ShardLauncher:
    """Runs ``fn(shard)`` for every shard of one kernel launch site: the first call in turn in the calling
    thread (a kernel's first launch loads its module; two threads must not race to load it), every later
    call with :func:`run_sharded`."""

    def __init__(self):
        self.loaded = False

    def __call__(self, fn, shards: list) -> None:
        if self.loaded:
            run_sharded(fn, shards)
            return
        for shard in shards:
            fn(shard)
        self.loaded = True


def run_sharded(fn, shards: list) -> None:
    """Call ``fn(shard)`` for every shard: the first in the calling thread, the others on a shared pool
    of threads. Returns when all are done; re-raises the first exception of any."""
    if len(shards) <= 1:
        for s in shards:
            fn(s)
        return
    pool = _POOLS.get(len(shards) - 1)
    if pool is None:
        pool = _POOLS[len(shards) - 1] = ThreadPoolExecutor(max_workers=len(shards) - 1, thread_name_prefix="vwarp-cpu-shard")
    futures = [pool.submit(fn, s) for s in shards[1:]]
    try:
        fn(shards[0])
    finally:
        errors = [f.exception() for f in futures]  # waits for every shard, even if the first failed
    for e in errors:
        if e is not None:
            raise e


def sharding_applies(device, cpu_threads: int, n: int) -> bool:
    """Whether a launch over ``n`` envs on ``device`` is cut into shards: a CPU device, more than one
    thread and at least two envs."""
    return cpu_threads > 1 and n >= 2 and wp.get_device(device).is_cpu
