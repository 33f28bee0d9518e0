"""Manually designed curriculum (the paper's MC baseline): fixed stages of increasing difficulty.

The level range ``0 .. L-1`` (ordered from flat to rugged, paper Eq. 1) is cut into stages, by
default 5 contiguous bands of (nearly) equal size: stage ``k`` holds levels
``[round(k L / 5), round((k + 1) L / 5))``. While in stage ``k`` the curriculum draws levels
uniformly from that band. It leaves stage ``k`` once the success rate over the last ``window``
finished episodes *played on stage k's band* reaches ``thresholds[k]``; episodes of other levels
(e.g. started before the stage changed) do not count, and the window restarts empty in the new
stage. Reaching the last stage's threshold sets :attr:`ManualCurriculum.completed`; sampling
stays on the last stage.

Thresholds: the paper lists ``{1, 1, 0.8, 0.6}`` for five stages (four transitions); the
authors' code uses ``[1, 1, 0.8, 0.6, 0.5]`` (the fifth one ends the curriculum) with a
10-episode evaluation. Both defaults here follow the code: ``thresholds=(1, 1, 0.8, 0.6, 0.5)``,
``window=10``. The number of stages is ``len(thresholds)``.

The stage logic runs in one Warp thread (sequential over the finished episodes, exact window
semantics); no host round trip. Reading :attr:`ManualCurriculum.stage` copies one int to the host.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import warp as wp

from .base import LevelSampler, as_warp

__all__ = ["ManualCurriculum", "DEFAULT_THRESHOLDS"]

#: Stage thresholds of the authors' code (the paper prints the first four).
DEFAULT_THRESHOLDS = (1.0, 1.0, 0.8, 0.6, 0.5)


@wp.kernel
def _band_weights_kernel(
    stage: wp.array(dtype=wp.int32),
    band_lo: wp.array(dtype=wp.int32),
    band_hi: wp.array(dtype=wp.int32),
    weights: wp.array(dtype=wp.float64),
):
    i = wp.tid()
    st = stage[0]
    w = wp.float64(0.0)
    if i >= band_lo[st] and i < band_hi[st]:
        w = wp.float64(1.0)
    weights[i] = w


@wp.kernel
def _stage_update_kernel(
    level_ids: wp.array(dtype=wp.int64),
    successes: wp.array(dtype=wp.float32),
    count: int,
    band_lo: wp.array(dtype=wp.int32),
    band_hi: wp.array(dtype=wp.int32),
    thresholds: wp.array(dtype=wp.float64),
    num_stages: int,
    window: int,
    ring: wp.array(dtype=wp.int32),
    win: wp.array(dtype=wp.int32),  # [filled, position, successes in window]
    stage: wp.array(dtype=wp.int32),
    completed: wp.array(dtype=wp.int32),
):
    # one thread: episodes are processed in the order given
    for j in range(count):
        st = stage[0]
        lvl = level_ids[j]
        if lvl < wp.int64(band_lo[st]) or lvl >= wp.int64(band_hi[st]):
            continue
        s = int(0)
        if successes[j] > 0.5:
            s = 1
        filled = win[0]
        pos = win[1]
        total = win[2]
        if filled == window:
            total = total - ring[pos]
        else:
            filled = filled + 1
        ring[pos] = s
        total = total + s
        pos = (pos + 1) % window
        win[0] = filled
        win[1] = pos
        win[2] = total
        if filled == window:
            if wp.float64(total) >= thresholds[st] * wp.float64(window) - wp.float64(1.0e-9):
                if st < num_stages - 1:
                    stage[0] = st + 1
                    win[0] = 0
                    win[1] = 0
                    win[2] = 0
                else:
                    completed[0] = 1


class ManualCurriculum(LevelSampler):
    """Stages of increasing difficulty, advanced on the recent success rate (see module doc).

    Args:
        num_levels: number of levels ``L`` (at least the number of stages when ``bands`` is None).
        thresholds: success rate needed to leave each stage, one per stage, each in ``[0, 1]``.
        window: number of recent episodes of the current stage the success rate is taken over.
        bands: optional ``[(lo, hi), ...]``, one half-open level range per stage (non-empty,
            inside ``[0, L)``); default: equal contiguous bands in level order.
        device: Warp device.
        seed: seed of the sampling stream.

    State (Warp arrays): ``stage`` ``(1,)`` int32, the success window (ring buffer ``(window,)``
    int32 and ``[filled, position, successes]``), ``completed`` ``(1,)`` int32.
    """

    name = "manual"

    def __init__(
        self,
        num_levels: int,
        thresholds: Sequence[float] = DEFAULT_THRESHOLDS,
        window: int = 10,
        bands: Sequence[tuple[int, int]] | None = None,
        device=None,
        seed: int = 0,
    ):
        super().__init__(num_levels, device=device, seed=seed)
        thr = [float(t) for t in thresholds]
        if not thr or not all(0.0 <= t <= 1.0 for t in thr):
            raise ValueError(f"thresholds must be a non-empty list of rates in [0, 1], got {thresholds}")
        if int(window) != window or window < 1:
            raise ValueError(f"window must be a positive integer, got {window}")
        S, L = len(thr), self.num_levels
        if bands is None:
            if L < S:
                raise ValueError(f"{S} stages need at least {S} levels, got {L}")
            edges = [int(round(k * L / S)) for k in range(S + 1)]
            bands = [(edges[k], edges[k + 1]) for k in range(S)]
        bands = [(int(lo), int(hi)) for lo, hi in bands]
        if len(bands) != S:
            raise ValueError(f"got {len(bands)} bands for {S} thresholds")
        for lo, hi in bands:
            if not 0 <= lo < hi <= L:
                raise ValueError(f"band [{lo}, {hi}) is empty or outside [0, {L})")
        self.thresholds = tuple(thr)
        self.window = int(window)
        self.bands = tuple(bands)
        dev = self.device
        self._thresholds = wp.array(np.asarray(thr, dtype=np.float64), dtype=wp.float64, device=dev)
        self._band_lo = wp.array(np.asarray([b[0] for b in bands], dtype=np.int32), dtype=wp.int32, device=dev)
        self._band_hi = wp.array(np.asarray([b[1] for b in bands], dtype=np.int32), dtype=wp.int32, device=dev)
        self._stage = wp.zeros(1, dtype=wp.int32, device=dev)
        self._completed = wp.zeros(1, dtype=wp.int32, device=dev)
        self._ring = wp.zeros(self.window, dtype=wp.int32, device=dev)
        self._win = wp.zeros(3, dtype=wp.int32, device=dev)

    @property
    def num_stages(self) -> int:
        return len(self.thresholds)

    @property
    def stage(self) -> int:
        """Current stage ``0 .. num_stages-1`` (host copy: synchronises)."""
        return int(self._stage.numpy()[0])

    @property
    def completed(self) -> bool:
        """Whether the last stage's threshold was reached (host copy: synchronises)."""
        return bool(self._completed.numpy()[0])

    def _prepare_weights(self) -> None:
        wp.launch(_band_weights_kernel, dim=self.num_levels, inputs=[self._stage, self._band_lo, self._band_hi, self._weights], device=self.device)

    def update(self, level_ids, scores=None, successes=None) -> None:
        """Feed finished episodes to the stage logic.

        Args:
            level_ids: ``(B,)`` int levels of the finished episodes, in the order they finished.
            scores: ignored (may be ``None``).
            successes: ``(B,)`` bool / 0-1 float, required.

        Raises:
            ValueError: if ``successes`` is missing or its length differs from ``level_ids``.
        """
        if successes is None:
            raise ValueError("ManualCurriculum.update needs successes")
        ids, keep_ids = as_warp(level_ids, wp.int64, self.device, "level_ids")
        succ, keep_s = as_warp(successes, wp.float32, self.device, "successes")
        B = ids.shape[0]
        if succ.shape[0] != B:
            raise ValueError(f"successes has {succ.shape[0]} entries, level_ids {B}")
        if B == 0:
            return
        wp.launch(
            _stage_update_kernel,
            dim=1,
            inputs=[ids, succ, B, self._band_lo, self._band_hi, self._thresholds, self.num_stages, self.window, self._ring, self._win, self._stage, self._completed],
            device=self.device,
        )
        self._record_episodes(ids, succ)
        del keep_ids, keep_s

    def stats(self):
        """Base statistics plus ``"stage"`` ``(1,)`` int32, ``"completed"`` ``(1,)`` int32 and
        ``"window_success_rate"`` ``(1,)`` float64 (over the filled part of the window)."""
        out = super().stats()
        out["stage"] = wp.to_torch(self._stage).clone()
        out["completed"] = wp.to_torch(self._completed).clone()
        win = wp.to_torch(self._win).to(float)
        out["window_success_rate"] = (win[2] / win[0].clamp(min=1)).reshape(1)
        return out

    def _config(self) -> dict[str, Any]:
        return {"thresholds": list(self.thresholds), "window": self.window, "bands": [list(b) for b in self.bands]}

    def _state_arrays(self):
        arrays = super()._state_arrays()
        arrays.update({"stage": self._stage, "completed": self._completed, "ring": self._ring, "window_state": self._win})
        return arrays
