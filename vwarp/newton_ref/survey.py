"""Which Newton solvers can step the vwarp vehicle: ``python -m vwarp.newton_ref.survey [--device cpu]``.

For each solver: build ``--envs`` vehicles on flat ground, settle 1 s at zero command, drive 2 s at
0.6 x top speed; print whether the state stayed finite, the settled CG height (expected: the preset's
``cg_height``), the final forward speed and yaw drift, and the control steps per second (one control
step = 0.1 s). The results of a run on the project's 2-core CPU are in the package docstring.
"""

from __future__ import annotations

import argparse
import json
import time
import traceback

import numpy as np
import warp as wp

from ..terrain import flat
from ..vehicle import vehicle_preset
from .vehicle import SOLVERS, NewtonVehicleSim


def survey_one(solver: str, preset: str = "v4w", device="cpu", envs: int = 1) -> dict:
    """Run the settle-and-drive scenario with one solver; returns a dict of results (or the error)."""
    p = vehicle_preset(preset)
    L = 24 * p.wheelbase
    m = flat(L, L, 121, 121)
    out = dict(solver=solver, preset=preset, envs=envs)
    try:
        t0 = time.perf_counter()
        sim = NewtonVehicleSim(p, m, envs, device, solver=solver)
        out["build_s"] = time.perf_counter() - t0
        sim.reset(np.arange(envs), np.tile([-6 * p.wheelbase, 0.0, 0.0], (envs, 1)))
        t0 = time.perf_counter()
        for _ in range(10):
            sim.step(0.0, 0.0)
        out["settled_z"] = float(sim.position()[0, 2])
        target = 0.6 * p.max_speed
        for _ in range(20):
            sim.step(target, 0.0)
        dt = time.perf_counter() - t0
        v = sim.body_velocity()[0]
        pos = sim.position()
        out.update(
            finite=bool(np.all(np.isfinite(pos))),
            expected_z=p.cg_height,
            speed=float(v[0]),
            target_speed=target,
            yaw_deg=float(np.degrees(sim.rpy()[0, 2])),
            env_steps_per_s=30 * envs / dt,
        )
    except Exception as e:  # noqa: BLE001 - a survey reports every failure
        out.update(finite=False, error=f"{type(e).__name__}: {e}", trace=traceback.format_exc(limit=3))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vwarp.newton_ref.survey", description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--preset", default="v4w", choices=["v4w", "hmmwv"])
    ap.add_argument("--envs", type=int, default=1)
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    res = [survey_one(s, args.preset, args.device, args.envs) for s in args.solvers.split(",")]
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for r in res:
            if "error" in r:
                print(f"{r['solver']:<14} FAILED {r['error']}")
            else:
                print(
                    f"{r['solver']:<14} finite={r['finite']!s:<5} z={r['settled_z']:.4f} (exp {r['expected_z']:.3f})  "
                    f"v={r['speed']:.3f} (cmd {r['target_speed']:.2f})  yaw={r['yaw_deg']:.2f} deg  {r['env_steps_per_s']:.1f} env-steps/s"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
