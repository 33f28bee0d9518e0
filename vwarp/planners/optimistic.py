"""OP, the paper's Optimistic Planner: drive straight at the goal at full speed, assuming flat terrain.

As in the original code: steering = P control on the goal heading error, constant full speed. The
original's gain lies between 0.3 and 1 (steering action per radian of heading error); the default here is
``kp = 1.0``: the steering action saturates (full lock, 30 deg for both presets) at 1 rad (57 deg) of
heading error, and with the HMMWV's 3.4 m wheelbase at 4 m/s the heading converges with a time constant
of ~1.6 s, without overshoot. (``vwarp.train.straight_to_goal`` uses 3/pi = 0.95 per rad.)
"""

from __future__ import annotations

import torch

from .base import Planner, check_gain, check_speed, goal_heading_error, steer_towards


class OptimisticPlanner(Planner):
    """``steering = clamp(kp * heading_error_rad, -1, 1)``, ``speed = speed`` (action units).

    Args:
        kp: steering action per radian of goal heading error (original: 0.3 to 1).
        speed: speed action in [-1, 1] (1 = the preset's max speed: 4 m/s hmmwv, 1 m/s v4w).
    """

    name = "op"

    def __init__(self, kp: float = 1.0, speed: float = 1.0):
        super().__init__()
        self.kp = check_gain("kp", kp)
        self.speed = check_speed(speed)

    def options(self) -> dict:
        return {"kp": self.kp, "speed": self.speed}

    def plan(self, obs, env) -> torch.Tensor:
        steer = steer_towards(goal_heading_error(env), self.kp)
        return torch.stack([steer, torch.full_like(steer, self.speed)], dim=1)
