"""How far does a trained policy's action differ from straight-to-goal's on the same states?"""
import sys, torch, numpy as np
import vwarp.evaluate as E
import vwarp.eval.trials as T
from vwarp.planners.optimistic import OptimisticPlanner
ckpt = sys.argv[1]; terrain = sys.argv[2] if len(sys.argv) > 2 else "test"
log = {"pol": [], "op": [], "active": [], "he": [], "speed": []}
orig_load = E.load_policy_actor
def load(env, *a, **k):
    act = orig_load(env, *a, **k)
    op = OptimisticPlanner()
    def wrapped(obs, env):
        u = act(obs, env)
        log["pol"].append(u.detach().clone()); log["op"].append(op.plan(obs, env).detach().clone())
        return u
    return wrapped
E.load_policy_actor = load
orig_run = T.run_trials
def run(env, act, name, record=None):
    def rec(env, step, active):
        log["active"].append(active.clone())
        if record: record(env, step, active)
    return orig_run(env, act, name, record=rec)
T.run_trials = run
info = E.run_evaluation(policy=ckpt, terrain=terrain, trials=50, device="cpu")
P = torch.stack(log["pol"]); O = torch.stack(log["op"]); A = torch.stack(log["active"])
n = min(len(P), len(A)); P, O, A = P[:n], O[:n], A[:n]
p, o = P[A].numpy(), O[A].numpy()
ps = np.clip(p[:, 0], -1, 1); os_ = o[:, 0]; pv = np.clip(p[:, 1], -1, 1)
print(f"{info['result'].successes}/50; steps {len(p)}; steer: policy mean |.| {np.abs(ps).mean():.3f}, OP {np.abs(os_).mean():.3f}, "
      f"mean |policy-OP| {np.abs(ps-os_).mean():.3f}, corr {np.corrcoef(ps, os_)[0,1]:.3f}, share |diff|>0.3 {(np.abs(ps-os_)>0.3).mean():.3f}; "
      f"speed cmd mean {pv.mean():.3f}, share < 0.9: {(pv<0.9).mean():.3f}, share < 0: {(pv<0).mean():.3f}")
