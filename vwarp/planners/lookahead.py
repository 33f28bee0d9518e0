"""Lookahead over steering offsets in the full batched simulator (beyond the paper): straight-to-goal that
tries a few detours before committing to one.

Every ``every`` seconds, for all ``N`` envs at once:

1. Each env's full vehicle state is copied into ``K = len(offsets)`` slots of a second
   :class:`vwarp.vehicle.Model` on the env's terrain (the same level weights and domain-randomisation
   scales; :class:`~vwarp.planners.rollouts.SimRollouts`, shared with :class:`~vwarp.planners.mppi.MPPIPlanner`).
2. Rollout ``k`` drives closed loop for ``horizon`` seconds: the optimistic rule (steering
   ``clamp(kp * heading error, -1, 1)``, full speed) plus the steering offset ``offsets[k]`` (action units)
   for the first ``hold`` seconds, the plain rule after that.
3. Cost of a rollout (:class:`~vwarp.planners.rollouts.SimRollouts`: only the goal and flip terms of MPPI's cost):
   the change of the goal distance over the rollout (up to the step it reaches the goal) plus a large
   penalty if it flips or leaves the map.
4. The env drives with the offset of the cheapest rollout until the next decision — but only if that
   rollout ends at least ``margin`` metres better than the zero offset's; otherwise straight on.

The decisions keep one clock for all envs, started at :meth:`reset`; an episode that starts in between drives
straight on until the next one. So a trial's actions depend on its own env alone, not on when the other trials of
the batch end (nor on how many there are).

With the default three offsets and 3 s of lookahead a decision costs ``3 * 30`` control steps of the
simulator per env, ten times less than :class:`~vwarp.planners.mppi.MPPIPlanner`'s defaults at the same
replanning rate. Measured (hmmwv, 50 trials each, start/goal seed 12345, ``benchmarks/RESULTS.md``): 34/50 on the
test terrain as recalibrated in session 22 (OP 14, MPPI 39 on the same trials; the paper's VS 32); sessions 15-25: 43-44/50 on
train level 30 (OP 24-28).
"""

from __future__ import annotations

import math

import torch
import warp as wp

from .base import Planner, check_gain, check_substep, goal_heading_error, steer_towards
from .rollouts import SimRollouts


class LookaheadPlanner(Planner):
    """Straight-to-goal with a simulated choice among steering offsets (see the module docstring).

    Args:
        offsets: steering offsets tried (action units, [-1, 1] range); must include 0 (the fallback). A
            comma-separated string is accepted (``--planner-opt offsets=-0.6,0,0.6``).
        hold: seconds an offset is applied at the start of its rollout (and, once chosen, at most until
            the next decision).
        horizon: seconds each rollout lasts (>= ``hold``).
        every: seconds between decisions.
        margin: metres of goal distance by which the best rollout must beat the zero offset's to be taken.
        kp: gain of the optimistic rule, steering action per rad of heading error (as ``op``).
        flip_deg: a rollout counts as flipped when its up axis is tilted beyond this, deg.
        substep: physics substep of the rollouts, s (default: the env's).
    """

    name = "lookahead"

    def __init__(self, offsets=(-0.6, 0.0, 0.6), hold: float = 1.0, horizon: float = 3.0, every: float = 1.0, margin: float = 0.5,
                 kp: float = 1.0, flip_deg: float = 75.0, substep: float | None = None):
        super().__init__()
        if isinstance(offsets, str):  # "-0.6,0,0.6" from the command line (--planner-opt offsets=...)
            offsets = [o for o in offsets.split(",") if o.strip()]
        try:
            offsets = tuple(float(o) for o in (offsets if isinstance(offsets, (list, tuple)) else [offsets]))
        except (TypeError, ValueError):
            raise ValueError(f"offsets must be numbers (e.g. offsets=-0.6,0,0.6), got {offsets!r}") from None
        if not offsets or 0.0 not in offsets or not all(math.isfinite(o) and -2.0 <= o <= 2.0 for o in offsets):
            raise ValueError(f"offsets must be finite steering offsets in [-2, 2] that include 0, got {offsets}")
        for name, v in (("hold", hold), ("horizon", horizon), ("every", every)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {v}")
        if hold > horizon:
            raise ValueError(f"hold ({hold} s) must not exceed horizon ({horizon} s)")
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be a non-negative distance in metres, got {margin}")
        self.offsets, self.hold, self.horizon, self.every, self.margin = offsets, float(hold), float(horizon), float(every), float(margin)
        self.kp, self.flip = check_gain("kp", kp), math.radians(check_gain("flip_deg", flip_deg))
        self.substep = check_substep(substep)

    def options(self) -> dict:
        return {"offsets": list(self.offsets), "hold": self.hold, "horizon": self.horizon, "every": self.every, "margin": self.margin, "kp": self.kp}

    # ------------------------------------------------------------------ set-up
    def reset(self, env) -> None:
        super().reset(env)
        n, K = env.num_envs, len(self.offsets)
        steps = {k: max(1, int(round(getattr(self, k) / env.dt))) for k in ("hold", "horizon", "every")}
        self.hold_steps, self.horizon_steps, self.every_steps = steps["hold"], steps["horizon"], steps["every"]
        weights = dict(w_goal=1.0, w_run=0.0, w_tilt=0.0, w_angle=0.0, w_flip=100.0)  # w_flip far beyond any distance term (within [-2, 2])
        self.rollouts = SimRollouts(env, K, self.horizon_steps, env.dt, self.substep, weights, 0.0, self.flip)
        dev = env.device
        self._offsets = torch.tensor(self.offsets, device=dev)
        self._slot_offset = self._offsets.repeat(n)  # slot j = rollout j % K of env j // K
        self._zero = self.offsets.index(0.0)
        self.offset = torch.zeros(n, device=dev)
        self._phase = 0
        self.last_costs = None

    # ------------------------------------------------------------------ planning
    def _rollout_heading_error(self, state, goals: torch.Tensor) -> torch.Tensor:
        """Heading error (rad, wrapped to [-pi, pi]) of every rollout slot towards its env's goal."""
        pos = wp.to_torch(state.pos)
        x, y, z, w = wp.to_torch(state.rot).unbind(1)
        yaw = torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        d = goals - pos[:, :2]
        return torch.remainder(torch.atan2(d[:, 1], d[:, 0]) - yaw + math.pi, 2.0 * math.pi) - math.pi

    def decide(self, env) -> torch.Tensor:
        """Roll out every offset for every env; returns the offset each env drives with next, ``(N,)``."""
        r = self.rollouts
        r.start()
        goals_slot = env.goals.repeat_interleave(len(self.offsets), dim=0)
        full = torch.ones_like(self._slot_offset)
        for t in range(self.horizon_steps):
            steer = steer_towards(self._rollout_heading_error(r.state, goals_slot), self.kp)
            if t < self.hold_steps:
                steer = (steer + self._slot_offset).clamp(-1.0, 1.0)
            r.step(t, steer, full)
        c = r.costs()
        self.last_costs = c
        best = c.argmin(dim=1)
        better = c.gather(1, best[:, None])[:, 0] < c[:, self._zero] - self.margin * r.inv_dist
        return torch.where(better, self._offsets[best], torch.zeros_like(best, dtype=self._offsets.dtype))

    def plan(self, obs, env) -> torch.Tensor:
        new = self._episodes_starting(env)
        if new is not None:  # a new episode drives straight-to-goal until the next decision
            self.offset = torch.where(new, torch.zeros_like(self.offset), self.offset)
        if self._phase == 0:
            self.offset = self.decide(env)
        elif self._phase == self.hold_steps:
            self.offset = torch.zeros_like(self.offset)  # an offset lasts at most as long as it was tried
        self._phase = (self._phase + 1) % self.every_steps
        steer = (steer_towards(goal_heading_error(env), self.kp) + self.offset).clamp(-1.0, 1.0)
        return torch.stack([steer, torch.ones_like(steer)], 1)
