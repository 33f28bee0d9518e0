"""Warm start of the policy by imitation: behaviour cloning of a teacher before PPO.

Not in the paper. PPO from a random policy needs many millions of env-steps on rock levels to get as
far as the straight-to-goal rule (drive at full speed, steer on the heading error); on a 2-core CPU a
run sees well under a million. Cloning that rule first starts PPO from its level, so that the
env-steps go into what straight-to-goal cannot do. The teacher drives every env for ``steps`` control
steps (its episodes end and reset as usual); the actor's *mean* is regressed onto the teacher's actions
(mean squared error); the observation normalisers of actor and critic are updated from the same
observations; the action noise is then set to ``std``. The sampler's scores are untouched (they come
from PPO's rollouts only).
"""

from __future__ import annotations

import math

import torch


def clone_teacher(runner, env, teacher, steps: int = 64, updates: int = 400, batch: int = 1024, lr: float = 1e-3, std: float | None = 0.4, seed: int = 0) -> dict:
    """Behaviour-clone ``teacher(obs, env) -> actions (N, 2) in [-1, 1]`` into ``runner``'s actor.

    Args:
        runner: the rsl-rl runner (its ``alg.actor`` / ``alg.critic`` are rsl-rl models).
        env: the :class:`vwarp.env.nav_env.TerrainNavEnv` the runner trains on.
        teacher: callable of (observations TensorDict, env) giving the teacher's actions.
        steps: control steps (0.1 s each) the teacher drives every env.
        updates: gradient steps of the regression (Adam, ``lr``), minibatches of ``batch`` samples.
        std: the actor's action standard deviation afterwards (None: leave it).
        seed: seed of the minibatch draws.

    Returns:
        ``{"samples", "loss_first", "loss_last", "episodes_ended"}`` (losses: mean squared error in action units).
    """
    if steps < 1 or updates < 1 or batch < 1:
        raise ValueError(f"steps, updates and batch must be positive, got {steps}, {updates}, {batch}")
    if not (math.isfinite(lr) and lr > 0):
        raise ValueError(f"lr must be positive, got {lr}")
    actor, critic = runner.alg.actor, runner.alg.critic
    actor.train()
    critic.train()
    obs = env.get_observations().to(runner.device)
    groups = list(getattr(actor, "obs_groups", None) or ["policy"])  # what the actor reads (e.g. "policy", "relief")
    xs, ys = [], []
    done_total = 0.0
    with torch.no_grad():
        for _ in range(steps):
            a = teacher(obs, env).clamp(-1.0, 1.0)
            xs.append(obs.select(*groups).clone())
            ys.append(a.clone())
            actor.update_normalization(obs)
            critic.update_normalization(obs)
            obs, _, dones, _ = env.step(a)
            obs = obs.to(runner.device)
            done_total += float(dones.float().sum())
    x = torch.cat(xs)
    y = torch.cat(ys)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    opt = torch.optim.Adam(actor.parameters(), lr=lr)
    first = last = float("nan")
    for k in range(updates):
        idx = torch.randint(0, x.shape[0], (min(batch, x.shape[0]),), generator=gen).to(x.device)
        mean = actor(x[idx])
        loss = torch.mean((mean - y[idx]) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if k == 0:
            first = float(loss.detach())
        last = float(loss.detach())
    if std is not None:
        dist = actor.distribution
        with torch.no_grad():
            if hasattr(dist, "std_param"):
                dist.std_param.fill_(float(std))
            elif hasattr(dist, "log_std_param"):
                dist.log_std_param.fill_(math.log(float(std)))
    return {"samples": int(x.shape[0]), "loss_first": first, "loss_last": last, "episodes_ended": done_total}
