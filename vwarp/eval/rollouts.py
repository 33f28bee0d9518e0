"""Recording the trials of :func:`~vwarp.eval.trials.run_trials` as a :mod:`vwarp.rollout` file.

``python -m vwarp.evaluate --save-rollouts PATH`` writes the viewer's rollout format (``vwarp.rollout``,
``FORMAT = "vwarp-rollout/1"``; ``python -m vwarp.view --rollout PATH`` plays it): per frame the chassis
pose (``pos`` m, ``quat`` xyzw), wheel poses, roll/pitch/yaw (``rpy`` rad), forward ``speed`` (m/s),
per step the applied ``actions`` (clipped to [-1, 1]) and the paper's ``rewards``; per trial ``goal``,
``start``, ``level``, ``outcome``, ``length``; the height maps of the levels played. Frame 0 is the start,
frame ``t + 1`` the state at the end of step ``t`` *before* the env's automatic reset (the recorder
snapshots the state when the env is about to reset finished envs), so the terminal pose is kept; after
its end a trial's pose is frozen, ``valid`` is False and its actions and rewards are 0 -- exactly as
:func:`vwarp.rollout.record_rollout`. The metrics still come from :func:`run_trials` alone.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch


def _np(t) -> np.ndarray:
    return t.detach().cpu().numpy() if hasattr(t, "detach") else np.asarray(t)


class RolloutRecorder:
    """Records one :func:`run_trials` evaluation for :mod:`vwarp.rollout`.

    Usage::

        rec = RolloutRecorder(env)                       # right after the env's reset
        result = run_trials(env, rec.wrap(act), method, record=rec.record)
        rec.save(path, result, method=method, terrain=spec)   # also detaches from the env

    While attached, the recorder wraps the env instance's ``_reset_where`` to snapshot the post-step,
    pre-reset state (the env resets finished envs inside ``step``).
    """

    def __init__(self, env):
        from ..rollout import _capture

        self.env = env
        self._capture = _capture
        f0 = _capture(env)
        f0["rpy"] = _np(env.rpy).astype(np.float32).copy()
        self.frames = [f0]
        self.actions, self.rewards, self.dones = [], [], []
        self._last_action = None
        self._snap = None
        self.levels = _np(env.levels).astype(np.int64).copy()
        self.goals = _np(env.goals).astype(np.float32).copy()
        self.active = np.ones(env.num_envs, dtype=bool)
        self.length = np.zeros(env.num_envs, dtype=np.int64)
        self.t0 = time.time()
        original = env._reset_where

        def reset_where(mask, _orig=original, _self=self):
            _self._snap = _self._capture(_self.env)
            return _orig(mask)

        env._reset_where = reset_where

    def wrap(self, act):
        """``act`` that also records the actions it returns (clipped as the env applies them)."""

        def wrapped(obs, env):
            a = act(obs, env)
            self._last_action = np.nan_to_num(_np(torch.as_tensor(a, dtype=torch.float32))).clip(-1.0, 1.0)
            return a

        wrapped.__name__ = getattr(act, "__name__", type(act).__name__)
        return wrapped

    def record(self, env, step: int, active) -> None:
        """The ``record(env, step, active)`` callback of :func:`run_trials` (after every step)."""
        fr = self._snap if self._snap is not None else self._capture(env)
        self._snap = None
        fr["rpy"] = _np(env.last_rpy).astype(np.float32).copy()
        act = self.active
        prev = self.frames[-1]
        for k in ("pos", "quat", "wheels", "speed", "rpy"):
            fr[k][~act] = prev[k][~act]
        a = self._last_action if self._last_action is not None else np.zeros((env.num_envs, 2), np.float32)
        self.actions.append(np.where(act[:, None], a, 0.0).astype(np.float32))
        self.rewards.append(np.where(act, _np(env.reward_buf), 0.0).astype(np.float32))
        done = _np(env.done_buf).astype(bool) & act
        self.dones.append(done)
        self.length += act
        self.frames.append(fr)
        self.active = act & ~done

    def detach(self) -> None:
        """Restore the env's own ``_reset_where``."""
        self.env.__dict__.pop("_reset_where", None)

    def rollout(self, result=None, method: str = "", terrain: str = ""):
        """The recorded trials as a :class:`vwarp.rollout.Rollout` (outcomes from ``result`` when given)."""
        from ..rollout import FORMAT, OUTCOMES, Rollout, scene_fields

        env = self.env
        n = env.num_envs
        frames = self.frames
        valid = np.ones((len(frames), n), dtype=bool)
        for e in range(n):
            valid[int(self.length[e]) + 1 :, e] = False
        if result is not None and result.outcomes is not None:
            outcome = np.array(result.outcomes)
        else:
            outcome = np.array(["unfinished"] * n)
        outcome = np.array([o if o in OUTCOMES else "unfinished" for o in outcome])
        terrain_set = env.terrain
        p = env.params
        pos0 = frames[0]["pos"]
        friction = np.asarray(getattr(terrain_set, "friction_map", 0.9))
        meta = {
            "format": FORMAT,
            "preset": env.preset,
            "terrain_name": terrain,
            "method": method,
            "vehicle": p.to_dict(),
            "task": env.task.to_dict(),
            "restitution": float(terrain_set.restitution),
            "friction": float(friction.flat[0]) if np.all(friction == friction.flat[0]) else friction.tolist(),
            "seed": int(env.seed),
            "fixed_level": env.fixed_level,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "wall_time_s": round(time.time() - self.t0, 3),
            "source": "vwarp.evaluate",
        }
        T = len(self.actions)
        return Rollout(
            pos=np.stack([f["pos"] for f in frames]),
            quat=np.stack([f["quat"] for f in frames]),
            wheels=np.stack([f["wheels"] for f in frames]),
            rpy=np.stack([f["rpy"] for f in frames]),
            speed=np.stack([f["speed"] for f in frames]),
            valid=valid,
            actions=np.stack(self.actions) if T else np.zeros((0, n, 2), np.float32),
            rewards=np.stack(self.rewards) if T else np.zeros((0, n), np.float32),
            done=np.stack(self.dones) if T else np.zeros((0, n), bool),
            length=self.length.copy(),
            outcome=outcome,
            goal=self.goals,
            start=np.stack([pos0[:, 0], pos0[:, 1], frames[0]["rpy"][:, 2]], axis=1).astype(np.float32),
            meta=meta,
            **scene_fields(env, self.levels),
        )

    def save(self, path, result=None, method: str = "", terrain: str = "") -> Path:
        """Write the rollout file (validated by :mod:`vwarp.rollout`), detach from the env; returns the path."""
        self.detach()
        return self.rollout(result, method, terrain).save(path)


def load_rollouts(path):
    """Read a rollout file: :func:`vwarp.rollout.load_rollout` (a :class:`~vwarp.rollout.Rollout`)."""
    from ..rollout import load_rollout

    return load_rollout(path)
