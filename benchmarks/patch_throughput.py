"""Throughput of the observation's patch cutter (:class:`vwarp.env.patch.PatchSampler`): 64 x 64 heading-aligned
elevation patches per second, at random poses and levels of the named training terrain.

    python benchmarks/patch_throughput.py [--device cpu|cuda:0] [--preset hmmwv] [--envs 1024,65536] [--min-time 2]
        [--orders auto,rows,columns] [--json]

Per env count, normalisation (``minmax``, the paper's; ``relative``) and loop order of the cutter's threads (``auto``:
the package's choice, columns on a GPU and rows on the CPU; ``rows``; ``columns``) the sampler cuts one patch per env per call;
one warm-up call, then calls until ``--min-time`` seconds have passed, the device synchronised before the clock
stops. ``checksum`` (the sum of the patches of the last call, float64) tells whether two builds cut the same patches.
JSON: ``{"device", "preset", "results": [{envs, normalisation, order, patches_per_s, checksum}]}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


ORDERS = {"auto": None, "rows": False, "columns": True}


def measure(device: str, preset: str, envs: int, normalisation: str, min_time: float, order: str = "auto") -> dict:
    """Patches per second of one :class:`PatchSampler` of ``envs`` robots at fixed random poses (seed 0)."""
    import numpy as np
    import warp as wp

    from vwarp.env.patch import PatchSampler
    from vwarp.terrain import named_terrain

    terrain = named_terrain("train", preset, device=device)
    rng = np.random.default_rng(0)
    half = 0.45 * min(terrain.size_x, terrain.size_y)
    pose = [rng.uniform(-half, half, envs), rng.uniform(-half, half, envs), rng.uniform(-np.pi, np.pi, envs), rng.integers(0, terrain.num_levels, envs) / (terrain.num_levels - 1)]
    x, y, yaw, w = (wp.array(a.astype(np.float32), device=device) for a in pose)
    sampler = PatchSampler(terrain, envs, size=preset, normalisation=normalisation)
    sampler.by_column = ORDERS[order]
    sampler(x, y, yaw, w)
    wp.synchronize_device(device)
    n, t0 = 0, time.perf_counter()
    while n < 3 or time.perf_counter() - t0 < min_time:
        sampler(x, y, yaw, w)
        n += 1
    wp.synchronize_device(device)
    rate = envs * n / (time.perf_counter() - t0)
    return dict(envs=envs, normalisation=normalisation, order=order, patches_per_s=rate, checksum=float(sampler.out.numpy().astype(np.float64).sum()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu", help="Warp device: cpu, cuda:0")
    ap.add_argument("--preset", default="hmmwv", choices=("hmmwv", "v4w"))
    ap.add_argument("--envs", default=None, help="comma-separated env counts (default 1024 on the CPU, 16384,65536 on CUDA)")
    ap.add_argument("--min-time", type=float, default=2.0, help="seconds of calls per measurement (default 2)")
    ap.add_argument("--orders", default="auto", help="comma-separated loop orders: auto, rows, columns (default auto)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = ap.parse_args(argv)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # stdout holds the JSON only
    wp.config.quiet = True
    wp.init()
    device = args.device
    try:
        wp.get_device(device)
    except Exception as e:  # an unknown or absent device: say so, no traceback
        ap.error(f"--device {device!r}: {e}")
    try:
        envs = [int(v) for v in (args.envs or ("16384,65536" if device.startswith("cuda") else "1024")).split(",")]
    except ValueError:
        ap.error(f"--envs takes comma-separated integers, got {args.envs!r}")
    if any(n < 1 for n in envs) or not args.min_time > 0:
        ap.error("--envs must be positive and --min-time above 0")
    orders = [o.strip() for o in args.orders.split(",") if o.strip()]
    if not orders or any(o not in ORDERS for o in orders):
        ap.error(f"--orders takes a comma-separated list of {', '.join(ORDERS)}, got {args.orders!r}")
    rows = [measure(device, args.preset, n, mode, args.min_time, o) for n in envs for mode in ("minmax", "relative") for o in orders]
    res = dict(device=device, preset=args.preset, results=rows)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"patch cutter, {args.preset} on {device}")
        print(f"{'envs':>8} {'normalisation':>14} {'order':>8} {'patches/s':>14} {'checksum':>18}")
        for r in rows:
            print(f"{r['envs']:>8} {r['normalisation']:>14} {r['order']:>8} {r['patches_per_s']:>14,.0f} {r['checksum']:>18.6f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
