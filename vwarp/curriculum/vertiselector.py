r"""VertiSelector (paper Sec. III-D): rank- and staleness-prioritised level replay, on a Warp device.

The sampler keeps, per level ``i``, a score ``u_i`` (learning potential of the most recent
episodes, e.g. mean |GAE|) and ``v_i``, the value of the episode counter ``n`` when level ``i``
was last handed out. The replay distribution over the *seen* levels (those with a score) is
paper Eq. 3:

.. math::  q_\text{replay} = (1 - \alpha)\, q_u + \alpha\, q_v

**Score distribution** ``q_u`` (Eq. 5), rank-based with ``rank = 1`` for the highest score:

* ``rank_form="temperature"`` (default): ``q_u(i) ∝ rank_i^(-1/β)``. This is what the authors'
  code and Prioritized Level Replay (PLR, Jiang et al. 2021) compute — ``β`` is a temperature —
  and what the paper's ``β = 0.1`` was tuned for (it makes ``q_u`` sharply peaked: weights
  ``1, 2^-10, 3^-10, ...``). ``β = 0`` is the greedy limit: all of ``q_u`` on rank 1.
* ``rank_form="literal"``: ``q_u(i) ∝ rank_i^(-β)`` exactly as Eq. 5 is printed. With
  ``β = 0.1`` this is nearly uniform (``100^-0.1 ≈ 0.63``); ``β = 0`` is uniform over seen levels.

Ties in score are broken **by level index**: among equal scores, the lower level id gets the
better (smaller) rank. Ranks are computed on the device with Warp's stable radix sort of
``-u`` over the level ids ``0 .. L-1``.

**Staleness distribution** ``q_v`` (Eq. 6): ``q_v(i) ∝ n - v_i`` over the seen levels, where
``n`` is the number of episodes handed out so far (all levels, counted per environment reset)
and ``v_i`` the value of ``n`` just after level ``i`` was last handed out (0 if never), so a level
handed out in the latest call has staleness 0. If every seen level has staleness 0, ``q_v`` is
uniform over the seen levels. All draws of one ``sample`` call share one distribution (PLR
updates staleness after every single draw; with thousands of envs per call that is neither
possible in parallel nor different in effect).

**Unseen levels** (never scored) have no rank. As in PLR and the authors' code, they are explored
with a *replay decision*: with probability ``p_replay`` a level is drawn from ``q_replay``
(seen levels), otherwise uniformly from the unseen ones, so the full distribution is

.. math::  q(i) = p_\text{replay}\, q_\text{replay}(i)\ [i\ \text{seen}]
                 + (1 - p_\text{replay}) / n_\text{unseen}\ [i\ \text{unseen}]

* ``unseen_schedule="fixed"`` (default, the authors' code = PLR's fixed schedule):
  ``p_replay = 0`` until a fraction ``min_seen_fraction`` (0.1) of the levels has been seen, then
  ``replay_prob`` (0.5).
* ``unseen_schedule="proportional"`` (PLR's proportionate schedule): ``p_replay`` = fraction of
  levels seen, so every unseen level keeps probability ``1 / L``.

In both, ``p_replay = 0`` when no level is seen (uniform start) and ``1`` once all are seen —
from then on ``q`` is exactly Eq. 3.

**Score update** for a level whose episode finished with score ``x``: the first score of a level
sets ``u_i = x``; later ones ``u_i <- s u_i + (1 - s) x`` with ``s = score_smoothing``.
``s = 0`` (default) keeps the latest episode's score, as the paper states ("based on ... the
most recent episode on that terrain"); ``s = 0.9`` is the authors' code (``0.9 old + 0.1 new``;
the code starts from 0 rather than from the first score, which only matters until each level
was visited a few times). Several episodes of the same level in one ``update`` call are applied
in the order given (exactly as sequential updates, computed in parallel in closed form).
Non-finite scores and out-of-range level ids are ignored.

All state is in Warp arrays on the device; ranks, mixture, prefix sums and draws are Warp
kernels (float64 probabilities); nothing waits on the host.
"""

from __future__ import annotations

from typing import Any

import torch
import warp as wp

from .base import LevelSampler, as_warp

__all__ = ["VertiSelector", "RANK_FORMS", "UNSEEN_SCHEDULES"]

RANK_FORMS = ("temperature", "literal")
UNSEEN_SCHEDULES = ("fixed", "proportional")


# ---------------------------------------------------------------------------------------------
# Distribution kernels
# ---------------------------------------------------------------------------------------------


@wp.kernel
def _rank_keys_kernel(
    scores: wp.array(dtype=wp.float32),
    seen: wp.array(dtype=wp.int32),
    keys: wp.array(dtype=wp.float32),
    vals: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    if seen[i] != 0:
        keys[i] = 0.0 - scores[i]  # ascending sort of -u = descending u; 0 - 0 gives +0, never -0
    else:
        keys[i] = wp.inf  # unseen levels sort after all seen ones
    vals[i] = i


@wp.kernel
def _weights_kernel(
    sorted_levels: wp.array(dtype=wp.int32),
    seen: wp.array(dtype=wp.int32),
    last_sampled: wp.array(dtype=wp.int64),
    episodes_sampled: wp.array(dtype=wp.int64),
    temperature_form: int,
    beta: wp.float64,
    w_u: wp.array(dtype=wp.float64),
    w_v: wp.array(dtype=wp.float64),
):
    k = wp.tid()  # position in descending-score order = rank - 1 (seen levels come first)
    lvl = sorted_levels[k]
    if seen[lvl] == 0:
        w_u[lvl] = wp.float64(0.0)
        w_v[lvl] = wp.float64(0.0)
        return
    rank = wp.float64(k + 1)
    w = wp.float64(0.0)
    if temperature_form != 0:
        if beta > wp.float64(0.0):
            w = wp.exp(-wp.log(rank) / beta)
        elif k == 0:
            w = wp.float64(1.0)
    else:
        w = wp.pow(rank, -beta)
    stale = wp.float64(episodes_sampled[0] - last_sampled[lvl])
    w_u[lvl] = w
    w_v[lvl] = stale


@wp.kernel
def _weight_sums_kernel(
    sorted_levels: wp.array(dtype=wp.int32),
    seen: wp.array(dtype=wp.int32),
    w_u: wp.array(dtype=wp.float64),
    w_v: wp.array(dtype=wp.float64),
    num_levels: int,
    sums: wp.array(dtype=wp.float64),
    num_seen: wp.array(dtype=wp.int32),
):
    # one thread, in rank order (``sorted_levels`` is twice as long: the radix sort's scratch): the same sums on every device and run (float atomics would add in
    # thread-timing order on a GPU)
    su = wp.float64(0.0)
    sv = wp.float64(0.0)
    n = int(0)
    for k in range(num_levels):
        lvl = sorted_levels[k]
        if seen[lvl] != 0:
            su += w_u[lvl]
            sv += w_v[lvl]
            n += 1
    sums[0] = su
    sums[1] = sv
    num_seen[0] = n


@wp.kernel
def _mix_kernel(
    seen: wp.array(dtype=wp.int32),
    w_u: wp.array(dtype=wp.float64),
    w_v: wp.array(dtype=wp.float64),
    sums: wp.array(dtype=wp.float64),
    num_seen: wp.array(dtype=wp.int32),
    num_levels: int,
    alpha: wp.float64,
    proportional: int,
    replay_prob: wp.float64,
    min_seen_fraction: wp.float64,
    q: wp.array(dtype=wp.float64),
):
    i = wp.tid()
    ns = num_seen[0]
    nu = num_levels - ns
    one = wp.float64(1.0)
    p = wp.float64(0.0)
    if ns > 0:
        if nu == 0:
            p = one
        elif proportional != 0:
            p = wp.float64(ns) / wp.float64(num_levels)
        elif wp.float64(ns) >= min_seen_fraction * wp.float64(num_levels):
            p = replay_prob
    if seen[i] != 0:
        qu = w_u[i] / sums[0]  # > 0: rank 1 has weight 1 in both forms
        qv = one / wp.float64(ns)
        if sums[1] > wp.float64(0.0):
            qv = w_v[i] / sums[1]
        q[i] = p * ((one - alpha) * qu + alpha * qv)
    else:
        q[i] = (one - p) / wp.float64(nu)


# ---------------------------------------------------------------------------------------------
# Score-update kernels (sequential EMA semantics, computed in parallel)
# ---------------------------------------------------------------------------------------------


@wp.kernel
def _update_keys_kernel(
    level_ids: wp.array(dtype=wp.int64),
    scores: wp.array(dtype=wp.float32),
    num_levels: int,
    keys: wp.array(dtype=wp.int32),
    vals: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    j = wp.tid()
    lvl = level_ids[j]
    x = scores[j]
    if lvl >= wp.int64(0) and lvl < wp.int64(num_levels) and wp.isfinite(x):
        keys[j] = int(lvl)
        wp.atomic_add(counts, int(lvl), 1)
    else:
        keys[j] = num_levels  # invalid entries sort last and are skipped
    vals[j] = j


@wp.func
def _ipow(s: wp.float64, m: int) -> wp.float64:
    """``s ** m`` for integer ``m >= 0`` with ``0 ** 0 = 1``."""
    if m == 0:
        return wp.float64(1.0)
    return wp.pow(s, wp.float64(m))


@wp.kernel
def _update_apply_kernel(
    sorted_vals: wp.array(dtype=wp.int32),
    scores: wp.array(dtype=wp.float32),
    starts: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    smoothing: wp.float64,
    seen: wp.array(dtype=wp.int32),
    acc: wp.array(dtype=wp.float64),
):
    # one thread per level, its entries in finishing order (the stable sort keeps it; a fixed summation
    # order on every device). k sequential updates x_1..x_k of one level: u_k = s^k u_0 +
    # sum_j (1-s) s^(k-j) x_j, except that an unseen level's first score initialises u (weight s^(k-1), no u_0 term).
    lvl = wp.tid()
    k = counts[lvl]
    total = wp.float64(0.0)
    for p in range(k):
        later = k - 1 - p
        w = (wp.float64(1.0) - smoothing) * _ipow(smoothing, later)
        if p == 0 and seen[lvl] == 0:
            w = _ipow(smoothing, later)
        total += w * wp.float64(scores[sorted_vals[starts[lvl] + p]])
    acc[lvl] = total


@wp.kernel
def _update_commit_kernel(
    counts: wp.array(dtype=wp.int32),
    acc: wp.array(dtype=wp.float64),
    smoothing: wp.float64,
    seen: wp.array(dtype=wp.int32),
    scores_state: wp.array(dtype=wp.float32),
):
    i = wp.tid()
    k = counts[i]
    if k == 0:
        return
    u = acc[i]
    if seen[i] != 0:
        u = u + _ipow(smoothing, k) * wp.float64(scores_state[i])
    scores_state[i] = wp.float32(u)
    seen[i] = 1


class VertiSelector(LevelSampler):
    """VertiSelector / PLR level sampler (see the module docstring for every rule).

    Args:
        num_levels: number of levels ``L``.
        alpha: staleness mixing weight ``α`` of Eq. 3, in ``[0, 1]`` (paper: 0.1).
        beta: rank exponent ``β >= 0`` of Eq. 5 (paper: 0.1); its meaning depends on ``rank_form``.
        rank_form: ``"temperature"`` (``rank^(-1/β)``, default, authors' code / PLR) or
            ``"literal"`` (``rank^(-β)``, as printed).
        score_smoothing: ``s`` in ``u <- s u + (1 - s) x``, in ``[0, 1)``; 0 = latest score
            (paper, default), 0.9 = authors' code.
        unseen_schedule: ``"fixed"`` (default) or ``"proportional"``: how often unseen levels
            are drawn while some remain.
        replay_prob: replay probability of the fixed schedule once enough levels are seen (0.5).
        min_seen_fraction: fraction of levels that must be seen before the fixed schedule
            replays at all (0.1).
        device: Warp device.
        seed: seed of the sampling stream.

    State (Warp arrays on ``device``): ``scores`` ``(L,)`` float32 (``u``), ``seen`` ``(L,)``
    int32, plus the base class's ``last_sampled`` ``(L,)`` int64 (``v``) and
    ``episodes_sampled`` ``(1,)`` int64 (``n``).
    """

    name = "vs"

    def __init__(
        self,
        num_levels: int,
        alpha: float = 0.1,
        beta: float = 0.1,
        rank_form: str = "temperature",
        score_smoothing: float = 0.0,
        unseen_schedule: str = "fixed",
        replay_prob: float = 0.5,
        min_seen_fraction: float = 0.1,
        device=None,
        seed: int = 0,
    ):
        super().__init__(num_levels, device=device, seed=seed)
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must lie in [0, 1], got {alpha}")
        if not beta >= 0.0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        if rank_form not in RANK_FORMS:
            raise ValueError(f"rank_form must be one of {RANK_FORMS}, got {rank_form!r}")
        if not 0.0 <= score_smoothing < 1.0:
            raise ValueError(f"score_smoothing must lie in [0, 1), got {score_smoothing}")
        if unseen_schedule not in UNSEEN_SCHEDULES:
            raise ValueError(f"unseen_schedule must be one of {UNSEEN_SCHEDULES}, got {unseen_schedule!r}")
        if not 0.0 <= replay_prob <= 1.0:
            raise ValueError(f"replay_prob must lie in [0, 1], got {replay_prob}")
        if not 0.0 <= min_seen_fraction <= 1.0:
            raise ValueError(f"min_seen_fraction must lie in [0, 1], got {min_seen_fraction}")
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.rank_form = rank_form
        self.score_smoothing = float(score_smoothing)
        self.unseen_schedule = unseen_schedule
        self.replay_prob = float(replay_prob)
        self.min_seen_fraction = float(min_seen_fraction)
        L, dev = self.num_levels, self.device
        self.scores = wp.zeros(L, dtype=wp.float32, device=dev)
        self.seen = wp.zeros(L, dtype=wp.int32, device=dev)
        # scratch
        self._keys = wp.zeros(2 * L, dtype=wp.float32, device=dev)
        self._vals = wp.zeros(2 * L, dtype=wp.int32, device=dev)
        self._w_u = wp.zeros(L, dtype=wp.float64, device=dev)
        self._w_v = wp.zeros(L, dtype=wp.float64, device=dev)
        self._sums = wp.zeros(2, dtype=wp.float64, device=dev)
        self._num_seen = wp.zeros(1, dtype=wp.int32, device=dev)
        self._counts = wp.zeros(L, dtype=wp.int32, device=dev)
        self._starts = wp.zeros(L, dtype=wp.int32, device=dev)
        self._acc = wp.zeros(L, dtype=wp.float64, device=dev)

    # --- distribution -----------------------------------------------------------------------

    def _prepare_weights(self) -> None:
        L, dev = self.num_levels, self.device
        wp.launch(_rank_keys_kernel, dim=L, inputs=[self.scores, self.seen, self._keys, self._vals], device=dev)
        wp.utils.radix_sort_pairs(self._keys, self._vals, L)
        wp.launch(
            _weights_kernel,
            dim=L,
            inputs=[
                self._vals,
                self.seen,
                self._last_sampled,
                self._episodes_sampled,
                int(self.rank_form == "temperature"),
                wp.float64(self.beta),
                self._w_u,
                self._w_v,
            ],
            device=dev,
        )
        wp.launch(_weight_sums_kernel, dim=1, inputs=[self._vals, self.seen, self._w_u, self._w_v, L, self._sums, self._num_seen], device=dev)
        wp.launch(
            _mix_kernel,
            dim=L,
            inputs=[
                self.seen,
                self._w_u,
                self._w_v,
                self._sums,
                self._num_seen,
                L,
                wp.float64(self.alpha),
                int(self.unseen_schedule == "proportional"),
                wp.float64(self.replay_prob),
                wp.float64(self.min_seen_fraction),
                self._weights,
            ],
            device=dev,
        )

    def ranks(self) -> torch.Tensor:
        """Rank of every level (1 = highest score; ties by lower level id; 0 = unseen).

        Returns:
            ``(L,)`` int64 torch tensor on the device.
        """
        self._prepare_weights()
        order = wp.to_torch(self._vals)[: self.num_levels].to(torch.int64)
        ranks = torch.empty_like(order)
        ranks[order] = torch.arange(1, self.num_levels + 1, device=order.device)
        return torch.where(wp.to_torch(self.seen) != 0, ranks, torch.zeros_like(ranks))

    # --- learning ---------------------------------------------------------------------------

    def update(self, level_ids, scores, successes=None) -> None:
        """Set the scores of levels whose episodes just finished (see the module docstring).

        Args:
            level_ids: ``(B,)`` int levels of the finished episodes, in the order they finished.
            scores: ``(B,)`` float episode scores (e.g. mean |GAE|).
            successes: optional ``(B,)`` bool / 0-1 float; only counted for :meth:`stats`.
        """
        ids, keep_ids = as_warp(level_ids, wp.int64, self.device, "level_ids")
        if scores is None:
            raise ValueError("VertiSelector.update needs scores")
        x, keep_x = as_warp(scores, wp.float32, self.device, "scores")
        B = ids.shape[0]
        if x.shape[0] != B:
            raise ValueError(f"scores has {x.shape[0]} entries, level_ids {B}")
        if B == 0:
            return
        L, dev = self.num_levels, self.device
        s = wp.float64(self.score_smoothing)
        keys = wp.empty(2 * B, dtype=wp.int32, device=dev)
        vals = wp.empty(2 * B, dtype=wp.int32, device=dev)
        self._counts.zero_()
        wp.launch(_update_keys_kernel, dim=B, inputs=[ids, x, L, keys, vals, self._counts], device=dev)
        wp.utils.radix_sort_pairs(keys, vals, B)  # stable: keeps the finishing order per level
        wp.utils.array_scan(self._counts, self._starts, inclusive=False)
        wp.launch(_update_apply_kernel, dim=L, inputs=[vals, x, self._starts, self._counts, s, self.seen, self._acc], device=dev)
        wp.launch(_update_commit_kernel, dim=L, inputs=[self._counts, self._acc, s, self.seen, self.scores], device=dev)
        self._record_episodes(ids, successes)
        del keep_ids, keep_x

    # --- inspection and checkpoints ---------------------------------------------------------

    def stats(self) -> dict[str, torch.Tensor]:
        """Base statistics plus ``"scores"`` ``(L,)`` float32, ``"seen"`` ``(L,)`` bool and
        ``"ranks"`` ``(L,)`` int64 (0 = unseen)."""
        out = super().stats()
        out["scores"] = wp.to_torch(self.scores).clone()
        out["seen"] = wp.to_torch(self.seen) != 0
        out["ranks"] = self.ranks()
        return out

    def _config(self) -> dict[str, Any]:
        return {
            "alpha": self.alpha,
            "beta": self.beta,
            "rank_form": self.rank_form,
            "score_smoothing": self.score_smoothing,
            "unseen_schedule": self.unseen_schedule,
            "replay_prob": self.replay_prob,
            "min_seen_fraction": self.min_seen_fraction,
        }

    def _state_arrays(self) -> dict[str, wp.array]:
        arrays = super()._state_arrays()
        arrays["scores"] = self.scores
        arrays["seen"] = self.seen
        return arrays
