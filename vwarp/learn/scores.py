r"""Per-episode level scores from rsl-rl rollout storage (paper Eqs. 4-5 and variants).

After ``PPO.compute_returns`` the storage holds, per step ``t`` and env (all ``(T, N, 1)``):
``rewards`` ``r_t`` (rsl-rl has already added ``γ V(s_t)`` on time-outs when the env reports
``time_outs``), ``values`` ``V_t = V(s_t)``, ``returns`` ``R_t = Â_t + V_t`` with ``Â_t`` the raw
GAE (``advantages`` get normalised afterwards, so the raw GAE is ``R_t - V_t``), and ``dones``
``d_t`` (1 when the episode ended *at* step ``t``, i.e. ``s_{t+1}`` is the first state of the
next episode).

Score kinds, each the mean over all ``T_ep`` steps of an episode of a per-step error ``e_t``:

``"gae"`` (default, paper Eqs. 4-5)
    ``e_t = |Â_t| = |R_t - V_t|``.
``"value_l1"``
    ``e_t = |G_t - V_t|`` with ``G_t`` the discounted (λ = 1, Monte-Carlo) return inside the
    rollout: ``G_{T-1} = R_{T-1}`` (= ``r_{T-1} + γ (1 - d_{T-1}) V(s_T)``, the bootstrapped
    one-step return, which is also the λ = 1 return at the last step) and
    ``G_t = r_t + γ (1 - d_t) G_{t+1}``. This is the paper's "L1 loss between the estimated and
    true value functions" taken literally; it equals ``"gae"`` when GAE uses ``λ = 1``. Needs the
    PPO discount ``gamma``.
``"original"`` (authors' code)
    ``e_t = |r_t - V_t|``. (Where the env reports time-outs to rsl-rl, ``r_t`` on a time-out step already holds
    rsl-rl's bootstrap ``+ γ V(s_t)``, which the authors' code, treating time-outs as terminal, did not add; vwarp's
    env reports none by default, so the default is exact.)

Episodes that span several rollouts are scored over their whole length: the accumulator keeps,
per env, the running sum of ``e_t`` and the step count of the unfinished episode, and completes
them when the episode ends. The per-step errors of earlier rollouts are the ones computed in
those rollouts (their GAE / returns were bootstrapped with ``V`` at that rollout's end — the same
targets PPO trained on), as in Prioritized Level Replay's partial score updates.

Everything is vectorised over envs and time with cumulative sums (``"value_l1"`` adds a loop over
``T`` that is vectorised over envs). Extracting the finished episodes (a data-dependent count)
synchronises with the device once per call.
"""

from __future__ import annotations

from typing import Any

import torch
import warp as wp

__all__ = ["SCORE_KINDS", "step_errors", "EpisodeScoreAccumulator"]

SCORE_KINDS = ("gae", "value_l1", "original")


def _torch_device(device) -> torch.device:
    """A torch device from a torch device, a Warp device or a device string (``None`` = CPU)."""
    if device is None:
        return torch.device("cpu")
    if isinstance(device, torch.device):
        return device
    try:
        return torch.device(wp.device_to_torch(wp.get_device(device)))
    except Exception:  # a torch-only name Warp does not know
        return torch.device(device)


def _as_tn(x: torch.Tensor, name: str) -> torch.Tensor:
    if x.dim() == 3:
        if x.shape[-1] != 1:
            raise ValueError(f"{name} must have shape (T, N, 1) or (T, N), got {tuple(x.shape)}")
        x = x[..., 0]
    if x.dim() != 2:
        raise ValueError(f"{name} must have shape (T, N, 1) or (T, N), got {tuple(x.shape)}")
    return x


def step_errors(
    kind: str,
    rewards: torch.Tensor,
    values: torch.Tensor,
    returns: torch.Tensor,
    dones: torch.Tensor,
    gamma: float = 0.99,
) -> torch.Tensor:
    """Per-step error ``e_t`` of score ``kind`` (see the module docstring).

    Args:
        kind: one of :data:`SCORE_KINDS`.
        rewards, values, returns, dones: ``(T, N, 1)`` or ``(T, N)`` rollout tensors as in
            rsl-rl's ``RolloutStorage`` after ``compute_returns`` (``dones`` any dtype, nonzero =
            episode ended at that step).
        gamma: discount, used by ``"value_l1"`` only; must match PPO's.

    Returns:
        ``(T, N)`` float64 tensor of non-negative errors.
    """
    if kind not in SCORE_KINDS:
        raise ValueError(f"unknown score kind {kind!r}; valid options: {', '.join(map(repr, SCORE_KINDS))}")
    v = _as_tn(values, "values").double()
    if kind == "gae":
        return (_as_tn(returns, "returns").double() - v).abs()
    r = _as_tn(rewards, "rewards").double()
    if kind == "original":
        return (r - v).abs()
    R = _as_tn(returns, "returns").double()
    not_done = 1.0 - (_as_tn(dones, "dones") != 0).double()
    G = torch.empty_like(r)
    G[-1] = R[-1]
    for t in range(r.shape[0] - 2, -1, -1):
        G[t] = r[t] + gamma * not_done[t] * G[t + 1]
    return (G - v).abs()


class EpisodeScoreAccumulator:
    """Scores of finished episodes from successive rollouts, episodes spanning rollouts included.

    Args:
        num_envs: number of environments ``N``.
        device: torch or Warp device of the rollout tensors (``"cpu"``, ``"cuda:0"``, a
            ``wp.Device``).
        kind: score kind, one of :data:`SCORE_KINDS` (default ``"gae"``, paper Eq. 5).
        gamma: PPO discount (only used by ``"value_l1"``).

    Attributes:
        partial_sum: ``(N,)`` float64, sum of ``e_t`` over the unfinished episode of each env.
        partial_len: ``(N,)`` int64, its number of steps so far.
        last_steps: ``(E,)`` int64, rollout step at which each episode returned by the latest
            :meth:`accumulate` ended (index into the rollout's time axis).
        last_lengths: ``(E,)`` int64, their lengths in steps (over all rollouts).
        last_env_ids: ``(E,)`` int64, as returned.

    Use the steps to look up the level each episode was played on when an env can finish more
    than one episode per rollout, e.g. ``levels = level_log[acc.last_steps, env_ids]`` for a
    ``(T, N)`` log of the env's level ids recorded before each step.
    """

    def __init__(self, num_envs: int, device=None, kind: str = "gae", gamma: float = 0.99):
        if kind not in SCORE_KINDS:
            raise ValueError(f"unknown score kind {kind!r}; valid options: {', '.join(map(repr, SCORE_KINDS))}")
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        self.num_envs = int(num_envs)
        self.kind = kind
        self.gamma = float(gamma)
        self.device = _torch_device(device)
        self.partial_sum = torch.zeros(self.num_envs, dtype=torch.float64, device=self.device)
        self.partial_len = torch.zeros(self.num_envs, dtype=torch.int64, device=self.device)
        empty = torch.zeros(0, dtype=torch.int64, device=self.device)
        self.last_steps, self.last_lengths, self.last_env_ids = empty, empty.clone(), empty.clone()

    def reset(self, env_ids: torch.Tensor | None = None) -> None:
        """Forget the unfinished episodes of ``env_ids`` (all envs if ``None``), e.g. after a forced reset.

        Not in place: :meth:`accumulate` runs inside rsl-rl's ``torch.inference_mode()``, whose tensors
        refuse in-place updates outside it."""
        if env_ids is None:
            self.partial_sum = torch.zeros_like(self.partial_sum)
            self.partial_len = torch.zeros_like(self.partial_len)
        else:
            keep = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
            keep[torch.as_tensor(env_ids, device=self.device)] = False
            self.partial_sum = torch.where(keep, self.partial_sum, torch.zeros_like(self.partial_sum))
            self.partial_len = torch.where(keep, self.partial_len, torch.zeros_like(self.partial_len))

    def accumulate(
        self,
        rewards: torch.Tensor,
        values: torch.Tensor,
        returns: torch.Tensor,
        dones: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Add one rollout and return the scores of the episodes that ended in it.

        Args:
            rewards, values, returns, dones: ``(T, N, 1)`` or ``(T, N)`` tensors from rsl-rl's
                ``RolloutStorage`` after ``compute_returns`` (``storage.rewards``,
                ``storage.values``, ``storage.returns``, ``storage.dones``).

        Returns:
            ``(env_ids, scores)``: ``(E,)`` int64 env index and ``(E,)`` float32 mean error of every
            episode that ended in this rollout, ordered by end step, then env (an env can appear
            more than once). Also sets :attr:`last_steps`, :attr:`last_lengths`, :attr:`last_env_ids`.
        """
        d = _as_tn(dones, "dones") != 0
        T, N = d.shape
        if N != self.num_envs:
            raise ValueError(f"rollout has {N} envs, the accumulator {self.num_envs}")
        e = step_errors(self.kind, rewards, values, returns, dones, self.gamma).to(self.device)
        d = d.to(self.device)
        C = torch.cumsum(e, dim=0)  # (T, N) float64
        t_idx = torch.arange(T, device=self.device).unsqueeze(1).expand(T, N)
        last_done = torch.cummax(torch.where(d, t_idx, torch.full_like(t_idx, -1)), dim=0).values  # last end step <= t
        prev_done = torch.cat([torch.full((1, N), -1, dtype=torch.int64, device=self.device), last_done[:-1]], dim=0)

        ts, ns = torch.nonzero(d, as_tuple=True)  # row-major: ordered by step, then env
        prev = prev_done[ts, ns]
        first = prev < 0  # first episode end of this env in this rollout: add the carried part
        C_prev = torch.where(first, torch.zeros_like(C[ts, ns]), C[prev.clamp(min=0), ns])
        sums = C[ts, ns] - C_prev + torch.where(first, self.partial_sum[ns], torch.zeros_like(C_prev))
        lengths = ts - prev + torch.where(first, self.partial_len[ns], torch.zeros_like(ts))
        scores = (sums / lengths.clamp(min=1).double()).float()

        end = last_done[-1]  # (N,)
        ended = end >= 0
        tail = C[-1] - torch.where(ended, C[end.clamp(min=0), torch.arange(N, device=self.device)], torch.zeros_like(C[-1]))
        self.partial_sum = torch.where(ended, tail, self.partial_sum + C[-1])
        self.partial_len = torch.where(ended, (T - 1 - end), self.partial_len + T)

        self.last_steps, self.last_lengths, self.last_env_ids = ts, lengths, ns
        return ns, scores

    def accumulate_storage(self, storage) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`accumulate` reading ``rewards``, ``values``, ``returns``, ``dones`` from an rsl-rl
        ``RolloutStorage`` (after ``compute_returns``)."""
        return self.accumulate(storage.rewards, storage.values, storage.returns, storage.dones)

    def state_dict(self) -> dict[str, Any]:
        """Unfinished-episode sums for checkpoints (CPU tensors and plain values)."""
        return {"kind": self.kind, "gamma": self.gamma, "partial_sum": self.partial_sum.cpu().clone(), "partial_len": self.partial_len.cpu().clone()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (shapes must match ``num_envs``)."""
        ps, pl = torch.as_tensor(state["partial_sum"]), torch.as_tensor(state["partial_len"])
        if ps.shape != (self.num_envs,) or pl.shape != (self.num_envs,):
            raise ValueError(f"state is for {ps.shape[0]} envs, the accumulator has {self.num_envs}")
        self.partial_sum = ps.to(self.device, torch.float64).clone()
        self.partial_len = pl.to(self.device, torch.int64).clone()
