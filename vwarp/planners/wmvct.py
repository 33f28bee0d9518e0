"""WMVCT: a sampling-based motion planner over a decomposed vehicle-terrain model (the paper's WMVCT baseline).

Model (decomposed, as the original): a kinematic bicycle model for ``x, y, yaw``; the terrain elevation
map for ``z`` (mean height under the footprint); a small neural network (:mod:`vwarp.planners.footprint`)
for roll and pitch from the terrain under the footprint.

Planning, every control step and for all envs at once (one Warp kernel over envs x samples):

* ``samples`` constant steering angles spread evenly over the vehicle's steering range (the original
  samples 11 angles in +-45 deg, its own vehicle's range; both our presets steer at most ~30 deg, so the
  samples span +-max_steer -- ``steer_range_deg`` narrows or widens the fan, angles beyond max_steer are
  clipped by the vehicle);
* each sample is rolled out ``steps`` steps of ``step_length`` metres (original: 5 x 0.2 m for its
  ~0.5 m-wheelbase car; scaled here by the wheelbase: 0.2 m for v4w, 1.35 m for hmmwv, i.e. a look-ahead
  of 2 wheelbases, about half the observation patch);
* cost of a sample (dimensionless) = ``d_T / D`` (goal distance after the last step over the look-ahead
  length ``D = steps * step_length``) ``+ w_angle * mean_t (roll_t^2 + pitch_t^2)`` (rad^2)
  ``+ w_limit * mean_t [max(0, |roll_t| - limit)^2 + max(0, |pitch_t| - limit)^2]``;
* the vehicle applies the steering of the cheapest sample at constant ``speed``.
"""

from __future__ import annotations

import math

import torch
import warp as wp

from . import kernels as PK
from .base import Planner, check_gain, check_speed
from .footprint import Footprint, RollPitchModel, weights_path


class WMVCTPlanner(Planner):
    """Sampling planner over bicycle kinematics + learned roll/pitch (see the module docstring).

    Args:
        samples: number of steering samples (original 11).
        steps: rollout steps per sample (original 5).
        step_length: metres per step (default ``0.2 * wheelbase / 0.5``).
        steer_range_deg: half-width of the steering fan in deg (default: the vehicle's max steer).
        w_angle: weight of the mean squared roll and pitch (rad^2).
        w_limit: weight of the squared excess of |roll|, |pitch| over ``limit_deg``.
        limit_deg: tilt beyond which ``w_limit`` applies, deg.
        speed: speed action in [-1, 1].
        weights: path of the roll/pitch model (default: the shipped ``weights/wmvct_<preset>.npz``).
        roll_pitch: ``"nn"`` (the learned model, the paper's WMVCT) or ``"plane"`` (the least-squares plane
            through the footprint alone, the network's geometric baseline).
    """

    name = "wmvct"

    def __init__(self, samples: int = 11, steps: int = 5, step_length: float | None = None, steer_range_deg: float | None = None,
                 w_angle: float = 2.0, w_limit: float = 50.0, limit_deg: float = 20.0, speed: float = 1.0, weights: str | None = None, roll_pitch: str = "nn"):
        super().__init__()
        if int(samples) != samples or samples < 1:
            raise ValueError(f"samples must be a positive integer, got {samples}")
        if int(steps) != steps or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps}")
        if step_length is not None:
            check_gain("step_length", step_length)
        if steer_range_deg is not None:
            check_gain("steer_range_deg", steer_range_deg)
        for name, v in (("w_angle", w_angle), ("w_limit", w_limit)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite non-negative weight, got {v}")
        check_gain("limit_deg", limit_deg)
        check_speed(speed)
        self.samples, self.steps = int(samples), int(steps)
        self.step_length = step_length
        self.steer_range_deg = steer_range_deg
        self.w_angle, self.w_limit, self.limit = float(w_angle), float(w_limit), math.radians(limit_deg)
        self.speed = float(speed)
        self.weights = weights
        if roll_pitch not in ("nn", "plane"):
            raise ValueError(f"roll_pitch must be 'nn' or 'plane', got {roll_pitch!r}")
        self.roll_pitch = roll_pitch
        self.model: RollPitchModel | None = None

    def options(self) -> dict:
        return {"samples": self.samples, "steps": self.steps, "step_length": self.step_length, "w_angle": self.w_angle, "w_limit": self.w_limit, "limit_deg": math.degrees(self.limit), "roll_pitch": self.roll_pitch}

    def reset(self, env) -> None:
        super().reset(env)
        p = env.params
        self.footprint = Footprint(p, env.terrain)
        path = self.weights or weights_path(env.preset)
        self.model = RollPitchModel.load(path, device=env.device)
        if self.model.x_mean.numel() != self.footprint.num_features:
            raise ValueError(f"{path} expects {self.model.x_mean.numel()} footprint features, the footprint has {self.footprint.num_features}")
        self.ds = self.step_length if self.step_length is not None else 0.2 * p.wheelbase / 0.5
        rng = math.radians(self.steer_range_deg) if self.steer_range_deg is not None else p.max_steer
        steer = torch.linspace(-rng, rng, self.samples) if self.samples > 1 else torch.zeros(1)
        self.steer = steer.to(env.device, torch.float32)
        self._steer_wp = wp.from_torch(self.steer)
        n, S, T = env.num_envs, self.samples, self.steps
        self.feats = torch.zeros(n * S * T, self.footprint.num_features, device=env.device)
        self.poses = torch.zeros(n * S * T, 3, device=env.device)
        self.z = torch.zeros(n * S * T, device=env.device)
        self.rear_to_cg = 0.5 * p.wheelbase + p.cg_x

    def rollout(self, env) -> dict:
        """Roll every sample out; returns ``poses`` (N, S, T, 3), ``z`` (N, S, T) m, ``roll_pitch`` (N, S, T, 2) rad."""
        n, S, T = env.num_envs, self.samples, self.steps
        pos = wp.to_torch(env.state.pos)
        x, y = pos[:, 0].contiguous(), pos[:, 1].contiguous()
        yaw = env.rpy[:, 2].contiguous()
        w = wp.to_torch(env.model.level_weight).contiguous()
        wp.launch(
            PK.bicycle_rollout_kernel, (n, S),
            inputs=[env.terrain.data, wp.from_torch(x), wp.from_torch(y), wp.from_torch(yaw), wp.from_torch(w), self._steer_wp, T, float(self.ds), float(env.params.wheelbase), float(self.rear_to_cg), self.footprint.offsets, self.footprint.inv_scale],
            outputs=[wp.from_torch(self.feats), wp.from_torch(self.poses, dtype=wp.vec3), wp.from_torch(self.z)], device=env.wp_device,
        )
        rp = self.model(self.feats) if self.roll_pitch == "nn" else self.model.plane(self.feats)
        return {"poses": self.poses.view(n, S, T, 3), "z": self.z.view(n, S, T), "roll_pitch": rp.view(n, S, T, 2)}

    def costs(self, env, ro: dict) -> torch.Tensor:
        """Cost of every sample ``(N, S)`` (see the module docstring)."""
        end = ro["poses"][:, :, -1, :2]
        d = torch.linalg.norm(end - env.goals[:, None, :], dim=-1) / (self.steps * self.ds)
        rp = ro["roll_pitch"]
        ang = (rp**2).sum(-1).mean(-1)
        exc = ((rp.abs() - self.limit).clamp(min=0.0) ** 2).sum(-1).mean(-1)
        return d + self.w_angle * ang + self.w_limit * exc

    def plan(self, obs, env) -> torch.Tensor:
        ro = self.rollout(env)
        best = self.costs(env, ro).argmin(dim=1)
        steer = (self.steer[best] / env.params.max_steer).clamp(-1.0, 1.0)
        return torch.stack([steer, torch.full_like(steer, self.speed)], dim=1)
