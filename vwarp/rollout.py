"""Recording rollouts of any policy or planner to a self-contained ``.npz`` file, and loading them back.

A rollout holds several episodes side by side: one per env of a
:class:`~vwarp.env.nav_env.TerrainNavEnv`, all started together (each env's first episode; what the env
does after its automatic reset is not recorded, as in :func:`vwarp.eval.trials.run_trials`).

Frames and steps: frame 0 is the state after the reset, frame ``t + 1`` the state at the end of step
``t`` (before the env's automatic reset, so the terminal pose of a flipped or successful episode is
kept). Arrays over frames have ``F = T + 1`` rows, arrays over steps (actions, rewards, done) ``T``.
Once an episode has ended its pose is frozen (``valid`` is False from the frame after its last), and its
actions and rewards are zero.

File (``np.savez_compressed``, loadable with ``np.load(path, allow_pickle=False)`` alone):

==================  =================  ============================================================
key                 shape              meaning
==================  =================  ============================================================
``pos``             (F, N, 3)          chassis CG position (m, world frame)
``quat``            (F, N, 4)          chassis orientation, quaternion **xyzw** (body -> world)
``wheels``          (F, N, 4, 7)       wheel centre poses: position (m) + quaternion xyzw (steer, spin)
``rpy``             (F, N, 3)          roll, pitch, yaw (rad)
``speed``           (F, N)             forward speed (m/s, signed; velocity along the body's x axis)
``valid``           (F, N) bool        the frame belongs to the episode (False once it has ended)
``actions``         (T, N, 2)          [steering, speed] in [-1, 1] applied at step t (clipped)
``rewards``         (T, N)             the paper's reward of step t (unscaled, ``env.reward_buf``)
``done``            (T, N) bool        the episode ended at step t
``length``          (N,)               steps of each episode
``outcome``         (N,) str           success / timeout / flipped / out_of_map / unfinished
``level``           (N,)               terrain level index of each episode
``level_weight``    (N,)               its interpolation weight i / (L - 1)
``goal``            (N, 2)             goal (x, y), m
``start``           (N, 3)             start (x, y, yaw)
``heights``         (K, nx, ny)        height maps of the K distinct levels played (axis 0 = +x)
``height_levels``   (K,)               the level index of each stored map
``base_flat``       (nx, ny)           the terrain set's I_0 (optional; with ``base_rugged`` every
``base_rugged``     (nx, ny)           level can be rebuilt, e.g. for the viewer's level slider)
``terrain_size``    (2,)               size_x, size_y of the maps, m (vertices span it, centred at 0)
``num_levels``      ()                 levels of the terrain set
``dt``              ()                 control step, s
``body_size``       (3,)               chassis box length, width, height, m
``body_offset``     (3,)               chassis box centre in the chassis (CG) frame, m
``wheel_size``      (2,)               wheel radius, width, m
``success_radius``  ()                 goal radius, m
``meta``            () str             JSON: format tag, preset, terrain name, method, vehicle params
==================  =================  ============================================================
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

FORMAT = "vwarp-rollout/1"
OUTCOMES = ("unfinished", "success", "timeout", "flipped", "out_of_map", "stuck")  # stuck: training's --stuck-end only

# key -> (shape template, kind); letters are dimensions that must agree across keys
_SCHEMA: dict[str, tuple[tuple, str]] = {
    "pos": (("F", "N", 3), "f"),
    "quat": (("F", "N", 4), "f"),
    "wheels": (("F", "N", 4, 7), "f"),
    "rpy": (("F", "N", 3), "f"),
    "speed": (("F", "N"), "f"),
    "valid": (("F", "N"), "b"),
    "actions": (("T", "N", 2), "f"),
    "rewards": (("T", "N"), "f"),
    "done": (("T", "N"), "b"),
    "length": (("N",), "i"),
    "outcome": (("N",), "U"),
    "level": (("N",), "i"),
    "level_weight": (("N",), "f"),
    "goal": (("N", 2), "f"),
    "start": (("N", 3), "f"),
    "heights": (("K", "X", "Y"), "f"),
    "height_levels": (("K",), "i"),
    "terrain_size": ((2,), "f"),
    "num_levels": ((), "i"),
    "dt": ((), "f"),
    "body_size": ((3,), "f"),
    "body_offset": ((3,), "f"),
    "wheel_size": ((2,), "f"),
    "success_radius": ((), "f"),
    "meta": ((), "U"),
}
_OPTIONAL: dict[str, tuple[tuple, str]] = {
    "base_flat": (("X", "Y"), "f"),
    "base_rugged": (("X", "Y"), "f"),
}


@dataclass
class Rollout:
    """Episodes recorded side by side (see the module docstring for every field's shape and meaning)."""

    pos: np.ndarray
    quat: np.ndarray
    wheels: np.ndarray
    rpy: np.ndarray
    speed: np.ndarray
    valid: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    done: np.ndarray
    length: np.ndarray
    outcome: np.ndarray
    level: np.ndarray
    level_weight: np.ndarray
    goal: np.ndarray
    start: np.ndarray
    heights: np.ndarray
    height_levels: np.ndarray
    terrain_size: np.ndarray
    num_levels: int
    dt: float
    body_size: np.ndarray
    body_offset: np.ndarray
    wheel_size: np.ndarray
    success_radius: float
    meta: dict = field(default_factory=dict)
    base_flat: np.ndarray | None = None
    base_rugged: np.ndarray | None = None

    # ------------------------------------------------------------------ sizes
    @property
    def num_frames(self) -> int:
        """F = steps + 1."""
        return int(self.pos.shape[0])

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def num_episodes(self) -> int:
        return int(self.pos.shape[1])

    @property
    def preset(self) -> str:
        return str(self.meta.get("preset", ""))

    @property
    def method(self) -> str:
        return str(self.meta.get("method", ""))

    @property
    def times(self) -> np.ndarray:
        """Time of each frame, s."""
        return np.arange(self.num_frames) * self.dt

    # ------------------------------------------------------------------ terrain
    def level_heights(self, level: int) -> np.ndarray:
        """Heights (nx, ny) of ``level``: a stored map, or rebuilt from the base maps when they are stored."""
        hit = np.nonzero(self.height_levels == int(level))[0]
        if hit.size:
            return self.heights[hit[0]]
        if self.base_flat is not None and self.base_rugged is not None:
            if not 0 <= int(level) < self.num_levels:
                raise ValueError(f"level {level} outside [0, {self.num_levels - 1}]")
            w = int(level) / float(self.num_levels - 1)
            return ((1.0 - w) * self.base_flat + w * self.base_rugged).astype(np.float32)
        raise ValueError(f"level {level} is not stored in this rollout (stored: {self.height_levels.tolist()})")

    def level_map(self, level: int):
        """The :class:`~vwarp.terrain.ElevationMap` of ``level``."""
        from .terrain import ElevationMap

        return ElevationMap(self.level_heights(level), float(self.terrain_size[0]), float(self.terrain_size[1]))

    def terrain_set(self, device="cpu"):
        """A :class:`~vwarp.terrain.TerrainSet` with the recorded levels (to re-run them live).

        With the base maps stored it is the original set (every level index means the same); without,
        a two-level set whose level 1 is the first stored map.
        """
        from .terrain import ElevationMap, TerrainSet

        sx, sy = float(self.terrain_size[0]), float(self.terrain_size[1])
        friction = self.meta.get("friction", 0.9)
        restitution = float(self.meta.get("restitution", 0.01))
        if self.base_flat is not None and self.base_rugged is not None:
            return TerrainSet.from_maps(ElevationMap(self.base_flat, sx, sy), ElevationMap(self.base_rugged, sx, sy), num_levels=self.num_levels, device=device, friction=friction, restitution=restitution)
        h = self.heights[0]
        return TerrainSet.from_maps(ElevationMap(np.zeros_like(h), sx, sy), ElevationMap(h, sx, sy), num_levels=2, device=device, friction=friction, restitution=restitution)

    def height_at(self, level: int, x, y) -> np.ndarray:
        """Bilinear terrain height of ``level`` at world points (clamped to the map, as the simulator)."""
        h = self.level_heights(level)
        return _bilinear(h, float(self.terrain_size[0]), float(self.terrain_size[1]), x, y)

    # ------------------------------------------------------------------ files
    def arrays(self) -> dict:
        """Every field as the arrays written to the file."""
        out = {k: np.asarray(getattr(self, k)) for k in _SCHEMA if k != "meta"}
        out["meta"] = np.array(json.dumps(self.meta, default=_json_default))
        for k in _OPTIONAL:
            v = getattr(self, k)
            if v is not None:
                out[k] = np.asarray(v)
        return out

    def save(self, path) -> Path:
        """Write the rollout to ``path`` (``np.savez_compressed``; ``.npz`` is appended if missing)."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = self.arrays()
        _validate(arrays, str(path))
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
        return path

    def summary(self) -> str:
        """One line per episode: level, outcome, length."""
        lines = [f"{self.num_episodes} episode(s), {self.num_steps} steps of {self.dt:g} s, preset {self.preset or '?'}, method {self.method or '?'}"]
        for e in range(self.num_episodes):
            lines.append(f"  episode {e}: level {int(self.level[e])}, {self.outcome[e]} after {int(self.length[e])} steps ({self.length[e] * self.dt:.1f} s), return {float(self.rewards[:, e].sum()):.1f}")
        return "\n".join(lines)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _bilinear(h: np.ndarray, size_x: float, size_y: float, x, y) -> np.ndarray:
    """Bilinear height of ``h`` at (x, y) (m), clamped to the map; NaN where x or y is not finite."""
    nx, ny = h.shape
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    bad = ~(np.isfinite(x) & np.isfinite(y))
    fi = np.clip((np.where(bad, 0.0, x) + size_x / 2) / (size_x / (nx - 1)), 0.0, nx - 1)
    fj = np.clip((np.where(bad, 0.0, y) + size_y / 2) / (size_y / (ny - 1)), 0.0, ny - 1)
    i0 = np.minimum(np.floor(fi).astype(int), nx - 2)
    j0 = np.minimum(np.floor(fj).astype(int), ny - 2)
    a, b = fi - i0, fj - j0
    z = h[i0, j0] * (1 - a) * (1 - b) + h[i0 + 1, j0] * a * (1 - b) + h[i0, j0 + 1] * (1 - a) * b + h[i0 + 1, j0 + 1] * a * b
    return np.where(bad, np.nan, z)


# ---------------------------------------------------------------------- validation and loading
def _validate(arrays: dict, where: str) -> None:
    """Raise ``ValueError`` naming the problem if ``arrays`` is not a well-formed rollout."""
    if "meta" in arrays:  # the format tag first: another version is named as such, not as missing keys
        try:
            tag = json.loads(str(arrays["meta"])).get("format")
        except (json.JSONDecodeError, AttributeError):
            tag = None
        if isinstance(tag, str) and tag.startswith("vwarp-rollout/") and tag != FORMAT:
            raise ValueError(f"{where}: rollout format {tag!r} is not supported by this vwarp (it reads {FORMAT!r})")
    missing = [k for k in _SCHEMA if k not in arrays]
    if missing:
        raise ValueError(f"{where}: not a vwarp rollout, missing key(s) {missing}")
    dims: dict[str, int] = {}
    owner: dict[str, str] = {}
    for schema in (_SCHEMA, _OPTIONAL):
        for key, (shape, kind) in schema.items():
            if key not in arrays:
                continue
            a = np.asarray(arrays[key])
            if a.ndim != len(shape):
                raise ValueError(f"{where}: {key!r} must have {len(shape)} dimension(s) {_fmt(shape)}, got shape {a.shape}")
            for name, n in zip(shape, a.shape):
                if isinstance(name, int):
                    if n != name:
                        raise ValueError(f"{where}: {key!r} must have shape {_fmt(shape)}, got {a.shape}")
                elif name in dims and dims[name] != n:
                    raise ValueError(f"{where}: {key!r} has shape {a.shape} {_fmt(shape)}, which disagrees with {owner[name]!r} ({name} = {dims[name]})")
                else:
                    dims[name] = n
                    owner[name] = key
            ok = {
                "f": np.issubdtype(a.dtype, np.number) and not np.issubdtype(a.dtype, np.complexfloating),
                "i": np.issubdtype(a.dtype, np.integer),
                "b": a.dtype == np.bool_,
                "U": a.dtype.kind == "U",
            }[kind]
            if not ok:
                raise ValueError(f"{where}: {key!r} has dtype {a.dtype}, expected {dict(f='a real number', i='an integer', b='bool', U='a string')[kind]} type")
            if kind == "f" and a.size and not np.all(np.isfinite(a)):
                raise ValueError(f"{where}: {key!r} contains non-finite values (NaN/Inf)")
    if dims["F"] != dims["T"] + 1:
        raise ValueError(f"{where}: {dims['F']} frames but {dims['T']} steps (frames must be steps + 1)")
    if dims["N"] < 1 or dims["K"] < 1:
        raise ValueError(f"{where}: a rollout needs at least one episode and one height map")
    if dims["X"] < 2 or dims["Y"] < 2:
        raise ValueError(f"{where}: height maps must be at least 2 x 2, got {dims['X']} x {dims['Y']}")
    if float(arrays["dt"]) <= 0:
        raise ValueError(f"{where}: dt must be positive, got {float(arrays['dt'])}")
    if np.any(np.asarray(arrays["terrain_size"]) <= 0):
        raise ValueError(f"{where}: terrain_size must be positive, got {np.asarray(arrays['terrain_size']).tolist()}")
    num_levels = int(arrays["num_levels"])
    if num_levels < 1:
        raise ValueError(f"{where}: num_levels must be at least 1, got {num_levels}")
    height_levels = np.asarray(arrays["height_levels"])
    if len(set(height_levels.tolist())) != height_levels.size:
        raise ValueError(f"{where}: height_levels repeats a level ({height_levels.tolist()}): which map is it?")
    for key in ("level", "height_levels"):
        lv = np.asarray(arrays[key])
        if np.any(lv < 0) or np.any(lv >= num_levels):
            raise ValueError(f"{where}: {key!r} must lie in [0, {num_levels - 1}] (num_levels {num_levels}), got {sorted(set(lv.tolist()))}")
    for key, q in (("quat", np.asarray(arrays["quat"])), ("wheels", np.asarray(arrays["wheels"])[..., 3:])):
        norm = np.linalg.norm(q.astype(np.float64), axis=-1)
        if norm.size and np.max(np.abs(norm - 1.0)) > 1e-3:
            raise ValueError(f"{where}: {key!r} holds quaternions that are not of unit length (|q| from {norm.min():.4g} to {norm.max():.4g})")
    if num_levels > 1:
        expect = np.asarray(arrays["level"]) / float(num_levels - 1)
        if np.any(np.abs(np.asarray(arrays["level_weight"], dtype=np.float64) - expect) > 1e-4):
            raise ValueError(f"{where}: 'level_weight' disagrees with level / (num_levels - 1)")
    if ("base_flat" in arrays) != ("base_rugged" in arrays):
        raise ValueError(f"{where}: 'base_flat' and 'base_rugged' come together (one of them is missing)")
    stored = set(height_levels.tolist())
    has_base = "base_flat" in arrays and "base_rugged" in arrays
    absent = sorted(set(np.asarray(arrays["level"]).tolist()) - stored)
    if absent and not has_base:
        raise ValueError(f"{where}: episodes play level(s) {absent} whose height maps are not stored")
    bad = sorted(set(np.asarray(arrays["outcome"]).tolist()) - set(OUTCOMES))
    if bad:
        raise ValueError(f"{where}: unknown outcome(s) {bad}; expected one of {OUTCOMES}")
    length = np.asarray(arrays["length"])
    if np.any(length < 0) or np.any(length > dims["T"]):
        raise ValueError(f"{where}: episode lengths must lie in [0, {dims['T']}], got {length.tolist()}")
    if not np.array_equal(np.asarray(arrays["valid"]).sum(axis=0), length + 1):
        raise ValueError(f"{where}: 'valid' marks other frames than each episode's length + 1 (lengths {length.tolist()})")
    try:
        meta = json.loads(str(arrays["meta"]))
    except json.JSONDecodeError as e:
        raise ValueError(f"{where}: 'meta' is not valid JSON ({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{where}: 'meta' lacks the format tag {FORMAT!r} (got {meta.get('format') if isinstance(meta, dict) else meta!r})")


def _fmt(shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def rollout_from_arrays(arrays: dict, where: str = "rollout") -> Rollout:
    """Validate ``arrays`` (as in the file) and build a :class:`Rollout`."""
    _validate(arrays, where)
    kw = {}
    for k, (shape, kind) in {**_SCHEMA, **_OPTIONAL}.items():
        if k not in arrays:
            continue
        a = np.asarray(arrays[k])
        if k == "meta":
            kw[k] = json.loads(str(a))
        elif k in ("num_levels",):
            kw[k] = int(a)
        elif k in ("dt", "success_radius"):
            kw[k] = float(a)
        elif kind == "f":
            kw[k] = a.astype(np.float64 if k in ("dt",) else np.float32)
        elif kind == "i":
            kw[k] = a.astype(np.int64)
        else:
            kw[k] = a
    return Rollout(**kw)


def load_rollout(path) -> Rollout:
    """Read a rollout written by :func:`record_rollout` / :meth:`Rollout.save`.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` (naming the key) for a file that
    is not a well-formed rollout (missing keys, wrong shapes or dtypes, non-finite poses).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no rollout file at {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except ValueError as e:  # object arrays / pickles: not ours, and never unpickled
        raise ValueError(f"{path}: not a vwarp rollout: cannot read it as an .npz of plain arrays ({e})") from e
    except Exception as e:
        raise ValueError(f"{path}: cannot read as .npz ({type(e).__name__}: {e})") from e
    return rollout_from_arrays(arrays, str(path))


# ---------------------------------------------------------------------- recording
def _forward_speed(vel: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    x, y, z, w = (quat_xyzw[:, i] for i in range(4))
    # first column of the rotation matrix (body x axis in world)
    fx = 1 - 2 * (y * y + z * z)
    fy = 2 * (x * y + w * z)
    fz = 2 * (x * z - w * y)
    return vel[:, 0] * fx + vel[:, 1] * fy + vel[:, 2] * fz


def _capture(env) -> dict:
    s = env.state.numpy()
    return {
        "pos": s["pos"].astype(np.float32),
        "quat": s["rot"].astype(np.float32),
        "wheels": np.asarray(env.sim.wheel_poses(env.state), dtype=np.float32),
        "speed": _forward_speed(s["vel"].astype(np.float64), s["rot"].astype(np.float64)).astype(np.float32),
    }


def _np(t) -> np.ndarray:
    if hasattr(t, "detach"):
        return t.detach().cpu().numpy()
    return np.asarray(t)


def scene_fields(env, levels: np.ndarray) -> dict:
    """The static fields of a rollout file for the envs' ``levels``: level ids and weights, the height maps
    of the levels played, map size (m), control step (s), vehicle geometry (m), success radius (m), base maps."""
    terrain, p = env.terrain, env.params
    uniq = np.unique(levels)
    return dict(
        level=levels,
        level_weight=np.asarray(terrain.level_weight(levels), dtype=np.float32),
        heights=np.stack([terrain.level_map(int(l)).heights for l in uniq]).astype(np.float32),
        height_levels=uniq.astype(np.int64),
        terrain_size=np.array([terrain.size_x, terrain.size_y], dtype=np.float32),
        num_levels=int(terrain.num_levels),
        dt=float(env.dt),
        body_size=np.array([p.body_length, p.body_width, p.body_height], dtype=np.float32),
        body_offset=np.array([0.0, 0.0, p.ground_clearance + 0.5 * p.body_height - p.cg_height], dtype=np.float32),
        wheel_size=np.array([p.wheel_radius, p.wheel_width], dtype=np.float32),
        success_radius=float(env.task.success_radius) if hasattr(env, "task") else 0.0,
        base_flat=np.asarray(terrain.flat_map.heights, dtype=np.float32) if hasattr(terrain, "flat_map") else None,
        base_rugged=np.asarray(terrain.rugged_map.heights, dtype=np.float32) if hasattr(terrain, "rugged_map") else None,
    )


def record_rollout(
    env,
    act: Callable,
    steps: int | None = None,
    path=None,
    *,
    reset: bool = True,
    method: str | None = None,
    terrain_name: str | None = None,
    on_step: Callable | None = None,
) -> Rollout:
    """Run ``act(obs, env) -> actions (N, 2)`` in every env of ``env`` and record one episode per env.

    Args:
        env: a :class:`~vwarp.env.nav_env.TerrainNavEnv` (any level sampler or ``fixed_level``).
        act: a policy or planner, e.g. :func:`vwarp.train.straight_to_goal` or
            :func:`vwarp.eval.trials.policy_actor` of an rsl-rl policy.
        steps: record at most this many steps (default: until every episode has ended, at most
            ``env.max_episode_length + 1`` steps). Episodes still running at the end are "unfinished".
        path: if given, the rollout is also written there (``.npz``).
        reset: reset the env first (so that every episode starts at frame 0); pass False to record from
            the env's current state (frame 0 is then mid-episode for envs that were running).
        method: a name for the controller (stored in the file; default ``act.__name__``).
        terrain_name: the name of the terrain set (``"train"``, ``"test"``), for the record.
        on_step: ``on_step(step, frame)`` after every step with ``frame`` a dict of host arrays (``pos``,
            ``quat``, ``wheels``, ``speed``, ``rpy``, ``reward``, ``done``, ``active``); return True to stop.

    Returns the :class:`Rollout`.
    """
    import torch

    from .eval.trials import outcome_codes

    if steps is not None and (int(steps) != steps or steps < 1):
        raise ValueError(f"steps must be a positive integer, got {steps}")
    if reset:
        env.reset()
    n = env.num_envs
    max_steps = int(steps) if steps is not None else int(env.max_episode_length) + 1
    frame0 = _capture(env)
    frame0["rpy"] = _np(env.rpy).astype(np.float32).copy()
    frames = [frame0]
    levels = _np(env.levels).astype(np.int64).copy()
    goals = _np(env.goals).astype(np.float32).copy()
    actions, rewards, dones = [], [], []
    active = np.ones(n, dtype=bool)
    length = np.zeros(n, dtype=np.int64)
    outcome = np.zeros(n, dtype=np.int64)

    # The env resets finished envs inside step(); capture the state just before that reset so that the
    # terminal pose (on the goal, on its roof) is recorded rather than the next episode's start.
    captured: dict = {}
    hooked = hasattr(env, "_reset_where") and "_reset_where" not in vars(env)
    if hooked:
        original = env._reset_where

        def _reset_hook(mask):
            captured["frame"] = _capture(env)
            return original(mask)

        env._reset_where = _reset_hook
    obs = env.get_observations()
    t0 = time.time()
    try:
        for step in range(max_steps):
            with torch.inference_mode():
                a = act(obs, env)
            a_t = torch.as_tensor(a, device=env.device, dtype=torch.float32)
            obs, _, done_t, _ = env.step(a_t)
            fr = captured.pop("frame", None) or _capture(env)
            fr["rpy"] = _np(env.last_rpy).astype(np.float32).copy()
            done = _np(done_t).astype(bool) & active
            a_np = np.nan_to_num(_np(a_t).astype(np.float32)).clip(-1.0, 1.0)
            r_np = _np(env.reward_buf).astype(np.float32).copy()
            prev = frames[-1]
            for k in ("pos", "quat", "wheels", "speed", "rpy"):
                keep = ~active
                if keep.any():
                    fr[k][keep] = prev[k][keep]
            actions.append(np.where(active[:, None], a_np, 0.0).astype(np.float32))
            rewards.append(np.where(active, r_np, 0.0).astype(np.float32))
            dones.append(done)
            length += active
            if done.any():
                code = _np(outcome_codes(env, env.success_buf))
                outcome = np.where(done, code, outcome)
            frames.append(fr)
            was_active = active.copy()
            active = active & ~done
            if on_step is not None:
                info = dict(fr, reward=rewards[-1], done=done, active=was_active)
                if on_step(step, info):
                    break
            if not active.any():
                break
    finally:
        if hooked:
            del env._reset_where
    num_frames = len(frames)
    valid = np.ones((num_frames, n), dtype=bool)
    for e in range(n):
        valid[int(length[e]) + 1 :, e] = False

    terrain = env.terrain
    p = env.params
    pos0 = frames[0]["pos"]
    start = np.stack([pos0[:, 0], pos0[:, 1], frames[0]["rpy"][:, 2]], axis=1).astype(np.float32)
    friction = np.asarray(getattr(terrain, "friction_map", 0.9))
    meta = {
        "format": FORMAT,
        "preset": getattr(env, "preset", ""),
        "terrain_name": terrain_name or getattr(env, "terrain_name", "") or "",
        "method": method or getattr(act, "__name__", type(act).__name__),
        "vehicle": p.to_dict(),
        "task": env.task.to_dict() if hasattr(env, "task") else {},
        "restitution": float(getattr(terrain, "restitution", 0.01)),
        "friction": float(friction.flat[0]) if np.all(friction == friction.flat[0]) else friction.tolist(),
        "seed": int(getattr(env, "seed", 0)),
        "fixed_level": getattr(env, "fixed_level", None),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "wall_time_s": round(time.time() - t0, 3),
    }
    rollout = Rollout(
        pos=np.stack([f["pos"] for f in frames]),
        quat=np.stack([f["quat"] for f in frames]),
        wheels=np.stack([f["wheels"] for f in frames]),
        rpy=np.stack([f["rpy"] for f in frames]),
        speed=np.stack([f["speed"] for f in frames]),
        valid=valid,
        actions=np.stack(actions) if actions else np.zeros((0, n, 2), np.float32),
        rewards=np.stack(rewards) if rewards else np.zeros((0, n), np.float32),
        done=np.stack(dones) if dones else np.zeros((0, n), bool),
        length=length,
        outcome=np.array([OUTCOMES[int(c)] for c in outcome]),
        goal=goals,
        start=start,
        meta=meta,
        **scene_fields(env, levels),
    )
    _validate(rollout.arrays(), "recorded rollout")
    if path is not None:
        rollout.save(path)
    return rollout


def quat_xyzw_to_wxyz(q) -> np.ndarray:
    """Reorder quaternions from xyzw (vwarp) to wxyz (viser, three.js order in viser's API)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


__all__ = ["FORMAT", "OUTCOMES", "Rollout", "load_rollout", "record_rollout", "rollout_from_arrays", "quat_xyzw_to_wxyz"]
