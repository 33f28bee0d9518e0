"""How far the CUDA fused step (fast math) drifts from the CPU's IEEE step: the card-side counterpart of
``tests/test_vehicle.py::test_fused_and_per_substep_paths_agree`` (which runs on the CPU, where the fused kernel and the
differentiable per-substep kernels agree).

The fused module is compiled with fast math on CUDA only (``vwarp.vehicle.fused.FUSED_MODULE_OPTIONS``); the CPU build
keeps IEEE arithmetic and matches the per-substep path. So comparing the CUDA fused step with the CPU fused step from
the same start and the same commands measures exactly what fast math changes.

* ``test_scene``: the test's scene (v4w, 3 envs on levels 30-90 of the training map, 8 control steps of random
  commands, seed 1), held to the test's tolerance (``rtol=1e-4, atol=1e-5`` on every state field).
* ``batch``: per preset, ``--envs`` envs on random levels, poses and commands (``gpu_lease.py``'s scene), ``--steps``
  control steps; the spread of the position difference (m) over the envs. Contacts on rocks amplify any difference
  (a float-level change of the summation order moves single cars by millimetres within 1 s), so this reports the
  spread rather than holding it to a tolerance.

    python benchmarks/fastmath_check.py [--device cuda:0] [--envs 4096] [--steps 10] [--json PATH]

Exits 1 when the test scene exceeds the test's tolerance.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _test_scene(device):
    import numpy as np

    from vwarp.terrain import named_terrain
    from vwarp.vehicle import Model, Simulator, vehicle_preset

    p = vehicle_preset("v4w")
    ts = named_terrain("train", "v4w", device=device)
    model = Model(p, ts, 3, device=device)
    model.set_levels(np.linspace(30, 90, 3).astype(int))
    sim = Simulator(model)
    poses = np.array([[-1.0, 0.0, 0.0], [-0.5, 0.2, 0.5], [0.0, -0.2, -0.4]])
    a0, a1 = model.state(), model.state()
    sim.reset(a0, np.arange(3), poses)
    c = model.control()
    rng = np.random.default_rng(1)
    for _ in range(8):
        c.assign_random(rng, p)
        sim.step(a0, a1, c)
        a0, a1 = a1, a0
    return a0.numpy()


def _batch(preset, n, steps, device):
    import numpy as np

    sys.path.insert(0, str(HERE))
    from gpu_lease import _sim_scene

    from vwarp.vehicle import Simulator

    model, poses, c = _sim_scene(preset, n, device=device)
    sim = Simulator(model)
    s0, s1 = model.state(), model.state()
    sim.reset(s0, np.arange(n), poses)
    for _ in range(steps):
        sim.step(s0, s1, c)
        s0, s1 = s1, s0
    return s0.numpy()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--json", default=None, help="write the results to this file")
    args = ap.parse_args(argv)
    import numpy as np
    import warp as wp

    wp.config.quiet = True
    wp.init()
    try:
        import vwarp  # noqa: F401  (the copy PYTHONPATH names)
    except ImportError:
        sys.path.insert(0, str(HERE.parent))
    from vwarp.vehicle import fused

    out = {"device": str(wp.get_device(args.device)), "name": wp.get_device(args.device).name, "fused_module_options": fused.FUSED_MODULE_OPTIONS}
    card, ref = _test_scene(args.device), _test_scene("cpu")
    rows, ok = {}, True
    for k in ref:
        close = bool(np.allclose(card[k], ref[k], rtol=1e-4, atol=1e-5))
        ok &= close
        rows[k] = {"max_abs_diff": float(np.max(np.abs(card[k].astype(np.float64) - ref[k]))), "within_test_tolerance": close}
    out["test_scene"] = {"passed": ok, "fields": rows}
    print(f"test scene (v4w, 3 envs, 8 steps) on {out['name']} against the CPU: {'within' if ok else 'OUTSIDE'} the test's tolerance")
    for k, r in rows.items():
        print(f"  {k:11s} max |diff| {r['max_abs_diff']:.3g}{'' if r['within_test_tolerance'] else '  (outside)'}")
    out["batch"] = {}
    for preset in ("hmmwv", "v4w"):
        a, b = _batch(preset, args.envs, args.steps, args.device), _batch(preset, args.envs, args.steps, "cpu")
        d = np.linalg.norm(a["pos"].astype(np.float64) - b["pos"], axis=1)
        q = {f"p{int(x)}": float(np.percentile(d, x)) for x in (50, 90, 99)}
        out["batch"][preset] = {"envs": args.envs, "steps": args.steps, "pos_diff_m": {**q, "max": float(d.max())}, "finite": bool(np.isfinite(a["pos"]).all())}
        print(f"{preset}: {args.envs} envs, {args.steps} control steps: |pos diff| median {q['p50']:.2e} m, 90 % {q['p90']:.2e}, 99 % {q['p99']:.2e}, max {d.max():.2e}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
