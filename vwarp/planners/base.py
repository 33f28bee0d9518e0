"""The common interface of the planners: ``Planner.reset(env)`` and ``planner(obs, env) -> actions``.

A planner drives every env of a batched :class:`~vwarp.env.nav_env.TerrainNavEnv` at once. Its call
takes the env's observation TensorDict and the env itself (planners read privileged state the policy does
not see: ``env.heading_error``, ``env.state``, ``env.goals``, ``env.terrain``) and returns actions
``(num_envs, 2)`` in ``[-1, 1]`` = [steering (+ = left, x max_steer rad), speed (x max_speed m/s)], a
float32 torch tensor on ``env.device``. That is exactly the ``act(obs, env)`` that
:func:`vwarp.eval.trials.run_trials` takes.

``reset(env)`` binds the planner to an env (allocates buffers sized by ``num_envs``); a call with another
env than the bound one resets automatically. Stateful planners (MPPI) also restart the plan of every env
whose episode just began (``env.episode_length_buf == 0``).
"""

from __future__ import annotations

import math

import torch


class Planner:
    """Base class. Subclasses set :attr:`name` and implement :meth:`plan`."""

    name = "planner"

    def __init__(self):
        self._env = None

    def reset(self, env) -> None:
        """Bind to ``env`` (called automatically by the first :meth:`__call__` with that env)."""
        self._env = env

    def plan(self, obs, env) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _episodes_starting(self, env) -> torch.Tensor | None:
        """Mask ``(N,)`` of the envs whose episode starts at this step, or None when none does.

        Planners that decide every few steps keep one decision clock for all envs (``_phase``: steps since the last
        decision). It restarts (:meth:`_restart_clock`) only when every env starts, as all trials of an evaluation do,
        so that an episode ending elsewhere in the batch does not move another env's decisions.
        """
        new = env.episode_length_buf == 0
        if not bool(new.any()):
            return None
        if bool(new.all()):
            self._restart_clock()
        return new

    def _restart_clock(self) -> None:
        """Decide at this step (see :meth:`_episodes_starting`)."""
        self._phase = 0

    def __call__(self, obs, env) -> torch.Tensor:
        if self._env is not env:
            self.reset(env)
        a = self.plan(obs, env)
        return a.to(device=env.device, dtype=torch.float32).clamp(-1.0, 1.0)

    def options(self) -> dict:
        """The planner's settings (for logs and result files)."""
        return {}

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.options().items())
        return f"{type(self).__name__}({opts})"


def check_gain(name: str, value) -> float:
    """``value`` as a float if it is a finite positive gain, else a ``ValueError`` naming the option."""
    if not (math.isfinite(float(value)) and float(value) > 0):
        raise ValueError(f"{name} must be a finite positive number, got {value}")
    return float(value)


def check_speed(value) -> float:
    """``value`` as a float if it is a finite speed action in ``[-1, 1]``, else a ``ValueError``."""
    if not (math.isfinite(float(value)) and -1.0 <= float(value) <= 1.0):
        raise ValueError(f"speed must be a finite action in [-1, 1], got {value}")
    return float(value)


def check_substep(value) -> float | None:
    """A physics substep in s for planner rollouts: ``None`` (the env's) or a finite positive number."""
    return None if value is None else check_gain("substep", value)


def goal_heading_error(env) -> torch.Tensor:
    """Heading error to the goal in radians, ``(N,)``, + = goal to the left (from ``env.heading_error``)."""
    return env.heading_error * math.pi


def steer_towards(angle: torch.Tensor, kp: float) -> torch.Tensor:
    """P control: steering action ``clamp(kp * angle, -1, 1)`` for a relative heading ``angle`` (rad)."""
    return (kp * angle).clamp(-1.0, 1.0)
