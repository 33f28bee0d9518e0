"""The level-sampler interface shared by every curriculum, and the Warp kernels it is built on.

A *level* is an integer id ``0 .. num_levels - 1`` (the terrain index ``i`` of paper Eq. 1, ordered
from flat to rugged). A sampler hands out levels to environments at reset and learns from the
episodes that finished.

Conventions at the interface
----------------------------
* Level ids going in and out are **torch int64 tensors on the sampler's device** (the torch view
  of the Warp device, see :func:`warp.device_to_torch`). The env shares them with its kernels
  through ``wp.from_torch`` without copies. ``update()`` also accepts Warp arrays, numpy arrays
  and lists (converted; int32 or int64).
* Scores are float tensors ``(B,)``; successes are bool / 0-1 float tensors ``(B,)``.
* Internal state lives in Warp arrays on the device. Nothing on the hot path (``sample``,
  ``resample_``, ``update``, ``probabilities``) waits on the device or copies to the host: the
  random stream position and the episode counter are device arrays too, so ``resample_`` can be
  recorded in a CUDA graph and each replay draws fresh numbers (``sample(num)`` and ``update``
  allocate, so they stay outside graphs).
* Sampling is deterministic given the sampler's seed: each draw uses Warp's counter-based RNG
  seeded by ``(seed, call index, thread index)``, and the probabilities are computed with
  deterministic float64 prefix sums. Reseed with :meth:`LevelSampler.manual_seed` or the
  ``seed=`` argument of :meth:`LevelSampler.sample`.
* ``state_dict()`` holds only CPU tensors and plain Python values, so a checkpoint written with
  ``torch.save`` loads with ``torch.load(..., weights_only=True)`` on any machine.

Bookkeeping common to all samplers (device arrays, exposed by :meth:`LevelSampler.stats`):
``episodes_sampled`` (one counter, the ``n`` of paper Eq. 6), ``sample_counts[i]`` (times level
``i`` was handed out), ``last_sampled[i]`` (value of ``episodes_sampled`` right after level ``i``
was last handed out: the ``v_i`` of Eq. 6), ``episode_counts[i]`` and ``success_counts[i]``
(finished episodes and successes reported through ``update``).

Several processes (multi-GPU)
-----------------------------
All state is either a sum/count (``sample_counts``, ``episode_counts``, ``success_counts``) or
a deterministic function of the ordered stream of ``update`` and "sampled" events. Two ways to
keep ranks consistent, both supported by the interface:

1. *Same stream on every rank* (exact): give every rank the same seed, all-gather the finished
   episodes' ``(level_ids, scores, successes)`` in rank order and call ``update`` with the
   concatenation on every rank; draw with ``record=False`` and all-gather the drawn ids, then call
   :meth:`LevelSampler.note_sampled` with the concatenation (or draw the global batch on every
   rank and take the rank's slice). Every rank then holds identical state.
2. *Rank 0 decides*: only rank 0 keeps a sampler; it receives the gathered episodes and
   broadcasts drawn ids. Simpler, one more collective per reset.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch
import warp as wp

from ..checks import is_integer

__all__ = ["LevelSampler", "as_warp", "torch_device_of"]

_INT32_MAX = 2**31 - 1


def torch_device_of(device) -> torch.device:
    """The torch device that views the memory of Warp device ``device`` (``"cpu"``, ``"cuda:0"`` ...)."""
    return torch.device(wp.device_to_torch(wp.get_device(device)))


def as_warp(x, dtype, device, name: str = "array") -> tuple[wp.array, Any]:
    """Flatten ``x`` to a contiguous 1-D Warp array of ``dtype`` on ``device``.

    Args:
        x: torch tensor, Warp array, numpy array or sequence, any shape (flattened).
        dtype: Warp scalar dtype (``wp.int64``, ``wp.float32``, ...).
        device: Warp device.
        name: used in error messages.

    Returns:
        ``(array, keepalive)``: the Warp array (a zero-copy view when ``x`` already is a contiguous
        torch tensor of the right dtype and device) and an object to keep referenced while the
        array is in use.
    """
    device = wp.get_device(device)
    tdev = torch_device_of(device)
    tdtype = wp.dtype_to_torch(dtype)
    if isinstance(x, wp.array):
        if x.device != device:
            raise ValueError(f"{name} is on Warp device {x.device}, expected {device}")
        if x.dtype == dtype and x.ndim == 1 and x.is_contiguous:
            return x, None
        x = wp.to_torch(x)
    if not isinstance(x, torch.Tensor):
        x = torch.as_tensor(np.asarray(x))
    if not tdtype.is_floating_point and tdtype != torch.bool and (x.is_floating_point() or x.dtype == torch.bool):
        if x.dtype == torch.bool or not bool(torch.all(x == torch.round(x))):  # 1.7 would become level 1 (a mask, level 0 or 1)
            raise TypeError(f"{name} must hold integers, got {x.dtype} values" + (" (a boolean mask?)" if x.dtype == torch.bool else ""))
    t = x.detach().reshape(-1).to(device=tdev, dtype=tdtype).contiguous()
    return wp.from_torch(t, dtype=dtype), t


# ---------------------------------------------------------------------------------------------
# Kernels shared by all samplers
# ---------------------------------------------------------------------------------------------


@wp.kernel
def _draw_kernel(
    cdf: wp.array(dtype=wp.float64),
    num_levels: int,
    seed: int,
    rng_calls: wp.array(dtype=wp.int32),
    mask: wp.array(dtype=wp.bool),
    use_mask: int,
    record: int,
    out: wp.array(dtype=wp.int64),
    episodes_sampled: wp.array(dtype=wp.int64),
    drawn: wp.array(dtype=wp.int32),
    sample_counts: wp.array(dtype=wp.int64),
):
    """Inverse-CDF draw of one level per thread from the unnormalised cumulative weights ``cdf``."""
    tid = wp.tid()
    if use_mask != 0:
        if not mask[tid]:
            return
    # A stream per (seed, call), a sub-stream per thread: reproducible and independent of timing.
    call_state = wp.rand_init(seed, rng_calls[0])
    state = wp.rand_init(wp.int32(call_state), tid)
    a = wp.randu(state) >> wp.uint32(5)
    b = wp.randu(state) >> wp.uint32(6)
    # 53-bit uniform in [0, 1)
    u = (wp.float64(a) * wp.float64(67108864.0) + wp.float64(b)) / wp.float64(9007199254740992.0)
    r = u * cdf[num_levels - 1]
    # smallest index with cdf[idx] > r (levels of zero probability are never chosen)
    lo = int(0)
    hi = num_levels - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[mid] > r:
            hi = mid
        else:
            lo = mid + 1
    out[tid] = wp.int64(lo)
    if record != 0:
        wp.atomic_add(episodes_sampled, 0, wp.int64(1))
        wp.atomic_add(sample_counts, lo, wp.int64(1))
        drawn[lo] = 1


@wp.kernel
def _mark_kernel(
    level_ids: wp.array(dtype=wp.int64),
    num_levels: int,
    episodes_sampled: wp.array(dtype=wp.int64),
    drawn: wp.array(dtype=wp.int32),
    sample_counts: wp.array(dtype=wp.int64),
):
    """Record externally chosen levels as sampled (ids outside ``[0, num_levels)`` are ignored)."""
    tid = wp.tid()
    lvl = level_ids[tid]
    if lvl < wp.int64(0) or lvl >= wp.int64(num_levels):
        return
    wp.atomic_add(episodes_sampled, 0, wp.int64(1))
    wp.atomic_add(sample_counts, int(lvl), wp.int64(1))
    drawn[int(lvl)] = 1


@wp.kernel
def _stamp_kernel(
    drawn: wp.array(dtype=wp.int32),
    episodes_sampled: wp.array(dtype=wp.int64),
    last_sampled: wp.array(dtype=wp.int64),
):
    """``last_sampled[i] = episodes_sampled`` for the levels drawn in this call; clear the marks."""
    i = wp.tid()
    if drawn[i] != 0:
        last_sampled[i] = episodes_sampled[0]
        drawn[i] = 0


@wp.kernel
def _advance_rng_kernel(rng_calls: wp.array(dtype=wp.int32)):
    rng_calls[0] = rng_calls[0] + 1


@wp.kernel
def _record_episodes_kernel(
    level_ids: wp.array(dtype=wp.int64),
    successes: wp.array(dtype=wp.float32),
    use_successes: int,
    num_levels: int,
    episode_counts: wp.array(dtype=wp.int64),
    success_counts: wp.array(dtype=wp.int64),
):
    tid = wp.tid()
    lvl = level_ids[tid]
    if lvl < wp.int64(0) or lvl >= wp.int64(num_levels):
        return
    wp.atomic_add(episode_counts, int(lvl), wp.int64(1))
    if use_successes != 0:
        if successes[tid] > 0.5:
            wp.atomic_add(success_counts, int(lvl), wp.int64(1))


# ---------------------------------------------------------------------------------------------
# Interface
# ---------------------------------------------------------------------------------------------


class LevelSampler(ABC):
    """Hands out level ids to environments and learns from finished episodes.

    Subclasses implement :meth:`_prepare_weights` (fill ``self._weights``, shape
    ``(num_levels,)`` float64 on the device, with the non-negative, unnormalised sampling weights
    of the next draw; the base class turns them into a prefix sum for inverse-CDF draws),
    :meth:`update`, and extend :meth:`state_dict` / :meth:`load_state_dict` / :meth:`stats`.

    Args:
        num_levels: number of levels ``L`` (ids ``0 .. L-1``).
        device: Warp device (``"cpu"``, ``"cuda:0"``, a ``wp.Device``; ``None`` = Warp's default).
        seed: seed of the sampling stream (any int; reduced modulo ``2**31 - 1``).

    Attributes:
        name: the factory name of the sampler (``"vs"``, ``"uniform"``, ``"manual"``).
        num_levels: ``L``.
        device: the ``wp.Device`` holding the state.
        torch_device: the matching ``torch.device``.
        seed: current seed.
    """

    name: str = "base"

    def __init__(self, num_levels: int, device=None, seed: int = 0):
        if int(num_levels) != num_levels or num_levels < 1:
            raise ValueError(f"num_levels must be a positive integer, got {num_levels}")
        self.num_levels = int(num_levels)
        self.device = wp.get_device(device)
        self.torch_device = torch_device_of(self.device)
        self.seed = int(seed) % _INT32_MAX
        L, dev = self.num_levels, self.device
        self._rng_calls = wp.zeros(1, dtype=wp.int32, device=dev)
        self._episodes_sampled = wp.zeros(1, dtype=wp.int64, device=dev)
        self._drawn = wp.zeros(L, dtype=wp.int32, device=dev)
        self._sample_counts = wp.zeros(L, dtype=wp.int64, device=dev)
        self._last_sampled = wp.zeros(L, dtype=wp.int64, device=dev)
        self._episode_counts = wp.zeros(L, dtype=wp.int64, device=dev)
        self._success_counts = wp.zeros(L, dtype=wp.int64, device=dev)
        self._weights = wp.zeros(L, dtype=wp.float64, device=dev)
        self._cdf = wp.zeros(L, dtype=wp.float64, device=dev)
        self._dummy_mask = wp.zeros(1, dtype=wp.bool, device=dev)

    # --- to implement ---------------------------------------------------------------------

    @abstractmethod
    def _prepare_weights(self) -> None:
        """Fill ``self._weights`` (``(L,)`` float64, device) with the sampling weights."""

    def _prepare_cdf(self) -> None:
        self._prepare_weights()
        wp.utils.array_scan(self._weights, self._cdf, inclusive=True)

    @abstractmethod
    def update(self, level_ids, scores, successes=None) -> None:
        """Learn from episodes that just finished.

        Args:
            level_ids: ``(B,)`` int level of each finished episode, in the order they finished
                (the order matters for score smoothing); ids outside ``[0, L)`` are ignored.
            scores: ``(B,)`` float episode scores (e.g. from
                :class:`vwarp.learn.scores.EpisodeScoreAccumulator`); samplers that do not use
                scores accept ``None``.
            successes: optional ``(B,)`` bool / 0-1 float, whether each episode reached the goal.
        """

    # --- sampling ---------------------------------------------------------------------------

    def probabilities(self) -> torch.Tensor:
        """The distribution the next draw uses.

        Returns:
            ``(L,)`` float64 torch tensor on the device, summing to 1 (a fresh copy).
        """
        self._prepare_weights()
        w = wp.to_torch(self._weights)
        return w / w.sum()

    def manual_seed(self, seed: int) -> None:
        """Restart the sampling stream from ``seed``."""
        self.seed = int(seed) % _INT32_MAX
        self._rng_calls.zero_()

    def sample(self, num: int, *, seed: int | None = None, record: bool = True) -> torch.Tensor:
        """Draw ``num`` levels i.i.d. from :meth:`probabilities`.

        Args:
            num: how many levels (e.g. the number of environments being reset).
            seed: if given, restart the sampling stream from this seed first (see
                :meth:`manual_seed`).
            record: count the draws as sampled episodes (staleness, ``sample_counts``). Pass
                ``False`` when the draw may not be used, then call :meth:`note_sampled`.

        Returns:
            ``(num,)`` int64 torch tensor of level ids on the device.
        """
        if not is_integer(num) or num < 0:
            raise ValueError(f"num must be a non-negative integer, got {num!r}")
        out = torch.empty(int(num), dtype=torch.int64, device=self.torch_device)
        self._draw(out, None, seed, record)
        return out

    def resample_(self, level_ids: torch.Tensor, mask: torch.Tensor | None = None, *, seed: int | None = None, record: bool = True) -> torch.Tensor:
        """Draw new levels in place for the environments where ``mask`` is true (all if ``None``).

        No host round trip: the number of resets need not be known on the host.

        Args:
            level_ids: ``(N,)`` contiguous int64 torch tensor on the device, one level per env;
                entries where ``mask`` is false are left unchanged.
            mask: ``(N,)`` bool (or 0/1 integer) tensor, numpy array or sequence, or ``None``.
            seed, record: as in :meth:`sample`.

        Returns:
            ``level_ids`` (modified in place).
        """
        if not (isinstance(level_ids, torch.Tensor) and level_ids.dtype == torch.int64 and level_ids.is_contiguous() and level_ids.dim() == 1):
            raise TypeError("level_ids must be a contiguous 1-D int64 torch tensor")
        if level_ids.device != self.torch_device:
            raise ValueError(f"level_ids is on {level_ids.device}, the sampler on {self.torch_device}")
        if mask is not None:
            if not isinstance(mask, torch.Tensor):
                mask = torch.as_tensor(np.asarray(mask))
            if mask.is_floating_point() or mask.is_complex():
                raise TypeError(f"mask must be boolean (or 0/1 integers; True where an env draws a new level), got {mask.dtype}")
            if mask.shape != level_ids.shape:
                raise ValueError(f"mask shape {tuple(mask.shape)} differs from level_ids shape {tuple(level_ids.shape)}")
            mask = mask.to(device=self.torch_device, dtype=torch.bool).contiguous()
        self._draw(level_ids, mask, seed, record)
        return level_ids

    def note_sampled(self, level_ids) -> None:
        """Record levels handed out by someone else (another rank, an evaluation script) as sampled.

        Args:
            level_ids: ``(B,)`` int levels; out-of-range ids are ignored.
        """
        ids, keep = as_warp(level_ids, wp.int64, self.device, "level_ids")
        if ids.shape[0] == 0:
            return
        wp.launch(_mark_kernel, dim=ids.shape[0], inputs=[ids, self.num_levels, self._episodes_sampled, self._drawn, self._sample_counts], device=self.device)
        wp.launch(_stamp_kernel, dim=self.num_levels, inputs=[self._drawn, self._episodes_sampled, self._last_sampled], device=self.device)
        del keep

    def _draw(self, out: torch.Tensor, mask: torch.Tensor | None, seed: int | None, record: bool) -> None:
        if seed is not None:
            self.manual_seed(seed)
        n = out.shape[0]
        if n == 0:
            return
        self._prepare_cdf()
        out_wp = wp.from_torch(out, dtype=wp.int64)
        mask_wp = wp.from_torch(mask, dtype=wp.bool) if mask is not None else self._dummy_mask
        wp.launch(
            _draw_kernel,
            dim=n,
            inputs=[
                self._cdf,
                self.num_levels,
                self.seed,
                self._rng_calls,
                mask_wp,
                int(mask is not None),
                int(bool(record)),
                out_wp,
                self._episodes_sampled,
                self._drawn,
                self._sample_counts,
            ],
            device=self.device,
        )
        wp.launch(_advance_rng_kernel, dim=1, inputs=[self._rng_calls], device=self.device)
        if record:
            wp.launch(_stamp_kernel, dim=self.num_levels, inputs=[self._drawn, self._episodes_sampled, self._last_sampled], device=self.device)

    def _record_episodes(self, ids: wp.array, successes) -> None:
        """Count finished episodes (and successes) per level; ``ids`` is a Warp int64 array."""
        if ids.shape[0] == 0:
            return
        if successes is not None:
            succ, keep = as_warp(successes, wp.float32, self.device, "successes")
            if succ.shape[0] != ids.shape[0]:
                raise ValueError(f"successes has {succ.shape[0]} entries, level_ids {ids.shape[0]}")
        else:
            succ, keep = wp.zeros(1, dtype=wp.float32, device=self.device), None
        wp.launch(
            _record_episodes_kernel,
            dim=ids.shape[0],
            inputs=[ids, succ, int(successes is not None), self.num_levels, self._episode_counts, self._success_counts],
            device=self.device,
        )
        del keep

    # --- inspection and checkpoints ---------------------------------------------------------

    def stats(self) -> dict[str, torch.Tensor]:
        """Device tensors describing the sampler, for logging and the viewer (copies).

        Returns:
            ``{"probabilities": (L,) float64, "sample_counts": (L,) int64, "last_sampled": (L,)
            int64, "episode_counts": (L,) int64, "success_counts": (L,) int64,
            "episodes_sampled": (1,) int64}`` plus sampler-specific entries.
        """
        return {
            "probabilities": self.probabilities(),
            "sample_counts": wp.to_torch(self._sample_counts).clone(),
            "last_sampled": wp.to_torch(self._last_sampled).clone(),
            "episode_counts": wp.to_torch(self._episode_counts).clone(),
            "success_counts": wp.to_torch(self._success_counts).clone(),
            "episodes_sampled": wp.to_torch(self._episodes_sampled).clone(),
        }

    def _config(self) -> dict[str, Any]:
        """Plain-Python constructor arguments, stored in the state dict for reference."""
        return {}

    def _state_arrays(self) -> dict[str, wp.array]:
        """Warp arrays saved by :meth:`state_dict` (subclasses add theirs)."""
        return {
            "rng_calls": self._rng_calls,
            "episodes_sampled": self._episodes_sampled,
            "sample_counts": self._sample_counts,
            "last_sampled": self._last_sampled,
            "episode_counts": self._episode_counts,
            "success_counts": self._success_counts,
        }

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume sampling exactly.

        Returns:
            dict of plain Python values (``"sampler"``, ``"num_levels"``, ``"seed"``, ``"config"``)
            and CPU torch tensors (one per state array); safe for ``torch.load(weights_only=True)``.
        """
        state: dict[str, Any] = {"sampler": self.name, "num_levels": self.num_levels, "seed": self.seed, "config": self._config()}
        for key, arr in self._state_arrays().items():
            state[key] = wp.to_torch(arr).detach().to("cpu").clone()
        return state

    def load_state_dict(self, state: dict[str, Any], keep_seed: bool = False) -> None:
        """Restore what :meth:`state_dict` returned (on any device).

        Args:
            state: a :meth:`state_dict`.
            keep_seed: keep this sampler's own seed instead of the saved one. A data-parallel run saves rank
                0's sampler only; the other ranks resume with it but must keep their own seeds, or every rank
                would draw the same levels from then on.

        Raises:
            ValueError: if the state belongs to another kind of sampler, another level count or other
                settings (``config``: alpha, beta, ...), or lacks an array.
        """
        if state.get("sampler") != self.name:
            raise ValueError(f"state dict is for sampler {state.get('sampler')!r}, this is {self.name!r}")
        if int(state.get("num_levels", -1)) != self.num_levels:
            raise ValueError(f"state dict has {state.get('num_levels')} levels, this sampler {self.num_levels}")
        saved_cfg, cfg = state.get("config"), self._config()
        if saved_cfg is not None:
            diff = {k: (saved_cfg.get(k), v) for k, v in cfg.items() if k in saved_cfg and saved_cfg[k] != v}
            if diff:
                raise ValueError("state dict has other sampler settings: " + ", ".join(f"{k} {a!r} (this sampler: {b!r})" for k, (a, b) in diff.items()))
        arrays = self._state_arrays()
        missing = [k for k in arrays if k not in state]
        if missing:
            raise ValueError(f"state dict lacks {missing}")
        for key, arr in arrays.items():
            src = torch.as_tensor(state[key])
            dst = wp.to_torch(arr)
            if tuple(src.shape) != tuple(dst.shape):
                raise ValueError(f"state {key!r} has shape {tuple(src.shape)}, expected {tuple(dst.shape)}")
            dst.copy_(src.to(device=dst.device, dtype=dst.dtype))
        if not keep_seed:
            self.seed = int(state["seed"]) % _INT32_MAX
        self._drawn.zero_()

    def __repr__(self) -> str:
        cfg = ", ".join(f"{k}={v!r}" for k, v in self._config().items())
        return f"{type(self).__name__}(num_levels={self.num_levels}, device={self.device}{', ' + cfg if cfg else ''})"
