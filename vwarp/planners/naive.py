"""NP, the paper's Naive Planner: steer towards the front column of the patch that is most level with the robot.

Exactly the original's rule, on the env's heading-aligned 64 x 64 patch (``obs["patch"]``, see
:mod:`vwarp.env.patch`: axis 0 = forward, row 63 the frontmost; axis 1 = left, column 63 the leftmost):

1. The front half (rows 32..63) is split across the left-right axis into 5 columns of 13, 13, 12, 13,
   13 pixels (pixel columns [0, 13), [13, 26), [26, 38), [38, 51), [51, 64): right to left).
2. The *current elevation* is the mean of the 2 x 2 pixels at the patch centre (the ground under the
   robot's CG). The chosen column is the one whose mean elevation is closest to it; ties (within
   ``tie_tol`` of the patch's half height range) are broken by the smaller elevation variance, and
   remaining ties (e.g. flat ground, where every column is equal) by the column closest to the goal
   direction.
3. Column directions are the bearings, from the robot, of the centres of the column bands:
   ``atan2(v_k, u)``, ``u = L/4`` the forward offset of the front half's centre and ``v_k`` the lateral
   offset of band ``k``'s centre (patch side ``L``). For the 64-px patch of either preset this is
   -57.9, -38.0, 0, +38.0, +57.9 deg (right to left).
4. Target heading (relative to the robot, rad) = ``0.25 * column direction + 0.75 * goal direction``
   (the goal direction is the heading error); steering = ``clamp(kp * target, -1, 1)``; constant full speed.

Any normalisation of the patch that is affine per patch (the env's ``"minmax"``, ``"relative"`` or
``"none"``) gives the same choices, since only differences within one patch are compared.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .base import Planner, check_gain, check_speed, goal_heading_error, steer_towards

#: Pixel boundaries of the 5 columns across a 64-px patch (right to left).
COLUMN_EDGES = (0, 13, 26, 38, 51, 64)


def column_edges(pixels: int = 64) -> tuple:
    """:data:`COLUMN_EDGES` scaled to a patch of ``pixels`` pixels."""
    return COLUMN_EDGES if pixels == 64 else tuple(int(round(e * pixels / 64)) for e in COLUMN_EDGES)


def column_directions(pixels: int = 64, edges=COLUMN_EDGES) -> np.ndarray:
    """Bearings (rad, + = left) of the column band centres seen from the patch centre, ``(5,)``.

    Independent of the metric patch size: ``atan2(v_k, L / 4)`` with ``v_k`` in units of ``L``.
    """
    centres = np.array([0.5 * (a + b) for a, b in zip(edges[:-1], edges[1:])])  # in pixels (edge positions)
    v = centres / pixels - 0.5  # lateral offset / L
    return np.arctan2(v, 0.25)


class NaivePlanner(Planner):
    """The original's naive planner (see the module docstring).

    Args:
        kp: steering action per radian of target heading (as :class:`~vwarp.planners.OptimisticPlanner`).
        speed: speed action in [-1, 1].
        column_weight: weight of the column direction in the target heading (original 0.25; the goal
            direction gets ``1 - column_weight``).
        tie_tol: two columns tie when their elevation differences differ by at most this fraction of the
            patch's half height range (minmax patches: of 1).
    """

    name = "np"

    def __init__(self, kp: float = 1.0, speed: float = 1.0, column_weight: float = 0.25, tie_tol: float = 1e-3):
        super().__init__()
        if not 0.0 <= column_weight <= 1.0:
            raise ValueError(f"column_weight must lie in [0, 1], got {column_weight}")
        if not (math.isfinite(tie_tol) and tie_tol >= 0):
            raise ValueError(f"tie_tol must be a finite non-negative fraction, got {tie_tol}")
        self.kp, self.speed, self.column_weight, self.tie_tol = check_gain("kp", kp), check_speed(speed), float(column_weight), float(tie_tol)
        self._dirs = None

    def options(self) -> dict:
        return {"kp": self.kp, "speed": self.speed, "column_weight": self.column_weight}

    def reset(self, env) -> None:
        super().reset(env)
        self._dirs = None

    def choose_columns(self, patch: torch.Tensor, goal_err: torch.Tensor) -> torch.Tensor:
        """Index (0 = rightmost .. 4 = leftmost) of the chosen column per patch; ``patch`` ``(N, 1, P, P)``."""
        p = patch[:, 0].float()
        P = p.shape[-1]
        edges = column_edges(P)
        front = p[:, P // 2 :, :]
        c0 = P // 2 - 1
        current = p[:, c0 : c0 + 2, c0 : c0 + 2].mean(dim=(1, 2))
        means = torch.stack([front[:, :, a:b].mean(dim=(1, 2)) for a, b in zip(edges[:-1], edges[1:])], 1)
        var = torch.stack([front[:, :, a:b].var(dim=(1, 2), unbiased=False) for a, b in zip(edges[:-1], edges[1:])], 1)
        diff = (means - current[:, None]).abs()
        half_range = 0.5 * (p.amax(dim=(1, 2)) - p.amin(dim=(1, 2)))
        tol = self.tie_tol * half_range.clamp(min=1e-12)[:, None]
        best = diff.min(dim=1, keepdim=True).values
        cand = diff <= best + tol
        vbest = torch.where(cand, var, torch.full_like(var, math.inf)).min(dim=1, keepdim=True).values
        vtol = self.tie_tol * half_range.clamp(min=1e-12)[:, None] ** 2
        cand &= var <= vbest + vtol
        dirs = self._directions(P, edges, p.device)
        gap = (dirs[None, :] - goal_err[:, None]).abs()
        gap = torch.where(cand, gap, torch.full_like(gap, math.inf))
        return gap.argmin(dim=1)

    def _directions(self, P, edges, device) -> torch.Tensor:
        if self._dirs is None or self._dirs.device != device or self._dirs.numel() != len(edges) - 1:
            self._dirs = torch.as_tensor(column_directions(P, edges), dtype=torch.float32, device=device)
        return self._dirs

    def plan(self, obs, env) -> torch.Tensor:
        goal_err = goal_heading_error(env)
        patch = obs["patch"]
        col = self.choose_columns(patch, goal_err)
        P = patch.shape[-1]
        dirs = self._directions(P, column_edges(P), patch.device)
        target = self.column_weight * dirs[col] + (1.0 - self.column_weight) * goal_err
        steer = steer_towards(target, self.kp)
        return torch.stack([steer, torch.full_like(steer, self.speed)], dim=1)
