"""MPPI on the full batched simulator (beyond the paper): K noisy rollouts per vehicle in the 6-DoF model.

Per planning step, for all ``N`` envs at once:

1. A second :class:`vwarp.vehicle.Model` of ``N * K`` vehicles on the env's terrain (same level weights
   and domain-randomisation scales, repeated K times) gets each env's current full state copied into its
   K slots (:data:`~vwarp.planners.kernels.replicate_state_kernel`).
2. K action sequences ``V_k = clip(U + eps_k)``, ``eps ~ N(0, diag(sigma^2))`` (sample 0 is the nominal
   ``U`` itself), are rolled out for ``horizon`` steps of ``dt`` seconds (a coarser control step than the
   env's 0.1 s; ``dt`` must be a multiple of it and of the physics substep).
3. Cost per rollout (dimensionless; ``D = max_speed * horizon * dt`` is the horizon's travel distance,
   ``d_t`` the goal distance after step t, angles in rad)::

       w_goal * (d_H - d_0) / D                                   distance to goal at the end
     + w_run  * mean_t (d_t - d_0) / D                            progress along the way
     + w_tilt * mean_t sum_{roll,pitch} max(0, |angle| - tilt)^2  tilt beyond the threshold
     + w_angle * mean_t (roll^2 + pitch^2)                        any tilt
     + w_flip * [up axis below cos(flip) or off the map]          flip

   A rollout that reaches the goal (within the task's success radius), flips or leaves the map stops
   accruing cost there (reaching counts as staying at the goal for the remaining steps).
4. Importance weights ``w_k = softmax(-(c_k - min c) / lambda)``; ``U <- sum_k w_k V_k``.
5. The first action of ``U`` is applied for ``dt`` (``dt / env.dt`` env steps, no replanning in between);
   then ``U`` shifts by one step (the last action repeats).

The nominal of an env whose episode starts is reset to the optimistic plan (steer towards the goal at
full speed), whose first action it drives until the next update: the updates keep one clock for all envs, started at
:meth:`reset`, and each update draws its noise from a stream restarted from ``(seed, update count)``, so that on the
CPU a trial depends on its own env alone, not on the other trials of the batch nor their number. Defaults are modest for the CPU (K = 32, H = 10 x 0.2 s = 2 s look-ahead); the original's
MPPI port used horizon 20, 800 samples, lambda 0.1, sigma [0.2, 0.5].
Planning cost per env step ~ ``K * horizon * dt / substep / (dt / env.dt)`` vehicle substeps per env.
"""

from __future__ import annotations

import math

import torch

from .base import Planner, check_gain, check_substep, goal_heading_error, steer_towards
from .rollouts import SimRollouts


class MPPIPlanner(Planner):
    """Model-predictive path integral control with rollouts in the env's own simulator.

    Args:
        samples: K, rollouts per env and planning step.
        horizon: H, rollout steps.
        dt: seconds per rollout step (a multiple of the env's control step; the plan is recomputed every
            ``dt``).
        lam: lambda, temperature of the importance weights (cost units).
        sigma_steer, sigma_speed: standard deviation of the action noise (action units, [-1, 1] range).
        substep: physics substep of the rollouts, s (default: the env's; the hmmwv preset is stable up to
            0.005 s, which makes planning 2.5x cheaper at a small model mismatch).
        w_goal, w_run, w_tilt, w_angle, w_flip: cost weights (see the module docstring).
        tilt_deg: tilt threshold of ``w_tilt``, deg.
        flip_deg: a rollout counts as flipped when its up axis is tilted beyond this, deg.
        kp: gain of the optimistic initial plan (as :class:`~vwarp.planners.OptimisticPlanner`).
        seed: seed of the action noise (the planner is deterministic for a fixed seed).
    """

    name = "mppi"

    def __init__(self, samples: int = 32, horizon: int = 10, dt: float = 0.2, lam: float = 0.05, sigma_steer: float = 0.6, sigma_speed: float = 0.4,
                 substep: float | None = None, w_goal: float = 1.0, w_run: float = 0.5, w_tilt: float = 20.0, w_angle: float = 0.5, w_flip: float = 5.0,
                 tilt_deg: float = 30.0, flip_deg: float = 70.0, kp: float = 1.0, seed: int = 0):
        super().__init__()
        for name, v in (("samples", samples), ("horizon", horizon)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v}")
        for name, v in (("dt", dt), ("lam", lam)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v}")
        for name, v in (("sigma_steer", sigma_steer), ("sigma_speed", sigma_speed)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be non-negative, got {v}")
        self.samples, self.horizon, self.dt, self.lam = int(samples), int(horizon), float(dt), float(lam)
        self.sigma = (float(sigma_steer), float(sigma_speed))
        self.substep = check_substep(substep)
        self.w = dict(w_goal=w_goal, w_run=w_run, w_tilt=w_tilt, w_angle=w_angle, w_flip=w_flip)
        for name, v in self.w.items():
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        self.tilt, self.flip = math.radians(check_gain("tilt_deg", tilt_deg)), math.radians(check_gain("flip_deg", flip_deg))
        self.kp = check_gain("kp", kp)
        self.seed = int(seed)

    def options(self) -> dict:
        return {"samples": self.samples, "horizon": self.horizon, "dt": self.dt, "lam": self.lam, "sigma_steer": self.sigma[0], "sigma_speed": self.sigma[1], **self.w}

    # ------------------------------------------------------------------ set-up
    def reset(self, env) -> None:
        super().reset(env)
        n, K, H = env.num_envs, self.samples, self.horizon
        ratio = self.dt / env.dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f"MPPI dt ({self.dt} s) must be a whole multiple of the env's control step ({env.dt} s)")
        self.repeat = int(round(ratio))
        self.rollouts = SimRollouts(env, K, H, self.dt, self.substep, self.w, self.tilt, self.flip)
        dev = env.device
        self.U = torch.zeros(n, H, 2, device=dev)
        self._sigma = torch.tensor(self.sigma, device=dev)
        self.gen = torch.Generator(device=dev).manual_seed(self.seed)
        self._hold = torch.zeros(n, 2, device=dev)
        self._phase = 0
        self._updates = 0
        self._init_nominal(env, torch.ones(n, dtype=torch.bool, device=dev))
        self.last_costs = None

    def _init_nominal(self, env, mask: torch.Tensor) -> None:
        steer = steer_towards(goal_heading_error(env), self.kp)
        init = torch.stack([steer, torch.ones_like(steer)], 1)[:, None, :].expand(-1, self.horizon, -1)
        self.U = torch.where(mask[:, None, None], init, self.U)

    # ------------------------------------------------------------------ planning
    def optimise(self, env) -> torch.Tensor:
        """One MPPI update of the nominal plans of all envs; returns the first actions ``(N, 2)``."""
        n, K, H = env.num_envs, self.samples, self.horizon
        r = self.rollouts
        r.start()
        # the stream restarts at every update from (seed, update count): on the CPU env i's noise is the i-th block of
        # the same stream whatever the number of envs, so a trial does not depend on the others beside it
        # (torch's CPU generator fills blocks of 16: each env draws a whole number of blocks)
        self.gen.manual_seed(self.seed * 1_000_003 + self._updates)
        self._updates += 1
        per_env = K * H * 2
        eps = torch.randn(n, -(-per_env // 16) * 16, generator=self.gen, device=env.device)[:, :per_env].reshape(n, K, H, 2) * self._sigma
        eps[:, 0] = 0.0
        V = (self.U[:, None] + eps).clamp(-1.0, 1.0)
        for t in range(H):
            r.step(t, V[:, :, t, 0].reshape(-1), V[:, :, t, 1].reshape(-1))
        c = r.costs()
        self.last_costs = c
        wts = torch.softmax(-(c - c.min(dim=1, keepdim=True).values) / self.lam, dim=1)
        self.U = (wts[:, :, None, None] * V).sum(dim=1)
        first = self.U[:, 0].clone()
        self.U = torch.cat([self.U[:, 1:], self.U[:, -1:]], dim=1)
        return first

    def _restart_clock(self) -> None:
        self._phase, self._updates = 0, 0  # the noise streams start again too

    def plan(self, obs, env) -> torch.Tensor:
        new = self._episodes_starting(env)
        if new is not None:  # a new episode starts from the optimistic plan, driving its first action until the next update
            self._init_nominal(env, new)
            self._hold = torch.where(new[:, None], self.U[:, 0], self._hold)
        if self._phase == 0:
            self._hold = self.optimise(env)
        self._phase = (self._phase + 1) % self.repeat
        return self._hold
