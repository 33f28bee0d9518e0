"""Running N evaluation trials of a policy or planner at once, and the paper's Table I metrics.

One trial = one episode of one env: ``trials`` envs start together on the evaluation level, and each
env's first episode is its trial (later episodes after the automatic reset are ignored).

Metrics (paper Table I): number of successes; traversal time of the successful trials (mean and
standard deviation, s); roll and pitch: mean and variance (degrees^2, as the paper's "+-" column) of
|roll| and |pitch| over every step of every trial, successful or not.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch


@dataclass
class TrialResult:
    """Outcome of a batch of trials (keys as ``python -m vwarp.evaluate --json``)."""

    method: str
    trials: int
    successes: int
    time_mean: float
    time_std: float
    roll_mean: float
    roll_var: float
    pitch_mean: float
    pitch_var: float
    outcomes: list | None = None  # per trial: "success", "timeout", "flipped", "out_of_map"
    #: variance of the successful trials' times (s^2): the paper's Table I prints its time spread most likely as a
    #: variance, like its angles (VR's 8.74 +- 10.25 s cannot be a standard deviation when every success takes 4-20 s)
    time_var: float = float("nan")

    def to_dict(self) -> dict:
        d = asdict(self)
        return d

    def row(self) -> str:
        """One row of the paper's Table I."""
        t = f"{self.time_mean:.2f}+-{self.time_std:.2f}" if self.successes else "n/a"
        return f"{self.method:<14} {self.successes:>3}/{self.trials:<3} {t:>14}   {self.roll_mean:.2f}+-{self.roll_var:.2f} / {self.pitch_mean:.2f}+-{self.pitch_var:.2f}"


TABLE_HEADER = f"{'Method':<14} {'Success':>7} {'Time (s)':>14}   Angles roll / pitch (deg, mean+-var)"


def metrics_from_trajectories(method: str, success: np.ndarray, times: np.ndarray, abs_roll_deg: list, abs_pitch_deg: list, outcomes=None) -> TrialResult:
    """Table I metrics from per-trial arrays.

    Args:
        success: (trials,) bool.
        times: (trials,) episode duration in s (only successful ones enter the time metric).
        abs_roll_deg, abs_pitch_deg: per trial, an array of |roll| / |pitch| (degrees) at every step.
    """
    success = np.asarray(success, dtype=bool)
    times = np.asarray(times, dtype=np.float64)
    ok = times[success]
    roll = np.concatenate([np.asarray(r, dtype=np.float64) for r in abs_roll_deg]) if len(abs_roll_deg) else np.zeros(0)
    pitch = np.concatenate([np.asarray(p, dtype=np.float64) for p in abs_pitch_deg]) if len(abs_pitch_deg) else np.zeros(0)
    return TrialResult(
        method=method,
        trials=int(success.size),
        successes=int(success.sum()),
        time_mean=float(ok.mean()) if ok.size else float("nan"),
        time_std=float(ok.std()) if ok.size else float("nan"),
        time_var=float(ok.var()) if ok.size else float("nan"),
        roll_mean=float(roll.mean()) if roll.size else float("nan"),
        roll_var=float(roll.var()) if roll.size else float("nan"),
        pitch_mean=float(pitch.mean()) if pitch.size else float("nan"),
        pitch_var=float(pitch.var()) if pitch.size else float("nan"),
        outcomes=list(outcomes) if outcomes is not None else None,
    )


def paired_comparison(a: TrialResult, b: TrialResult) -> dict:
    """Compare two controllers evaluated on the same trials (same terrain level, same start/goal seed).

    Counts the trials only ``a`` reached (``a_only``) and only ``b`` reached (``b_only``) and gives the exact
    two-sided sign test (McNemar's exact test) of "neither is better": ``p_value`` is the probability, with
    each discordant trial a fair coin, of a split at least as uneven as the one seen (1.0 when none differs).
    Raises ``ValueError`` if the two results do not come from the same number of trials or lack outcomes.
    """
    if a.outcomes is None or b.outcomes is None:
        raise ValueError("paired_comparison needs per-trial outcomes in both results")
    if len(a.outcomes) != len(b.outcomes):
        raise ValueError(f"paired_comparison needs the same trials: {len(a.outcomes)} against {len(b.outcomes)}")
    sa = np.array([o == "success" for o in a.outcomes])
    sb = np.array([o == "success" for o in b.outcomes])
    a_only, b_only = int((sa & ~sb).sum()), int((sb & ~sa).sum())
    n, k = a_only + b_only, min(a_only, b_only)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n if n else 0.5  # exact integers: no overflow for any n
    return {"a_only": a_only, "b_only": b_only, "p_value": min(1.0, 2.0 * tail)}


def describe_paired(paired: dict, a_name: str, b_name: str) -> str:
    """One line of :func:`paired_comparison`'s result, e.g. "2 trials only policy reached, 13 only op; exact sign
    test p = 0.0074 (a significant difference at 5 %)"."""
    sig = "a significant difference at 5 %" if paired["p_value"] < 0.05 else "not a significant difference"
    return f"{paired['a_only']} trials only {a_name} reached, {paired['b_only']} only {b_name}; exact sign test p = {paired['p_value']:.2g} ({sig})"


def outcome_codes(env, success: torch.Tensor) -> torch.Tensor:
    """How each env's episode ended in the step just taken, as an index into :data:`vwarp.rollout.OUTCOMES` (read it where
    the env is done): success (``success``, the step's flags), timeout, flipped, stuck (training's stuck ending, an env
    with ``stuck_buf``), else out of the map."""
    stuck = getattr(env, "stuck_buf", None)
    rest = torch.full_like(success, 4, dtype=torch.int64) if stuck is None else torch.where(stuck, 5, 4)
    return torch.where(success, 1, torch.where(env.timeout_buf, 2, torch.where(env.flipped_buf, 3, rest)))


def run_trials(env, act: Callable, method: str = "policy", record: Callable | None = None) -> TrialResult:
    """Run one episode in each of ``env.num_envs`` envs with ``act(obs, env) -> actions (N, 2)``.

    The env must be freshly reset (e.g. a :class:`~vwarp.env.nav_env.TerrainNavEnv` with
    ``fixed_level`` set). ``record(env, step, active)`` is called after every step (for rollout recording).
    Returns the :class:`TrialResult`.
    """
    n = env.num_envs
    dev = env.device
    active = torch.ones(n, dtype=torch.bool, device=dev)
    success = torch.zeros(n, dtype=torch.bool, device=dev)
    outcome = torch.zeros(n, dtype=torch.int64, device=dev)
    length = torch.zeros(n, dtype=torch.int64, device=dev)
    rolls, pitches = [], []
    obs = env.get_observations()
    for step in range(env.max_episode_length + 1):
        with torch.inference_mode():
            actions = act(obs, env)
        obs, _, dones, extras = env.step(actions)
        # the env has already reset finished envs: read the episode's outcome from the step's flags
        rolls.append(torch.where(active, env.last_rpy[:, 0].abs(), torch.full_like(env.last_rpy[:, 0], float("nan"))))
        pitches.append(torch.where(active, env.last_rpy[:, 1].abs(), torch.full_like(env.last_rpy[:, 1], float("nan"))))
        if record is not None:
            record(env, step, active)
        d = dones.bool() & active
        length = torch.where(active, length + 1, length)
        success |= d & extras["success"]
        code = outcome_codes(env, extras["success"])
        outcome = torch.where(d, code, outcome)
        active &= ~d
        if not bool(active.any()):
            break
    roll = torch.rad2deg(torch.stack(rolls, 1)).cpu().numpy()
    pitch = torch.rad2deg(torch.stack(pitches, 1)).cpu().numpy()
    from ..rollout import OUTCOMES

    return metrics_from_trajectories(
        method,
        success.cpu().numpy(),
        length.cpu().numpy() * env.dt,
        [r[np.isfinite(r)] for r in roll],
        [p[np.isfinite(p)] for p in pitch],
        [OUTCOMES[int(c)] for c in outcome.cpu().numpy()],
    )


def policy_actor(policy, action_repeat: int = 1) -> Callable:
    """Wrap an rsl-rl inference policy (``policy(obs) -> actions``) as an ``act(obs, env)`` function; a policy trained
    with ``action_repeat`` > 1 decides every that many control steps (:func:`held_actor`)."""

    def act(obs, env):
        return policy(obs)

    return held_actor(act, action_repeat)


def held_actor(act: Callable, action_repeat: int) -> Callable:
    """``act(obs, env)`` deciding only at the control steps ``0, k, 2k, ...`` of each env's episode (``k =
    action_repeat``; the env's :attr:`episode_length_buf`) and holding that action in between: on an env that steps one
    control step at a time, the decisions of a policy trained on ``TerrainNavEnv(action_repeat=k)``, at the same control
    steps and from the same observations. ``action_repeat`` 1 returns ``act`` itself."""
    from ..env.nav_env import check_action_repeat

    k = check_action_repeat(action_repeat)
    if k == 1:
        return act
    held: dict = {}

    def act_held(obs, env):
        a = act(obs, env)
        decide = (env.episode_length_buf % k == 0)[:, None]
        prev = held.get("a")
        if prev is None or held.get("env") is not env or prev.shape != a.shape or prev.device != a.device:
            prev = a  # another env than the last call's (e.g. the viewer's live env): decide now
        held["a"], held["env"] = torch.where(decide, a, prev), env
        return held["a"]

    return act_held
