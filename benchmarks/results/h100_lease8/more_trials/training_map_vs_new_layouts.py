"""Scratch: does a GPU-trained policy beat straight-to-goal on its own training map only? Same difficulty (level weight),
other rock layouts (seeds)."""
import sys, numpy as np, warp as wp
wp.config.quiet = True
from vwarp.terrain.generate import rock_testbed
from vwarp import evaluate as E
ck = sys.argv[1]
levels = [int(v) for v in sys.argv[2].split(",")]
seeds = [int(v) for v in sys.argv[3].split(",")]
for L in levels:
    w = L / 99.0
    rows = []
    for sd in [None] + seeds:
        if sd is None:
            terr, name = f"train:{L}", "train map"
        else:
            m = rock_testbed("hmmwv", seed=sd)
            path = f"/tmp/rock_s{sd}_L{L}.npy"
            np.save(path, (m.heights * w).astype(np.float32))
            terr, name = path, f"seed {sd}"
        kw = dict(terrain=terr, trials=50, device="cpu") if sd is None else dict(terrain=terr, trials=50, device="cpu", extent=(m.size_x, m.size_y))
        p = E.run_evaluation(policy=ck, **kw)["result"].successes
        o = E.run_evaluation(planner="op", **kw)["result"].successes
        rows.append(f"{name}: policy {p} op {o}")
    print(f"level {L}: " + " | ".join(rows), flush=True)
