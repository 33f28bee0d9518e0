"""Rollouts of every env's current state in a second batched simulator: the machinery that
:class:`~vwarp.planners.mppi.MPPIPlanner` and :class:`~vwarp.planners.lookahead.LookaheadPlanner` share.

A :class:`SimRollouts` holds a :class:`vwarp.vehicle.Model` of ``N * K`` vehicles on the env's terrain (slot
``j`` is rollout ``j % K`` of env ``j // K``). :meth:`SimRollouts.start` copies each env's full vehicle state and
its level weight and domain-randomisation scales into its K slots and clears the costs; each
:meth:`SimRollouts.step` applies one action per slot for one rollout step and adds
:data:`~vwarp.planners.kernels.mppi_cost_kernel`'s cost; :meth:`SimRollouts.costs` returns them ``(N, K)``.
"""

from __future__ import annotations

import math

import torch
import warp as wp

from ..vehicle import Model, Simulator
from . import kernels as PK


class SimRollouts:
    """K rollouts per env of a :class:`~vwarp.env.nav_env.TerrainNavEnv` in the full simulator.

    Args:
        env: the env whose vehicles are rolled out (terrain, task, device, CPU threads).
        samples: K, rollouts per env.
        horizon: rollout steps.
        dt: seconds per rollout step (the rollout model's control step).
        substep: physics substep of the rollouts, s (None: the env's).
        weights: cost weights ``w_goal, w_run, w_tilt, w_angle, w_flip`` (see :data:`~vwarp.planners.kernels.mppi_cost_kernel`).
        tilt: tilt threshold of ``w_tilt``, rad.
        flip: a rollout counts as flipped when its up axis is tilted beyond this, rad.
    """

    def __init__(self, env, samples: int, horizon: int, dt: float, substep: float | None, weights: dict, tilt: float, flip: float):
        n, K = env.num_envs, int(samples)
        self.samples, self.horizon = K, int(horizon)
        params = env.params.replace(control_dt=dt, substep=substep or env.params.substep)
        self.params = params
        self.model = Model(params, env.terrain, n * K, device=env.wp_device)
        self.sim = Simulator(self.model, cpu_threads=getattr(env, "cpu_threads", 1))  # the env's CPU threads (same results)
        self.state, self._next = self.model.state(), self.model.state()
        self.ctrl = self.model.control()
        self._steer_t, self._speed_t = wp.to_torch(self.ctrl.steer), wp.to_torch(self.ctrl.speed)
        self._scales = [(wp.to_torch(getattr(self.model, k)), wp.to_torch(getattr(env.model, k))) for k in ("level_weight", "mass_scale", "friction_scale", "motor_scale")]
        dev = env.device
        self.cost = torch.zeros(n * K, device=dev)
        self.status = torch.zeros(n * K, dtype=torch.int32, device=dev)
        self.d0 = torch.zeros(n, device=dev)
        c = PK.MPPICost()
        c.samples, c.horizon = K, self.horizon
        #: 1 / the horizon's travel distance at full speed, 1/m (the cost's distance unit)
        self.inv_dist = 1.0 / (params.max_speed * self.horizon * dt)
        c.inv_dist = self.inv_dist
        c.success_radius = env.task.success_radius
        c.half_x, c.half_y = 0.5 * env.terrain.size_x, 0.5 * env.terrain.size_y
        for k, v in weights.items():
            setattr(c, k, float(v))
        c.tilt_threshold = float(tilt)
        c.flip_cos = math.cos(flip)
        self.const = c
        self._env = env

    def start(self) -> None:
        """Copy every env's vehicle state, level weight and scales into its K slots; clear the costs."""
        env, K = self._env, self.samples
        for dst, src in self._scales:
            dst.copy_(src.repeat_interleave(K))
        wp.launch(PK.replicate_state_kernel, env.num_envs * K, inputs=[env.state.arrays, K], outputs=[self.state.arrays], device=env.wp_device)
        pos = wp.to_torch(env.state.pos)
        self.d0.copy_(torch.linalg.norm(env.goals - pos[:, :2], dim=1))
        self.cost.zero_()
        self.status.zero_()
        self._wp = (wp.from_torch(env.goals.contiguous(), dtype=wp.vec2), wp.from_torch(self.cost), wp.from_torch(self.status), wp.from_torch(self.d0))

    def step(self, t: int, steer: torch.Tensor, speed: torch.Tensor) -> None:
        """Rollout step ``t`` (0-based) with actions in [-1, 1] per slot, ``(N * K,)`` each; adds its cost."""
        p = self.params
        self._steer_t.copy_(steer * p.max_steer)
        self._speed_t.copy_(speed * p.max_speed)
        self.sim.step(self.state, self._next, self.ctrl)
        self.state, self._next = self._next, self.state
        goals, cost, status, d0 = self._wp
        wp.launch(PK.mppi_cost_kernel, self.cost.shape[0], inputs=[self.const, self.state.pos, self.state.rot, goals, d0, t], outputs=[cost, status], device=self._env.wp_device)

    def costs(self) -> torch.Tensor:
        """The accumulated cost of every rollout, ``(N, K)``."""
        return self.cost.view(-1, self.samples)
