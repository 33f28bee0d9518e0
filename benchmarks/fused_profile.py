"""One fused-kernel scene for a profiler or an A/B timing of package variants (GPU leases).

    python benchmarks/fused_profile.py [--preset hmmwv] [--envs 65536] [--register-cap 128] [--steps 6]
        [--time SECONDS] [--save-state PATH.npz] [--lineinfo] [--chassis-groups auto|on|off] [--device cuda:0] [--json]

Builds ``gpu_lease.py``'s simulator scene (the "train" terrain, random levels, poses and constant commands, seed 0),
steps it ``--steps`` control steps from the reset (saving the final state with ``--save-state``, so that variants of
the package can be compared bit for bit), then, with ``--time``, times plain launches of the step for about that many
seconds and prints env-steps/s. Under ``ncu --launch-skip`` the first launches are the reset's; the fused kernel's
are named ``step_fused_kernel_*``. ``--lineinfo`` compiles with source line information (``wp.config.lineinfo``), for
a profiler's source view. Which ``vwarp`` is imported follows ``PYTHONPATH`` (this script does not add the
repository to ``sys.path`` when ``vwarp`` is found there already), so one call can time several copies of the package.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="hmmwv")
    ap.add_argument("--envs", type=int, default=65536)
    ap.add_argument("--register-cap", type=int, default=None, help="the fused kernel's register cap (default: the Simulator's)")
    ap.add_argument("--steps", type=int, default=6, help="control steps from the reset before the state is saved")
    ap.add_argument("--time", type=float, default=0.0, help="seconds of timed steps after that (0: none)")
    ap.add_argument("--save-state", default=None)
    ap.add_argument("--lineinfo", action="store_true")
    ap.add_argument("--chassis-groups", choices=("auto", "on", "off"), default="auto", help="Simulator(chassis_groups=): auto = the device's default")
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.envs < 1 or args.steps < 0 or args.time < 0:
        ap.error("--envs must be >= 1, --steps and --time >= 0")
    import numpy as np
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    if args.lineinfo:
        wp.config.lineinfo = True
    wp.init()
    try:
        import vwarp  # noqa: F401  (the copy PYTHONPATH names)
    except ImportError:
        sys.path.insert(0, str(HERE.parent))
    import vwarp

    sys.path.insert(0, str(HERE))
    from gpu_lease import _sim_scene, _timeit, _two_steps

    from vwarp.vehicle import Simulator

    t0 = time.perf_counter()
    model, poses, c = _sim_scene(args.preset, args.envs, device=args.device)
    groups = {"auto": None, "on": True, "off": False}[args.chassis_groups]
    sim = Simulator(model, register_cap=args.register_cap, chassis_groups=groups)
    s0, s1 = model.state(), model.state()
    sim.reset(s0, np.arange(args.envs), poses)
    for k in range(args.steps):
        sim.step(s0, s1, c) if k % 2 == 0 else sim.step(s1, s0, c)
    last = s1 if args.steps % 2 == 1 else s0
    wp.synchronize_device()
    setup_s = time.perf_counter() - t0
    if args.save_state:
        np.savez(args.save_state, **last.numpy())
    res = dict(package=str(Path(vwarp.__file__).parent), preset=args.preset, envs=args.envs, register_cap=sim.register_cap, steps=args.steps, setup_s=setup_s)
    if args.time > 0:
        dt = _timeit(_two_steps(sim, s0, s1, c), min_time=args.time) / 2
        res["env_steps_per_s"] = args.envs / dt
    print(json.dumps(res) if args.json else "\n".join(f"{k}: {v}" for k, v in res.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
