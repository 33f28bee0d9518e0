"""Full environment throughput: TerrainNavEnv.step (simulator, reward, resets, 64 x 64 patch, SWAE latent).

    python benchmarks/env_throughput.py [--device cpu|cuda:0] [--preset hmmwv] [--envs 64,256] [--min-time 3] [--height-scan-obs] [--json]

One env-step = one 0.1 s control step of one env, observations included. Also times the same env
without the encoder (``encoder=False``) to show the encoder's share. Random actions, automatic resets
on; warm-up excluded; ``--height-scan-obs``: the env also computes its height-scan group (``vwarp.train --height-scan-obs``); device synchronised before the clock stops. JSON has ``device``, ``preset`` and
``results`` (list of ``{envs, env_steps_per_s, env_steps_per_s_without_encoder}``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def measure(device: str, preset: str, envs: int, min_time: float, encoder=None, height_scan_obs: bool = False) -> float:
    """Env-steps per second of ``TerrainNavEnv(envs, preset).step`` with random actions."""
    import torch
    import warp as wp

    from vwarp.env.nav_env import TerrainNavEnv

    env = TerrainNavEnv(envs, preset=preset, device=device, encoder=encoder, validate_actions=False, height_scan_obs=height_scan_obs)
    g = torch.Generator(device=env.device).manual_seed(0)
    a = torch.rand(envs, 2, generator=g, device=env.device) * 2 - 1
    env.step(a)
    wp.synchronize_device()
    n, t0 = 0, time.perf_counter()
    while n < 3 or time.perf_counter() - t0 < min_time:
        env.step(a)
        n += 1
    wp.synchronize_device()
    return envs * n / (time.perf_counter() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--preset", default="hmmwv", choices=["hmmwv", "v4w"])
    ap.add_argument("--envs", default="64,256")
    ap.add_argument("--min-time", type=float, default=3.0)
    ap.add_argument("--height-scan-obs", action="store_true", help="time the env with its height-scan group on")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    wp.init()
    rows = []
    for n in [int(x) for x in args.envs.split(",")]:
        full = measure(args.device, args.preset, n, args.min_time, height_scan_obs=args.height_scan_obs)
        bare = measure(args.device, args.preset, n, args.min_time, encoder=False, height_scan_obs=args.height_scan_obs)
        rows.append(dict(envs=n, env_steps_per_s=full, env_steps_per_s_without_encoder=bare))
        print(f"{args.preset} {n} envs: {full:,.0f} env-steps/s with the SWAE encoder, {bare:,.0f} without", file=sys.stderr, flush=True)
    out = dict(device=args.device, torch_threads=torch.get_num_threads(), preset=args.preset, height_scan_obs=args.height_scan_obs, results=rows)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{'envs':>8} {'env-steps/s':>14} {'without encoder':>16}")
        for r in rows:
            print(f"{r['envs']:>8} {r['env_steps_per_s']:>14,.0f} {r['env_steps_per_s_without_encoder']:>16,.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
