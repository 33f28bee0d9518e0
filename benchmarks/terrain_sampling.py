"""Throughput of terrain queries on a Warp device.

Measures ``sample_height_kernel`` (height + normal + friction per query) and a height-only kernel on the
named training terrain, at random points over the map and random levels. Kernels are compiled and run
once before timing (warm-up excluded); every timed block ends with a device synchronisation.

Usage::

    python benchmarks/terrain_sampling.py [--device cpu|cuda:0] [--points N] [--repeat R] [--preset v4w|hmmwv]

Prints one JSON object on stdout, e.g.
``{"device": "cpu", "points": 1000000, "repeat": 10, "queries_per_s": ..., "height_only_queries_per_s": ...}``.
``queries_per_s`` counts height+normal(+friction) queries per second.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

wp.config.log_level = wp.LOG_WARNING  # keep stdout pure JSON (warp 1.19 has no config.quiet)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vwarp.terrain import TerrainData, named_terrain, terrain_height  # noqa: E402
from vwarp.terrain.device import sample_height_kernel  # noqa: E402


@wp.kernel
def height_only_kernel(
    t: TerrainData,
    weights: wp.array(dtype=wp.float32),
    xs: wp.array(dtype=wp.float32),
    ys: wp.array(dtype=wp.float32),
    out_h: wp.array(dtype=wp.float32),
):
    """Height (m) at points ``(xs[k], ys[k])`` (m) on level weight ``weights[k]``."""
    k = wp.tid()
    out_h[k] = terrain_height(t, weights[k], xs[k], ys[k])


def _time(launch, device, repeat: int) -> float:
    """Seconds per call of ``launch()``, averaged over ``repeat`` calls after one untimed warm-up."""
    launch()
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for _ in range(repeat):
        launch()
    wp.synchronize_device(device)
    return (time.perf_counter() - t0) / repeat


def run(device: str = "cpu", points: int = 1_000_000, repeat: int = 10, preset: str = "v4w", seed: int = 0) -> dict:
    """Benchmark terrain queries; returns a dict with ``queries_per_s`` (height+normal+friction per second)."""
    if points < 1 or repeat < 1:
        raise ValueError("points and repeat must be >= 1")
    wp.init()
    dev = wp.get_device(device)
    ts = named_terrain("train", preset, device=dev)
    rng = np.random.default_rng(seed)
    xs = rng.uniform(-ts.size_x / 2, ts.size_x / 2, points).astype(np.float32)
    ys = rng.uniform(-ts.size_y / 2, ts.size_y / 2, points).astype(np.float32)
    ws = ts.level_weight(rng.integers(0, ts.num_levels, points)).astype(np.float32)
    w_d, x_d, y_d = (wp.array(a, dtype=wp.float32, device=dev) for a in (ws, xs, ys))
    out_h = wp.zeros(points, dtype=wp.float32, device=dev)
    out_n = wp.zeros(points, dtype=wp.vec3, device=dev)
    out_mu = wp.zeros(points, dtype=wp.float32, device=dev)

    def full():
        wp.launch(sample_height_kernel, dim=points, inputs=[ts.data, w_d, x_d, y_d], outputs=[out_h, out_n, out_mu], device=dev)

    def height_only():
        wp.launch(height_only_kernel, dim=points, inputs=[ts.data, w_d, x_d, y_d], outputs=[out_h], device=dev)

    t_full = _time(full, dev, repeat)
    t_h = _time(height_only, dev, repeat)
    return {
        "device": str(dev),
        "device_name": dev.name,
        "points": points,
        "repeat": repeat,
        "preset": preset,
        "grid": list(ts.flat_map.shape),
        "queries_per_s": points / t_full,
        "height_only_queries_per_s": points / t_h,
        "seconds_per_launch": t_full,
        "height_only_seconds_per_launch": t_h,
        "warp_version": wp.config.version,
        "host": platform.processor() or platform.machine(),
    }


def main(argv=None) -> None:
    """Command-line entry point: parse arguments, run the benchmark, print its JSON on stdout."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", help="Warp device, e.g. cpu or cuda:0")
    ap.add_argument("--points", type=int, default=1_000_000, help="query points per launch")
    ap.add_argument("--repeat", type=int, default=10, help="timed launches (after one warm-up)")
    ap.add_argument("--preset", default="v4w", choices=["v4w", "hmmwv"], help="terrain scale")
    args = ap.parse_args(argv)
    print(json.dumps(run(args.device, args.points, args.repeat, args.preset)))


if __name__ == "__main__":
    main()
