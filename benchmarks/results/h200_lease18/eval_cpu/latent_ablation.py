"""Does the policy read the terrain? The same checkpoint and trials with the SWAE latent in its observation replaced by
the flat patch's latent (``flat``) or by another running trial's latent (``shuffled``: someone else's terrain), against
the observation as it is (``as is``) and OP. Usage: python latent_ablation.py CHECKPOINT [seeds...] (test terrain)."""
import sys

import torch

import vwarp.evaluate as E
from vwarp.encoders.swae import encode

ckpt = sys.argv[1]
seeds = [int(s) for s in sys.argv[2:]] or [12345, 1, 2, 3, 4]
mode = {"m": "as is"}
orig_load = E.load_policy_actor


def load(env, *a, **k):
    act = orig_load(env, *a, **k)
    flat = encode(env._inference_encoder, torch.zeros(1, 1, 64, 64, device=env.device))[0]
    gen = torch.Generator(device=env.device).manual_seed(0)

    def wrapped(obs, env):
        if mode["m"] != "as is":
            obs = obs.clone()
            p = obs["policy"]
            if mode["m"] == "flat":
                p[:, :64] = flat
            else:
                p[:, :64] = p[torch.randperm(p.shape[0], generator=gen, device=p.device), :64]
        return act(obs, env)

    return wrapped


E.load_policy_actor = load
print(f"{'observation':<10}" + "".join(f"{s:>7}" for s in seeds) + "    sum")
for m in ("as is", "flat", "shuffled"):
    mode["m"] = m
    got = [E.run_evaluation(policy=ckpt, terrain="test", trials=50, seed=s, device="cpu")["result"].successes for s in seeds]
    print(f"{m:<10}" + "".join(f"{g:>7}" for g in got) + f"{sum(got):>7}", flush=True)
got = [E.run_evaluation(planner="op", terrain="test", trials=50, seed=s, device="cpu")["result"].successes for s in seeds]
print(f"{'OP':<10}" + "".join(f"{g:>7}" for g in got) + f"{sum(got):>7}")
