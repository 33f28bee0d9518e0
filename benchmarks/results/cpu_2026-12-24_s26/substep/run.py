"""Outcome convergence of the substep, chassis/stop stiffness held at the 2 ms values (experiment)."""
import json, sys, time
from pathlib import Path
import numpy as np
import warp as wp
wp.config.quiet = True
wp.init()
from vwarp.vehicle import params as P
orig = P.VehicleParams.derived
def derived_fixed(self):
    d = orig(self)
    ref = orig(self.replace(substep=0.002))
    for k in ("stop_k", "stop_c", "body_k", "body_c", "body_c_depth"):
        d[k] = ref[k]
    return d
P.VehicleParams.derived = derived_fixed
from vwarp.evaluate import build_terrain
from vwarp.env.nav_env import TerrainNavEnv
from vwarp.eval.trials import run_trials
from vwarp.planners import make_planner
# usage: python run.py DT TRIALS TERRAIN... (writes dtDT.json here)
dt = float(sys.argv[1]); trials = int(sys.argv[2]); out = {}
for spec in sys.argv[3:]:
    ts, level, desc = build_terrain(spec, "hmmwv", "cpu")
    env = TerrainNavEnv(trials, preset="hmmwv", terrain=ts, device="cpu", encoder=False, fixed_level=level, seed=12345, vehicle_overrides=dict(substep=dt))
    plan = make_planner("op"); plan.reset(env)
    t0 = time.time(); res = run_trials(env, plan, "op"); w = time.time() - t0
    oc = getattr(res, "outcomes", None)
    out[spec] = dict(successes=int(res.successes), outcomes=[str(o) for o in (oc if oc is not None else [])], wall=w)
    print(dt, spec, res.successes, round(w, 1), flush=True)
json.dump(out, open(Path(__file__).parent / f"dt{dt}.json", "w"))
