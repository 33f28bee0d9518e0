"""Uniform level sampling: the paper's Vanilla RL (VR) baseline, "randomly selected terrain"."""

from __future__ import annotations

import warp as wp

from .base import LevelSampler, as_warp

__all__ = ["UniformSampler"]


class UniformSampler(LevelSampler):
    """Every level with probability ``1 / L``, independent of the episodes' outcomes.

    Args:
        num_levels: number of levels ``L``.
        device: Warp device.
        seed: seed of the sampling stream.
    """

    name = "uniform"

    def __init__(self, num_levels: int, device=None, seed: int = 0):
        super().__init__(num_levels, device=device, seed=seed)
        self._weights.fill_(1.0)
        wp.utils.array_scan(self._weights, self._cdf, inclusive=True)

    def _prepare_weights(self) -> None:
        pass  # constant

    def _prepare_cdf(self) -> None:
        pass  # constant

    def update(self, level_ids, scores=None, successes=None) -> None:
        """Count the finished episodes (for :meth:`stats`); the distribution never changes.

        Args:
            level_ids: ``(B,)`` int levels of the finished episodes.
            scores: ignored (may be ``None``).
            successes: optional ``(B,)`` bool / 0-1 float.
        """
        ids, keep = as_warp(level_ids, wp.int64, self.device, "level_ids")
        self._record_episodes(ids, successes)
        del keep
