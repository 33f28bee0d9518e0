"""``TerrainNavEnv``: the paper's navigation POMDP, batched, as an rsl-rl ``VecEnv``.

Per step, on the env's device and without host round trips (except the optional action check):
actions -> low-level targets -> vehicle simulator (one 0.1 s control step) -> reward and termination
(Warp) -> automatic reset of finished envs (level from the sampler, start/goal, vehicle placement;
masked kernels) -> observations: heading error, speed, the 64 x 64 heading-aligned elevation patch
(Warp) and its SWAE latent (frozen torch encoder).

Observation groups (TensorDict):
    ``"policy"``: ``(N, 66)`` = [64-d SWAE latent, heading error / pi, forward speed / max speed]
    ``"patch"``:  ``(N, 1, 64, 64)`` the normalised patch (for CNN users)
    ``"privileged"``: ``(N, 5)`` = [goal distance (m), time left in the episode (s), roll, pitch (rad),
        level weight w of Eq. 1]: what the actor cannot see but the return depends on (the timeout penalty,
        the progress still to be paid, the terrain's amplitude, to which the min-max patch is blind); for an
        asymmetric critic (``vwarp.train --privileged-critic``), never for the actor.
    ``"relief"``: ``(N, 1)`` the patch's height range before normalisation (m): the amplitude the min-max
        patch hides (a 5 cm and a 2 m rock give the same normalised patch); an optional actor input
        (``vwarp.train --relief-obs``), beyond the paper's observation.
    ``"height_scan"`` (only with ``height_scan_obs``): ``(N, 64)`` the patch averaged over 8 x 8 cells, in metres
        relative to the patch centre (:mod:`vwarp.env.height_scan`): a metric, coarse view of the terrain ahead; an
        optional actor input (``vwarp.train --height-scan-obs``), beyond the paper's observation.
Actions ``(N, 2)`` in [-1, 1]: [steering, speed]; steering x max_steer (rad, + = left), speed x max_speed (m/s).
Out-of-range actions are clipped; non-finite actions raise ``ValueError`` naming the envs.

``extras``: ``"time_outs"`` (see :mod:`vwarp.env.task` for the timeout semantics), ``"log"`` (moving
averages over finished episodes, keyed ``"Episode/<name>"``: success rate, progress, mean |roll|/|pitch|, episode length),
``"episode_level"`` (level each env played in the step just taken), ``"success"``, ``"terminated"``. An episode
ended as stuck (training's ``TaskConfig.reward.stuck_end_time``, see :mod:`vwarp.env.task`) is terminal, never a
time-out to bootstrap over; :attr:`stuck_buf` marks it.
Per-level episode and success counts live in :attr:`level_episodes` / :attr:`level_successes`.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

from ..checks import is_integer
from ..cpu_shards import check_cpu_threads, default_cpu_threads
from ..terrain import TerrainSet, named_terrain
from ..vehicle import Model, Simulator, vehicle_preset
from . import task as T
from .height_scan import SCAN_CELLS, height_scan
from .patch import PATCH_SIZE, PatchSampler

try:  # rsl-rl's abstract base class, when installed
    from rsl_rl.env import VecEnv as _VecEnvBase
except ImportError:  # pragma: no cover
    _VecEnvBase = object


def _torch_device(device: wp.context.Device) -> torch.device:
    return torch.device(wp.device_to_torch(device))


BACKENDS = ("vwarp", "newton")


def encoder_channels_last(precision: str, device: torch.device) -> bool:
    """Whether an env's inference encoder runs with NHWC (channels-last) weights (decided when the env is built).

    Under bf16 always: +37 % training throughput on an H100 (with the folding), +45 % bf16 encoder
    speed on a bf16 CPU (RESULTS.md, session 5). In fp32 on a CPU when torch uses more than one thread:
    oneDNN's NHWC convolutions use the second thread better (2 threads, 128 patches on a 2-core Xeon
    without bf16: 1.3-1.6x faster, the env step ~1.15-1.3x; one thread: 0.8x in one run, 1.16x in
    another, so NCHW stays; ``benchmarks/encoder_layout.py``, RESULTS.md session 8). fp32 on CUDA: NCHW
    (not measured)."""
    if precision == "bf16":
        return True
    return device.type == "cpu" and torch.get_num_threads() > 1


def _make_simulator(backend: str, model: Model, level: int | None, options: dict | None, cpu_threads: int = 1):
    """The vehicle simulator of ``backend`` (see :data:`BACKENDS`); newton is imported only for ``"newton"``."""
    if backend == "newton":
        from ..newton_ref.backend import NewtonSimulator

        return NewtonSimulator(model, level=level, **(options or {}))
    return Simulator(model, cpu_threads=cpu_threads)


def check_action_repeat(action_repeat) -> int:
    """``action_repeat`` (control steps per decision) as an int; ``ValueError`` unless it is a positive integer."""
    if isinstance(action_repeat, bool) or int(action_repeat) != action_repeat or action_repeat < 1:
        raise ValueError(f"action_repeat must be a positive integer (control steps per decision), got {action_repeat!r}")
    return int(action_repeat)


class TerrainNavEnv(_VecEnvBase):
    """Batched navigation on vertically challenging terrain (rsl-rl ``VecEnv``).

    Args:
        num_envs: number of parallel envs.
        preset: ``"v4w"`` or ``"hmmwv"`` (vehicle, terrain scale, task geometry, patch size, encoder).
        terrain: a :class:`TerrainSet` (default: the named ``"train"`` set of the preset).
        sampler: a level sampler (:mod:`vwarp.curriculum`); default uniform over the terrain's levels.
        device: Warp device (``"cpu"``, ``"cuda:0"``; default Warp's default device).
        task: a :class:`~vwarp.env.task.TaskConfig` (default: the preset's).
        encoder: a frozen SWAE encoder (default: the shipped one of the preset), or ``False`` for no
            encoder (the latent part of ``"policy"`` is then zeros).
        normalisation: patch normalisation, ``"minmax"`` (the original's) or ``"relative"`` (height
            relative to the vehicle's CG divided by ``relative_scale`` m).
        seed: seed of start/goal sampling (an int32).
        validate_actions: check actions for NaN/Inf each step (one device sync per step).
        fixed_level: if given, every episode uses this level (evaluation); the sampler is not used.
        vehicle_overrides: changes to the vehicle preset's :class:`~vwarp.vehicle.VehicleParams`.
        reward_scale: the rewards returned by :meth:`step` are the paper's times this factor (training
            uses 0.01 so that value targets are of order 1); episode statistics stay unscaled.
        record_draws: let the sampler record its draws (staleness) at each reset; multi-process
            training passes False and records every rank's draws at the end of each rollout.
        patch_obs: include the ``"patch"`` group in the observations. Training passes False: rsl-rl's
            rollout storage keeps every group of every step (16 KiB per env-step for the patch), which
            the paper's policy never reads.
        encoder_precision: ``"fp32"`` (default), ``"bf16"`` (autocast; latents within 0.25-0.35 % RMS of fp32)
            or ``"auto"`` (bf16 where it is native, see :func:`vwarp.encoders.swae.resolve_precision`).
        backend: vehicle physics, ``"vwarp"`` (default; :class:`~vwarp.vehicle.Simulator`) or ``"newton"``
            (the Newton multibody reference, :class:`vwarp.newton_ref.backend.NewtonSimulator`; needs
            ``fixed_level``, newton and mujoco-warp; slow: tens of env-steps/s on a CPU core). Observations,
            rewards and termination are computed by the same kernels from the same :class:`~vwarp.vehicle.State`.
        backend_options: keyword arguments of the newton backend (``solver``, ``hfield_cell``, ...).
        height_scan_obs: include the ``"height_scan"`` group (computed only then; settable later through
            :attr:`height_scan_obs`, e.g. when a policy that reads it is loaded onto an env).
        action_repeat: control steps (0.1 s each) one :meth:`step` holds its action for (1: the paper's 10 Hz
            decisions). An env whose episode ends within them stops there: its reward sums the control steps up to
            the end, its flags and statistics are those of the end, and it is reset after the last of them. The
            observation is taken once, after the last. Evaluation keeps ``action_repeat=1`` and holds the policy's
            action with :func:`vwarp.eval.trials.held_actor` (the same decisions at the same control steps).
        cpu_threads: CPU only: threads for the simulator's fused step and the patch cutter, each a
            single-threaded Warp kernel otherwise (:mod:`vwarp.cpu_shards`; the same results for any
            count). Default: torch's thread count (:func:`vwarp.cpu_shards.default_cpu_threads`).
    """

    num_actions = 2

    def __init__(
        self,
        num_envs: int,
        preset: str = "v4w",
        terrain: TerrainSet | None = None,
        sampler=None,
        device=None,
        task: T.TaskConfig | None = None,
        encoder=None,
        normalisation: str = "minmax",
        relative_scale: float = 1.0,
        seed: int = 0,
        validate_actions: bool = True,
        fixed_level: int | None = None,
        vehicle_overrides: dict | None = None,
        reward_scale: float = 1.0,
        record_draws: bool = True,
        patch_obs: bool = True,
        encoder_precision: str = "fp32",
        backend: str = "vwarp",
        backend_options: dict | None = None,
        cpu_threads: int | None = None,
        height_scan_obs: bool = False,
        action_repeat: int = 1,
    ):
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        if backend_options and backend != "newton":
            raise ValueError(f"backend_options are options of the newton backend, not of {backend!r}")
        self.action_repeat = check_action_repeat(action_repeat)
        self.backend = backend
        self.num_envs = int(num_envs)
        self.preset = preset
        self.params = vehicle_preset(preset, **(vehicle_overrides or {}))
        self.task = task if task is not None else T.task_config(preset)
        self.wp_device = wp.get_device(device) if terrain is None else terrain.device
        self.device = _torch_device(self.wp_device)
        cpu_threads = check_cpu_threads(default_cpu_threads() if cpu_threads is None else cpu_threads)
        self.cpu_threads = cpu_threads if self.wp_device.is_cpu else 1  # CUDA: one launch per kernel
        self.terrain = terrain if terrain is not None else named_terrain("train", preset, device=self.wp_device)
        if fixed_level is not None:
            if not is_integer(fixed_level):
                raise TypeError(f"fixed_level must be an integer level index, got {fixed_level!r}")
            if not 0 <= fixed_level < self.terrain.num_levels:
                raise ValueError(f"fixed_level {fixed_level} outside [0, {self.terrain.num_levels - 1}]")
            fixed_level = int(fixed_level)
        self.fixed_level = fixed_level
        if sampler is None and fixed_level is None:
            from ..curriculum import make_sampler

            sampler = make_sampler("uniform", self.terrain.num_levels, device=self.wp_device, seed=seed)
        if sampler is not None and sampler.num_levels != self.terrain.num_levels:
            raise ValueError(f"sampler has {sampler.num_levels} levels, the terrain {self.terrain.num_levels}")
        self.sampler = sampler
        if not is_integer(seed):
            raise TypeError(f"seed must be an integer, got {seed!r}")
        if not -(2**31) <= int(seed) < 2**31:  # the kernels take an int32: 2**32 would wrap onto seed 0's episodes
            raise ValueError(f"seed must fit in 32 bits, [-2**31, 2**31 - 1], got {seed}")
        self.seed = int(seed)
        self.validate_actions = validate_actions
        self.record_draws = bool(record_draws)
        if not (math.isfinite(reward_scale) and reward_scale > 0):
            raise ValueError(f"reward_scale must be positive, got {reward_scale}")
        self.reward_scale = float(reward_scale)
        from ..encoders.swae import resolve_precision

        self.encoder_precision = resolve_precision(encoder_precision, str(self.device))  # "fp32" or "bf16"
        self.patch_obs = bool(patch_obs)
        p = self.params
        self.dt = p.control_dt
        self.max_episode_length = int(round(self.task.episode_time / p.control_dt))
        self.cfg = dict(preset=preset, num_envs=self.num_envs, task=self.task.to_dict(), vehicle=p.to_dict(), normalisation=normalisation)

        n, dev = self.num_envs, self.wp_device
        self.model = Model(p, self.terrain, n, device=dev)
        self.sim = _make_simulator(backend, self.model, fixed_level, backend_options, self.cpu_threads)
        self.state, self._next = self.model.state(), self.model.state()
        self.control = self.model.control()
        self.tc = T.task_const(self.task, p.max_speed, p.max_steer, p.control_dt, self.terrain.size_x, self.terrain.size_y)

        def tz(*shape, dtype=torch.float32):
            return torch.zeros(*shape, dtype=dtype, device=self.device)

        # torch views of Warp arrays (zero copy)
        self._speed_t = wp.to_torch(self.control.speed)
        self._steer_t = wp.to_torch(self.control.steer)
        self._level_weight_t = wp.to_torch(self.model.level_weight)
        # task buffers (torch-owned, Warp views)
        self._episode_length_buf = tz(n, dtype=torch.int64)
        self.levels = tz(n, dtype=torch.int64)
        self.goals = tz(n, 2)
        self._poses = tz(n, 3)
        self.prev_dist = tz(n)
        self.start_dist = tz(n)
        self.reward_buf = tz(n)
        self.done_buf = tz(n, dtype=torch.bool)
        self.success_buf = tz(n, dtype=torch.bool)
        self.timeout_buf = tz(n, dtype=torch.bool)
        self.flipped_buf = tz(n, dtype=torch.bool)
        self.out_buf = tz(n, dtype=torch.bool)
        self.stuck_buf = tz(n, dtype=torch.bool)  # ended as stuck (TaskConfig's reward.stuck_end_time; training only)
        self.best_dist = tz(n)  # best distance to the goal of the episode so far (m), for the stuck ending
        self.best_step = tz(n, dtype=torch.int64)  # the step it was reached
        self.heading_error = tz(n)
        self.speed_obs = tz(n)
        self.rpy = tz(n, 3)
        self.last_rpy = tz(n, 3)
        self.dist = tz(n)
        self._px, self._py, self._pyaw = tz(n), tz(n), tz(n)
        self._counter = wp.zeros(1, dtype=wp.int32, device=dev)
        self._w = {name: wp.from_torch(getattr(self, name), dtype=dt) for name, dt in (
            ("_episode_length_buf", wp.int64), ("goals", wp.vec2), ("_poses", wp.vec3), ("prev_dist", wp.float32), ("reward_buf", wp.float32),
            ("done_buf", wp.bool), ("success_buf", wp.bool), ("timeout_buf", wp.bool), ("flipped_buf", wp.bool), ("out_buf", wp.bool), ("stuck_buf", wp.bool), ("best_dist", wp.float32), ("best_step", wp.int64),
            ("heading_error", wp.float32), ("speed_obs", wp.float32), ("rpy", wp.vec3), ("dist", wp.float32))}
        # episode accumulators and statistics
        self._sum_abs_roll = tz(n)
        self._sum_abs_pitch = tz(n)
        self.episode_return = tz(n)
        self.level_episodes = tz(self.terrain.num_levels, dtype=torch.int64)
        self.level_successes = tz(self.terrain.num_levels, dtype=torch.int64)
        self._ema = {k: torch.zeros((), device=self.device) for k in ("success_rate", "progress", "abs_roll_deg", "abs_pitch_deg", "length_s", "return")}
        self._ema_weight = torch.zeros((), device=self.device)
        # observations
        self.patch_size = PATCH_SIZE.get(preset, PATCH_SIZE["v4w"])
        self.normalisation = normalisation
        self.patches = PatchSampler(self.terrain, n, size=self.patch_size, normalisation=normalisation, scale=relative_scale, cpu_threads=self.cpu_threads)
        if encoder is None:
            from ..encoders.swae import load_pretrained

            encoder = load_pretrained(preset, device=self.device)
        self.encoder = encoder if encoder is not False else None
        if self.encoder is not None:
            from ..encoders.swae import patch_mismatch

            err = patch_mismatch(self.encoder, self.patch_size, normalisation)
            if err:
                raise ValueError(err)
        self.latent_dim = self.encoder.latent_dim if self.encoder is not None else 64
        self.encoder_channels_last = False  # set below with the encoder (see encoder_channels_last)
        if self.encoder is not None:
            from ..encoders.swae import fused_for_inference

            # BatchNorm folded (same latents); weights channels-last where encoder_channels_last says, so
            # cuDNN / oneDNN run NHWC kernels (the 1-channel input is both layouts at once; latents within
            # float rounding).
            self._inference_encoder = fused_for_inference(self.encoder)
            self.encoder_channels_last = encoder_channels_last(self.encoder_precision, self.device)
            if self.encoder_channels_last:
                self._inference_encoder = self._inference_encoder.to(memory_format=torch.channels_last)
        self.latent = tz(n, self.latent_dim)
        self.relief = tz(n)
        self.height_scan = tz(n, SCAN_CELLS * SCAN_CELLS)
        self._height_scan_obs = bool(height_scan_obs)
        self._all = torch.ones(n, dtype=torch.bool, device=self.device)
        self.reset()

    # ------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        """Current observations: ``"policy"`` (N, 66), ``"privileged"`` (N, 5), ``"relief"`` (N, 1), with :attr:`height_scan_obs` ``"height_scan"`` (N, 64) and, unless ``patch_obs=False``, ``"patch"`` (N, 1, 64, 64)."""
        policy = torch.cat([self.latent, self.heading_error[:, None], self.speed_obs[:, None]], dim=1)
        time_left = (self.max_episode_length - self.episode_length_buf).float() * self.dt
        privileged = torch.stack([self.dist, time_left, self.rpy[:, 0], self.rpy[:, 1], self._level_weight_t], dim=1)
        groups = {"policy": policy, "privileged": privileged, "relief": self.relief[:, None]}
        if self._height_scan_obs:
            groups["height_scan"] = self.height_scan
        if self.patch_obs:
            groups["patch"] = self.patches.out_torch
        return TensorDict(groups, batch_size=[self.num_envs], device=self.device)

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """``(N,)`` int64 control steps into each env's episode (rsl-rl's name)."""
        return self._episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value) -> None:
        # copied into the buffer the kernels see: rsl-rl's ``learn(init_at_random_ep_len=True)`` assigns a new tensor
        if value is not self._episode_length_buf:
            self._episode_length_buf.copy_(torch.as_tensor(value, device=self.device).to(torch.int64))
            self.best_step.copy_(self._episode_length_buf)  # the stuck ending's window starts at the new length

    def reset(self) -> TensorDict:
        """Reset every env; returns the observations."""
        self._reset_where(self._all)
        self._observe()
        return self.get_observations()

    def step(self, actions: torch.Tensor):
        """Advance all envs by :attr:`action_repeat` control steps (0.1 s each) with ``actions`` (N, 2) in [-1, 1]
        (steering, speed). Returns ``(obs, rewards, dones, extras)``."""
        a = torch.as_tensor(actions, device=self.device, dtype=torch.float32)
        if a.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.num_actions}), got {tuple(a.shape)}")
        if self.validate_actions:
            bad = ~torch.isfinite(a).all(dim=1)
            if bool(bad.any()):
                ids = bad.nonzero().flatten().tolist()
                raise ValueError(f"non-finite actions (NaN/Inf) for env(s) {ids[:20]}{' ...' if len(ids) > 20 else ''}")
        a = a.clamp(-1.0, 1.0)
        p = self.params
        self._steer_t.copy_(a[:, 0] * p.max_steer)
        self._speed_t.copy_(a[:, 1] * p.max_speed)
        if self.action_repeat == 1:
            self._control_step()
            self.last_rpy.copy_(self.rpy)  # roll, pitch, yaw at the end of the step (before any reset)
            self._sum_abs_roll += self.rpy[:, 0].abs()
            self._sum_abs_pitch += self.rpy[:, 1].abs()
            self.episode_return += self.reward_buf
            reward = self.reward_buf
        else:
            reward = self._repeated_control_steps()
        done = self.done_buf.clone()
        rewards = reward * self.reward_scale
        extras = self._finish_episodes(done)
        self._reset_where(done)
        extras["next_level"] = self.levels.clone()  # the levels of the new episodes (where terminated)
        self._observe()
        return self.get_observations(), rewards, done.to(torch.long), extras

    # ------------------------------------------------------------------ internals
    def _control_step(self, advance=1) -> None:
        """One control step of the simulator with the current controls, then its reward and flags; the episode lengths
        grow by ``advance`` (1, or per env: 0 where an episode has already ended)."""
        self.sim.step(self.state, self._next, self.control)
        self.state, self._next = self._next, self.state
        self.episode_length_buf += advance
        self._evaluate_step()

    def _repeated_control_steps(self) -> torch.Tensor:
        """:attr:`action_repeat` control steps with the current controls; each env counts only those up to the end of
        its episode (its reward, flags, distance, end angles :attr:`last_rpy`, roll/pitch sums and length are then held;
        the simulator steps it on until the reset). Returns the summed rewards (N,), also left in :attr:`reward_buf`."""
        flags = (self.done_buf, self.success_buf, self.timeout_buf, self.flipped_buf, self.out_buf, self.stuck_buf)
        ended = [torch.zeros_like(f) for f in flags]
        alive = torch.ones_like(self.done_buf)
        total = torch.zeros_like(self.reward_buf)
        end_dist = self.dist.clone()
        zero = torch.zeros_like(self.reward_buf)
        for _ in range(self.action_repeat):
            self._control_step(alive.long())  # an ended episode's length stays that of its end
            reward = torch.where(alive, self.reward_buf, zero)  # where, not a product: a state gone wild after the end stays out
            total += reward
            self.episode_return += reward
            self._sum_abs_roll += torch.where(alive, self.rpy[:, 0].abs(), zero)
            self._sum_abs_pitch += torch.where(alive, self.rpy[:, 1].abs(), zero)
            self.last_rpy.copy_(torch.where(alive[:, None], self.rpy, self.last_rpy))
            end_dist = torch.where(alive, self.dist, end_dist)
            for e, f in zip(ended, flags):
                e |= f & alive
            alive &= ~self.done_buf
        for e, f in zip(ended, flags):
            f.copy_(e)
        self.dist.copy_(end_dist)
        self.reward_buf.copy_(total)
        return total

    def _evaluate_step(self) -> None:
        """Reward, termination flags, and the step-end observables (rpy, distance) of the current state."""
        dev, w = self.wp_device, self._w
        wp.launch(
            T.reward_kernel,
            self.num_envs,
            inputs=[self.tc, self.state.pos, self.state.rot, w["goals"], w["prev_dist"], w["_episode_length_buf"]],
            outputs=[w["reward_buf"], w["done_buf"], w["success_buf"], w["timeout_buf"], w["flipped_buf"], w["out_buf"], w["dist"], w["best_dist"], w["best_step"], w["stuck_buf"]],
            device=dev,
        )
        self.prev_dist.copy_(self.dist)
        self._observe_scalars()

    def _finish_episodes(self, done: torch.Tensor) -> dict:
        """Statistics of the episodes that ended in this step (device ops only) and the extras dict."""
        d = done.float()
        n_done = d.sum()
        steps = self.episode_length_buf.clamp(min=1).float()
        progress = (1.0 - self.dist / self.start_dist.clamp(min=1e-6)).clamp(-1.0, 1.0)
        values = {
            "success_rate": self.success_buf.float(),
            "progress": progress,
            "abs_roll_deg": torch.rad2deg(self._sum_abs_roll / steps),
            "abs_pitch_deg": torch.rad2deg(self._sum_abs_pitch / steps),
            "length_s": steps * self.dt,
            "return": self.episode_return,
        }
        # exponential moving averages over finished episodes (about the last 200)
        alpha = 1.0 - (1.0 - 1.0 / 200.0) ** n_done
        safe = n_done.clamp(min=1.0)
        first = self._ema_weight == 0
        for k, v in values.items():
            mean = (v * d).sum() / safe
            target = torch.where(first, mean, self._ema[k] + alpha * (mean - self._ema[k]))
            self._ema[k] = torch.where(n_done > 0, target, self._ema[k])
        self._ema_weight = torch.where(n_done > 0, torch.ones_like(self._ema_weight), self._ema_weight)
        idx = self.levels
        self.level_episodes.scatter_add_(0, idx, done.long())
        self.level_successes.scatter_add_(0, idx, (done & self.success_buf).long())
        time_outs = self.timeout_buf & done if not self.task_timeout_is_terminal else torch.zeros_like(done)
        log = {f"Episode/{k}": v.clone() for k, v in self._ema.items()}  # TensorBoard's "Episode" group (rsl-rl logs keys with a "/" as they are)
        return {
            "time_outs": time_outs,
            "log": log,
            "episode_level": self.levels.clone(),
            "success": self.success_buf & done,
            "terminated": done,
        }

    @property
    def task_timeout_is_terminal(self) -> bool:
        """True: the timeout ends the episode as a terminal outcome (see :mod:`vwarp.env.task`)."""
        return getattr(self, "_timeout_terminal", True)

    def set_timeout_is_terminal(self, terminal: bool) -> None:
        """Choose whether time-outs are terminal (default, the paper's) or truncations rsl-rl bootstraps."""
        self._timeout_terminal = bool(terminal)

    def _reset_where(self, mask: torch.Tensor) -> None:
        """Start new episodes in the envs where ``mask`` holds (device ops and masked kernels only)."""
        dev, w = self.wp_device, self._w
        if self.fixed_level is not None:
            self.levels.masked_fill_(mask, self.fixed_level)
        else:
            self.sampler.resample_(self.levels, mask, record=self.record_draws)
        weight = self.levels.float() / float(self.terrain.num_levels - 1)
        self._level_weight_t.copy_(torch.where(mask, weight, self._level_weight_t))
        mask_wp = wp.from_torch(mask.contiguous(), dtype=wp.bool)
        wp.launch(T.sample_episode_kernel, self.num_envs, inputs=[self.tc, self.seed, self._counter, mask_wp], outputs=[w["_poses"], w["goals"]], device=dev)
        wp.launch(T.advance_counter_kernel, 1, inputs=[self._counter], device=dev)
        self.sim.reset_masked(self.state, mask_wp, w["_poses"], drop=self.task.drop_height)
        start = torch.linalg.norm(self.goals - self._poses[:, :2], dim=1)
        self.prev_dist.copy_(torch.where(mask, start, self.prev_dist))
        self.start_dist.copy_(torch.where(mask, start, self.start_dist))
        self.best_dist.copy_(torch.where(mask, start, self.best_dist))
        self.best_step.masked_fill_(mask, 0)
        self.episode_length_buf.masked_fill_(mask, 0)
        for buf in (self._sum_abs_roll, self._sum_abs_pitch, self.episode_return):
            buf.masked_fill_(mask, 0.0)

    def _observe_scalars(self) -> None:
        """Heading error, speed observation, roll/pitch/yaw and goal distance of the current state."""
        w = self._w
        wp.launch(
            T.observe_scalars_kernel,
            self.num_envs,
            inputs=[self.tc, self.state.pos, self.state.rot, self.state.vel, w["goals"]],
            outputs=[w["heading_error"], w["speed_obs"], w["rpy"], w["dist"]],
            device=self.wp_device,
        )

    def _observe(self) -> None:
        """Heading error, speed, roll/pitch/yaw, and the patch + latent of the current state."""
        dev, w = self.wp_device, self._w
        self._observe_scalars()
        pos = wp.to_torch(self.state.pos)
        self._px.copy_(pos[:, 0])
        self._py.copy_(pos[:, 1])
        self._pyaw.copy_(self.rpy[:, 2])
        z = None
        if self.normalisation == "relative":
            z = pos[:, 2].contiguous()
        self.patches(self._px, self._py, self._pyaw, self._level_weight_t, z=z)
        self.relief.copy_(self.patches.height_range())
        if self._height_scan_obs:
            self._observe_height_scan()
        if self.encoder is not None:
            from ..encoders.swae import encode

            self.latent.copy_(encode(self._inference_encoder, self.patches.out_torch, bf16=self.encoder_precision == "bf16"))

    def _observe_height_scan(self) -> None:
        """The height scan (m) of the current patches (their height range is :attr:`relief`)."""
        self.height_scan.copy_(height_scan(self.patches.out_torch, self.patches.metres_per_unit(self.relief)))

    @property
    def height_scan_obs(self) -> bool:
        """Whether the observations hold the ``"height_scan"`` group; setting it True computes the current scan."""
        return self._height_scan_obs

    @height_scan_obs.setter
    def height_scan_obs(self, on: bool) -> None:
        if on and not self._height_scan_obs:
            self._observe_height_scan()  # of the patches cut at the last observation
        self._height_scan_obs = bool(on)

    # ------------------------------------------------------------------ helpers for users
    def level_success_rates(self) -> torch.Tensor:
        """Success rate per level over all finished episodes so far (NaN where none), ``(num_levels,)``."""
        e = self.level_episodes.float()
        return torch.where(e > 0, self.level_successes.float() / e.clamp(min=1), torch.full_like(e, float("nan")))

    def close(self) -> None:
        """Nothing to release (all memory is owned by Python objects)."""
