"""Host side of the vehicle simulator: batched Model / State / Control and the Simulator that steps them.

Follows Newton's split: a :class:`Model` holds what does not change during a step (vehicle constants,
per-env terrain level and domain-randomisation scales), a :class:`State` what does, a
:class:`Control` the inputs. ``Simulator.step(state_in, state_out, control)`` advances one control
step (``params.control_dt``, 0.1 s by default) and never keeps hidden state.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ..cpu_shards import ShardLauncher, check_cpu_threads, shard_ranges, sharding_applies, slice_struct
from ..terrain.terrain_set import TerrainSet
from . import kernels as K
from .differentiable import place_kernel, place_masked_kernel, substep_kernel
from .fused import CUDA_DEFAULT_REGISTER_CAP, FUSED_KERNELS, RAY_CASTS, REGISTER_CAPS, ordered_fused_kernel
from .hostmath import ackermann, quat_axis_angle, quat_mul, quat_rotate
from .params import GRAVITY, VehicleParams, vehicle_preset

# Wheel ray angles from straight down (rad), forward positive: the lower half of the rim.
_WHEEL_RAY_ANGLES = np.radians([-90.0, -60.0, -30.0, 0.0, 30.0, 60.0, 90.0])


def _vehicle_const(p: VehicleParams, device) -> K.VehicleConst:
    d = p.derived()
    vc = K.VehicleConst()
    vc.dt = p.substep
    vc.num_substeps = p.num_substeps
    vc.gravity = GRAVITY
    vc.mass = p.mass
    vc.inertia = wp.mat33(*d["inertia"].ravel())
    vc.inertia_inv = wp.mat33(*np.linalg.inv(d["inertia"]).ravel())
    vc.mounts = wp.array(d["mounts"].astype(np.float32), dtype=wp.vec3, device=device)
    vc.wheel_rays = wp.array(np.stack([np.cos(_WHEEL_RAY_ANGLES), np.sin(_WHEEL_RAY_ANGLES)], 1).astype(np.float32), dtype=wp.vec2, device=device)
    probes = d["body_probes"].astype(np.float32)
    vc.body_ray_from = wp.array(probes[:, 0], dtype=wp.vec3, device=device)
    seg = probes[:, 1].astype(np.float64) - probes[:, 0]
    seg_len = np.linalg.norm(seg, axis=1, keepdims=True)
    usable = np.isfinite(seg_len[:, 0]) & (seg_len[:, 0] > 0.0)
    if not usable.all():
        raise ValueError(f"every chassis ray (body_probes) needs two distinct finite end points; rays {np.flatnonzero(~usable).tolist()} have none")
    vc.body_ray_dir = wp.array(np.concatenate([seg / seg_len, seg_len], 1).astype(np.float32), dtype=wp.vec4, device=device)
    groups = np.asarray(d["body_probe_groups"], dtype=np.int32)
    if groups[0, 0] != 0 or groups[-1, 1] != len(probes) or np.any(groups[1:, 0] != groups[:-1, 1]) or np.any(groups[:, 1] <= groups[:, 0]):
        raise ValueError(f"body_probe_groups must be consecutive non-empty runs covering all {len(probes)} chassis rays, got {groups.tolist()}")
    boxes = [probes[a:b].reshape(-1, 3) for a, b in groups]
    lo = np.array([p.min(axis=0) for p in boxes])
    hi = np.array([p.max(axis=0) for p in boxes])
    vc.body_group_range = wp.array(groups, dtype=wp.vec2i, device=device)
    vc.body_group_centre = wp.array((0.5 * (lo + hi)).astype(np.float32), dtype=wp.vec3, device=device)
    vc.body_group_half = wp.array((0.5 * (hi - lo)).astype(np.float32), dtype=wp.vec3, device=device)
    vc.susp_k = wp.vec4(*d["susp_k"])
    vc.susp_c = wp.vec4(*d["susp_c"])
    vc.susp_preload = wp.vec4(*d["susp_preload"])
    vc.antiroll_k = wp.vec4(*d["antiroll_k"])
    vc.drag_brake_speed = 0.02 * p.max_speed
    vc.brake_speed_eps = 1.0e-5 * p.max_speed
    vc.susp_travel = p.susp_travel
    vc.stop_k = d["stop_k"]
    vc.stop_c = d["stop_c"]
    vc.unsprung_mass = p.unsprung_mass
    vc.wheel_radius = p.wheel_radius
    vc.wheel_half_width = 0.5 * p.wheel_width
    vc.contact_k = d["contact_k"]
    vc.contact_c = d["contact_c"]
    vc.contact_c_depth = d["contact_c_depth"]
    vc.tyre_k = d["tyre_k"]
    vc.tyre_c = d["tyre_c"]
    vc.tyre_k_lat = d["tyre_k_lat"]
    vc.tyre_c_lat = d["tyre_c_lat"]
    vc.tyre_relaxation = p.tyre_relaxation
    vc.body_k = d["body_k"]
    vc.body_c = d["body_c"]
    vc.body_c_depth = d["body_c_depth"]
    vc.body_slip_eps = 0.02 * p.max_speed
    vc.drive_inertia = p.drive_inertia
    vc.drive_damping = p.drive_damping
    vc.motor_torque = p.motor_torque
    vc.motor_free_speed = p.free_speed_factor * p.max_speed / p.wheel_radius
    vc.brake_torque = p.brake_torque
    vc.speed_kp = p.speed_kp
    vc.speed_ki = p.speed_ki
    vc.integ_limit = 1.0 / max(p.speed_ki, 1e-6)
    vc.max_speed = p.max_speed
    vc.max_steer = p.max_steer
    vc.steer_rate = p.steer_rate
    vc.steer_tau = p.steer_time_constant
    vc.wheelbase = p.wheelbase
    vc.track = p.track
    vc.rest_compression = float(d["static_compression"].mean())
    vc.rest_height = p.cg_height
    return vc


def _is_per_env(a, dtype, num_envs: int, device) -> bool:
    """Whether ``a`` is a 1-D Warp array of ``dtype`` with one entry per env on ``device`` (what a kernel indexes by env)."""
    return isinstance(a, wp.array) and a.ndim == 1 and a.dtype == dtype and a.shape[0] == num_envs and a.device == device


class _BatchArrays:
    """Per-env Warp arrays that are also fields of a kernel struct (``self.arrays``): assigning one of ``_BOUND``
    (e.g. ``control.speed = wp.array(...)``) checks its dtype, length and device and rebinds the struct too, so that the
    kernels read what the attribute holds (they would otherwise go on reading the array set at construction)."""

    _BOUND: dict = {}

    def __setattr__(self, name, value):
        dtype = self._BOUND.get(name)
        if dtype is not None and "arrays" in self.__dict__:
            n, dev = self.num_envs, wp.get_device(self.device)
            if not _is_per_env(value, dtype, n, dev):
                got = f"{value.dtype.__name__}[{value.shape[0] if value.ndim == 1 else value.shape}] on {value.device}" if isinstance(value, wp.array) else type(value).__name__
                raise ValueError(f"{type(self).__name__}.{name} must be a 1-D Warp array of {getattr(dtype, '__name__', dtype)} with {n} entries on {dev}, got {got} "
                                 f"(or fill the existing one: .{name}.assign(values))")
            setattr(self.arrays, name, value)
            object.__setattr__(self, "_rebinds", self.__dict__.get("_rebinds", 0) + 1)  # launch arguments cached from the old arrays are stale
        object.__setattr__(self, name, value)


def _check_batch(obj, what: str, model: "Model") -> None:
    """Raise ValueError unless ``obj`` (a :class:`State` or :class:`Control`) holds ``model``'s env count on its device
    (a kernel would read past the end of a smaller one, or write past it)."""
    n = getattr(obj, "num_envs", None)
    if n != model.num_envs or wp.get_device(obj.device) != model.device:
        raise ValueError(f"{what} holds {n} envs on {obj.device}, the model {model.num_envs} on {model.device}: make it with model.state() / model.control()")


class Model(_BatchArrays):
    """Static, batched description of ``num_envs`` vehicles on one :class:`TerrainSet`.

    Attributes:
        params: the :class:`VehicleParams`.
        terrain: the :class:`TerrainSet` all envs drive on.
        num_envs: batch size.
        level_weight: (num_envs,) float array, weight w = i / N of each env's level (paper Eq. 1).
        mass_scale, friction_scale, motor_scale: (num_envs,) per-env multipliers of mass (and
            inertia), terrain friction and motor torque, for domain randomisation (default 1). Set them with
            :meth:`set_scales` (checked), or fill them with ``.assign(values)`` / assign a new float array of
            ``num_envs`` (only the size is checked: keep the scales positive and finite and the weights in [0, 1]).
    """

    _BOUND = {"level_weight": wp.float32, "mass_scale": wp.float32, "friction_scale": wp.float32, "motor_scale": wp.float32}

    def __init__(self, params: VehicleParams | str, terrain: TerrainSet, num_envs: int, device=None, requires_grad: bool = False):
        if isinstance(params, str):
            params = vehicle_preset(params)
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        self.params = params
        self.terrain = terrain
        self.num_envs = int(num_envs)
        self.device = wp.get_device(device if device is not None else terrain.device)
        if self.device != terrain.device:
            raise ValueError(f"terrain lives on {terrain.device} but the model was asked for {self.device}")
        self.requires_grad = requires_grad
        self.const = _vehicle_const(params, self.device)
        n = self.num_envs
        self.level_weight = wp.zeros(n, dtype=float, device=self.device, requires_grad=requires_grad)
        self.mass_scale = wp.ones(n, dtype=float, device=self.device, requires_grad=requires_grad)
        self.friction_scale = wp.ones(n, dtype=float, device=self.device, requires_grad=requires_grad)
        self.motor_scale = wp.ones(n, dtype=float, device=self.device, requires_grad=requires_grad)
        arrays = K.ModelArrays()
        for name in self._BOUND:
            setattr(arrays, name, getattr(self, name))
        self.arrays = arrays

    def set_levels(self, levels) -> None:
        """Set every env's terrain level from integer level indices (one for all, or an array of ``num_envs``)."""
        levels = np.asarray(levels)
        if levels.ndim > 1 or (levels.ndim == 1 and levels.shape[0] != self.num_envs):
            raise ValueError(f"set_levels takes one level or one per env ({self.num_envs}), got shape {levels.shape}")
        w = self.terrain.level_weight(levels).astype(np.float32)
        self.level_weight.assign(np.broadcast_to(w, (self.num_envs,)).copy())

    def set_scales(self, mass=None, friction=None, motor=None) -> None:
        """Set the domain-randomisation multipliers (one value for every env, or one per env; None: unchanged): of the
        mass and inertia (> 0), the terrain friction (>= 0) and the motor torque (>= 0). Checked on the host, so no
        kernel reads a NaN, a negative mass or an array of another length (``.assign`` on the arrays checks none of it)."""
        checked = {}
        for name, values, strict in (("mass_scale", mass, True), ("friction_scale", friction, False), ("motor_scale", motor, False)):
            if values is None:
                continue
            v = np.asarray(values, dtype=np.float64)
            if v.ndim > 1 or (v.ndim == 1 and v.shape[0] != self.num_envs):
                raise ValueError(f"{name}: give one value or one per env ({self.num_envs}), got shape {v.shape}")
            if not np.all(np.isfinite(v)) or np.any(v <= 0.0 if strict else v < 0.0):
                raise ValueError(f"{name} must be finite and {'positive' if strict else 'non-negative'}, got {values!r}")
            checked[name] = np.broadcast_to(v, (self.num_envs,)).astype(np.float32)
        for name, v in checked.items():  # all checked first: a refused call changes nothing
            getattr(self, name).assign(v)

    def state(self) -> "State":
        """A new zeroed :class:`State` for this model (call :meth:`Simulator.reset` to place the vehicles)."""
        return State(self.num_envs, self.device, self.requires_grad)

    def control(self) -> "Control":
        """A new zeroed :class:`Control` for this model."""
        return Control(self.num_envs, self.device, self.requires_grad)


class State(_BatchArrays):
    """Dynamic state of a batch of vehicles (see :class:`vwarp.vehicle.kernels.VehicleVars` for units).

    Arrays (num_envs,): ``pos`` (vec3, m), ``rot`` (quat xyzw, body->world), ``vel`` (vec3, m/s),
    ``omega`` (vec3, rad/s, world), ``susp``/``susp_rate`` (vec4, suspension compression m and m/s),
    ``tyre_x``/``tyre_y`` (vec4, tyre deflection m), ``spin`` (rad/s), ``spin_angle`` (rad),
    ``steer`` (rad), ``integ`` (m), ``load`` (vec4, wheel normal loads N).
    """

    _FIELDS = (
        ("pos", wp.vec3),
        ("rot", wp.quat),
        ("vel", wp.vec3),
        ("omega", wp.vec3),
        ("susp", wp.vec4),
        ("susp_rate", wp.vec4),
        ("tyre_x", wp.vec4),
        ("tyre_y", wp.vec4),
        ("spin", float),
        ("spin_angle", float),
        ("steer", float),
        ("integ", float),
        ("load", wp.vec4),
    )
    _BOUND = {name: wp.float32 if dtype is float else dtype for name, dtype in _FIELDS}

    def __init__(self, num_envs: int, device, requires_grad: bool = False):
        self.num_envs = num_envs
        self.device = device
        arrays = K.StateArrays()
        for name, dtype in self._FIELDS:
            a = wp.zeros(num_envs, dtype=dtype, device=device, requires_grad=requires_grad)
            setattr(self, name, a)
            setattr(arrays, name, a)
        self.arrays = arrays
        self.rot.fill_(wp.quat_identity())

    def assign(self, other: "State") -> None:
        """Copy every array of ``other`` (a state of as many envs) into this state."""
        if getattr(other, "num_envs", None) != self.num_envs:
            raise ValueError(f"cannot assign a state of {getattr(other, 'num_envs', None)} envs to one of {self.num_envs}")
        for name, _ in self._FIELDS:
            wp.copy(getattr(self, name), getattr(other, name))

    def numpy(self) -> dict:
        """Host copy of every array as a dict of numpy arrays (copies, never views of device memory)."""
        return {name: getattr(self, name).numpy().copy() for name, _ in self._FIELDS}


class Control(_BatchArrays):
    """Per-env targets: ``speed`` (m/s) and ``steer`` (rad, virtual centre wheel; + turns left).

    Fill them with ``.assign(values)``. They are not checked on the device (that would cost a sync per step): a NaN
    target drives the car somewhere; :class:`vwarp.env.nav_env.TerrainNavEnv` refuses non-finite actions.
    """

    _BOUND = {"speed": wp.float32, "steer": wp.float32}

    def __init__(self, num_envs: int, device, requires_grad: bool = False):
        self.num_envs = num_envs
        self.device = device
        self.speed = wp.zeros(num_envs, dtype=float, device=device, requires_grad=requires_grad)
        self.steer = wp.zeros(num_envs, dtype=float, device=device, requires_grad=requires_grad)
        arrays = K.ControlArrays()
        for name in self._BOUND:
            setattr(arrays, name, getattr(self, name))
        self.arrays = arrays

    def assign_random(self, rng: np.random.Generator, params: VehicleParams) -> None:
        """Uniform random targets for every env: speeds in +-``params.max_speed`` (m/s), then steering angles in
        +-``params.max_steer`` (rad), drawn from ``rng`` in that order (random driving for tests and benchmarks)."""
        self.speed.assign(rng.uniform(-1, 1, self.num_envs).astype(np.float32) * params.max_speed)
        self.steer.assign(rng.uniform(-1, 1, self.num_envs).astype(np.float32) * params.max_steer)


def _env_ids(env_ids, model: Model) -> wp.array:
    """``env_ids`` (a sequence, numpy or Warp array of distinct env indices) as a Warp int32 array on the model's
    device; ValueError/TypeError for anything a kernel would misread: a boolean mask, non-integers, another shape,
    indices outside [0, num_envs) (a kernel would write past the state's end) or repeated ones."""
    n = model.num_envs
    if isinstance(env_ids, wp.array):
        if env_ids.ndim != 1 or env_ids.dtype != wp.int32 or env_ids.device != model.device:
            raise TypeError(f"env_ids must be a 1-D Warp array of int32 on {model.device}, got {env_ids.dtype.__name__} {env_ids.shape} on {env_ids.device}")
        host = env_ids.numpy()
    else:
        host = np.asarray(env_ids)
        if host.dtype == bool:
            raise TypeError("env_ids is a boolean mask: pass the indices (np.flatnonzero(mask)), or use reset_masked")
        if host.size and not np.issubdtype(host.dtype, np.integer):
            raise TypeError(f"env_ids must be integer env indices, got {host.dtype} values")
        if host.ndim != 1:
            raise ValueError(f"env_ids must be a 1-D sequence of env indices, got shape {host.shape}")
    if host.size and (host.min() < 0 or host.max() >= n):
        raise ValueError(f"env_ids must lie in [0, {n}), got values from {host.min()} to {host.max()}")
    if np.unique(host).size != host.size:
        raise ValueError("env_ids holds an env more than once")
    return env_ids if isinstance(env_ids, wp.array) else wp.array(host.astype(np.int32), dtype=int, device=model.device)


def _poses(poses, model: Model) -> wp.array:
    """``poses`` (rows ``(x, y, yaw)``: an (k, 3) array, or (3,) for one env; or a Warp vec3 array) as a Warp vec3
    array on the model's device; ValueError for another shape or non-finite values."""
    if isinstance(poses, wp.array):
        if poses.ndim != 1 or poses.dtype != wp.vec3 or poses.device != model.device:
            raise TypeError(f"poses must be a 1-D Warp array of vec3 on {model.device}, got {poses.dtype.__name__} {poses.shape} on {poses.device}")
        return poses
    host = np.asarray(poses, dtype=np.float32)
    if host.shape == (3,):
        host = host[None]
    if host.ndim != 2 or host.shape[1] != 3:
        raise ValueError(f"poses must hold one row (x, y, yaw) per env, shape (k, 3), got {host.shape}")
    if not np.isfinite(host).all():
        raise ValueError("poses holds non-finite values")
    return wp.array(host, dtype=wp.vec3, device=model.device)


class Simulator:
    """Steps a :class:`Model`'s vehicles over its terrain.

    Args:
        model: the batched model.
        differentiable: run the substeps one kernel launch each into intermediate buffers so that a
            surrounding ``wp.Tape`` can differentiate the step (slower); otherwise all substeps of a
            control step run fused in one kernel (the fast path). Its resets have adjoints too, so a tape
            that records a reset also differentiates the starting pose (static sag, height and tilt on the
            terrain) with respect to the mass scale, level weight and terrain heights; reset a fresh
            :class:`State` on a tape (a reset overwrites in place: a state that a recorded launch has read or
            written must not be reset).
        register_cap: CUDA only: registers per thread of the fused kernel, one of
            :data:`vwarp.vehicle.fused.REGISTER_CAPS` (0 = the compiler's choice). Fewer registers mean
            more resident threads but some spilling; the results are identical. ``None`` (default):
            :data:`vwarp.vehicle.fused.CUDA_DEFAULT_REGISTER_CAP` (128, 6-7 % faster than 0 on an H200 with fast math)
            on CUDA, 0 on the CPU.
        block_dim: CUDA threads per block of the fused kernel.
        ray_cast: the fused kernel's terrain ray cast, ``"march"`` (default), ``"batched"`` or ``"culled_first"`` (the
            same states bit for bit; height lookups issued in independent batches, more reads but fewer waits
            on memory, see :data:`vwarp.vehicle.fused.RAY_CASTS`). The differentiable path always marches.
        chassis_groups: the fused kernel skips a group of chassis rays at once while the group's box clears the
            terrain's block bound (the same states bit for bit; :func:`vwarp.vehicle.kernels.make_substep`). ``None``
            (default): on the CPU (15-25 % faster there), not on CUDA (14 % slower on an H200: a warp runs both
            branches). The differentiable path always culls in groups.
        cpu_threads: CPU only: the fused step's envs are cut into this many contiguous shards launched
            from as many threads (:mod:`vwarp.cpu_shards`; Warp runs a CPU kernel on one thread). The
            states are bit for bit the same for any count; 1 (default) launches once.
        spatial_order: before each fused step, sort the envs by level weight and then by position on the map (a Morton
            code; :data:`vwarp.vehicle.kernels.spatial_key_kernel`, Warp's radix sort) and let thread ``i`` step the
            ``i``-th env of that order, so that a GPU warp's 32 cars are on one level and near each other. The states
            are bit for bit those of the plain step (each env is computed alike; only the thread differs). Off by
            default (on an H200 3-4 % slower than the plain step, and no help to the chassis groups; RESULTS, lease 11);
            not with ``differentiable`` nor, on the CPU, with ``cpu_threads`` > 1 (the shards are contiguous ranges of
            envs).
    """

    def __init__(self, model: Model, differentiable: bool = False, register_cap: int | None = None, block_dim: int = 256, cpu_threads: int = 1, ray_cast: str = "march", chassis_groups: bool | None = None, spatial_order: bool = False):
        if register_cap is None:
            register_cap = CUDA_DEFAULT_REGISTER_CAP if wp.get_device(model.device).is_cuda else 0
        if register_cap not in REGISTER_CAPS:
            raise ValueError(f"register_cap must be one of {REGISTER_CAPS}, got {register_cap!r}")
        if not (isinstance(block_dim, int) and 32 <= block_dim <= 1024 and block_dim % 32 == 0):
            raise ValueError(f"block_dim must be a multiple of 32 in [32, 1024], got {block_dim!r}")
        if ray_cast not in RAY_CASTS:
            raise ValueError(f"ray_cast must be one of {', '.join(RAY_CASTS)}, got {ray_cast!r}")
        self.model = model
        self.differentiable = differentiable
        if differentiable and model.terrain.lookup_flags_stale():
            # a map's requires_grad was turned on after its lookup shortcuts were set: recompute them
            model.terrain.refresh_bounds()
        self.register_cap = register_cap
        self.block_dim = block_dim
        self.ray_cast = ray_cast
        self.chassis_groups = (not wp.get_device(model.device).is_cuda) if chassis_groups is None else bool(chassis_groups)
        self.cpu_threads = check_cpu_threads(cpu_threads)
        self.spatial_order = bool(spatial_order)
        if self.spatial_order and self.differentiable:
            raise ValueError("spatial_order applies to the fused forward step only, not to differentiable=True")
        if self.spatial_order and self.cpu_threads > 1 and not wp.get_device(model.device).is_cuda:
            raise ValueError("spatial_order needs cpu_threads=1 on the CPU: the CPU shards are contiguous ranges of envs, not an order")
        self._sort_keys = self._sort_values = None  # (2 * num_envs,) int32 each: the radix sort's keys and env ids
        self._scratch: list[State] = []
        self._shards: dict = {}  # (ids of the states and control, cpu_threads, their rebind counts) -> (the three, shard launch args)
        self._launch_shards = ShardLauncher()

    @property
    def control_dt(self) -> float:
        """Duration of one control step, s."""
        return self.model.params.control_dt

    def reset(self, state: State, env_ids, poses, drop: float = 0.0) -> None:
        """Place the envs ``env_ids`` at ``poses`` (rows ``(x, y, yaw)`` in m, m, rad) at rest on the ground.

        The chassis is tilted to the plane through the ground under its four wheels, at its static ride height and
        suspension compression, raised until no unloaded tyre is below the ground, plus ``drop`` metres
        (:func:`vwarp.vehicle.kernels.place_vehicle`; on flat ground it so starts one tyre deflection high). ``env_ids`` and ``poses`` may be numpy arrays or Warp arrays on the model's device.
        """
        m = self.model
        _check_batch(state, "the state", m)
        ids = _env_ids(env_ids, m)
        ps = _poses(poses, m)
        if ids.shape[0] != ps.shape[0]:
            raise ValueError(f"{ids.shape[0]} env ids but {ps.shape[0]} poses")
        if not math.isfinite(drop):
            raise ValueError(f"drop must be a finite height in m, got {drop}")
        kernel = place_kernel if self.differentiable else K.reset_kernel
        wp.launch(kernel, ids.shape[0], inputs=[m.const, m.terrain.data, m.arrays, ids, ps, float(drop), state.arrays], device=m.device)

    def reset_masked(self, state: State, mask: wp.array, poses: wp.array, drop: float = 0.0) -> None:
        """Place every env ``e`` with ``mask[e]`` (bool array, num_envs) at ``poses[e]`` (vec3 array ``(x, y, yaw)``).

        No host round trip: the number of envs being reset need not be known on the host.
        """
        m = self.model
        _check_batch(state, "the state", m)
        for name, a, dtype in (("mask", mask, wp.bool), ("poses", poses, wp.vec3)):
            if not _is_per_env(a, dtype, m.num_envs, m.device):
                raise ValueError(f"reset_masked: {name} must be a Warp array of {dtype.__name__} with one entry per env ({m.num_envs}) on {m.device}")
        if not math.isfinite(drop):
            raise ValueError(f"drop must be a finite height in m, got {drop}")
        kernel = place_masked_kernel if self.differentiable else K.reset_masked_kernel
        wp.launch(kernel, m.num_envs, inputs=[m.const, m.terrain.data, m.arrays, mask, poses, float(drop), state.arrays], device=m.device)

    def step(self, state_in: State, state_out: State, control: Control) -> None:
        """Advance every env by one control step from ``state_in`` into ``state_out`` (must differ)."""
        if state_in is state_out:
            raise ValueError("state_in and state_out must be different State objects (double buffering)")
        m = self.model
        _check_batch(state_in, "state_in", m)
        _check_batch(state_out, "state_out", m)
        _check_batch(control, "the control", m)
        # the order before the CPU shards: one ordered launch over every env (same states), also where spatial_order was
        # switched on after construction, so it is never silently skipped
        if not self.differentiable and self.spatial_order:
            wp.launch(
                ordered_fused_kernel(self.register_cap, self.ray_cast, self.chassis_groups),
                m.num_envs,
                inputs=[m.const, m.terrain.data, m.arrays, control.arrays, state_in.arrays, state_out.arrays, self.spatial_order_of(state_in)],
                device=m.device,
                block_dim=self.block_dim,
            )
            return
        if not self.differentiable and sharding_applies(m.device, self.cpu_threads, m.num_envs):
            self._launch_shards(self._launch_shard, self._step_shards(state_in, state_out, control))
            return
        if not self.differentiable:
            wp.launch(
                FUSED_KERNELS[(self.register_cap, self.ray_cast, self.chassis_groups)],
                m.num_envs,
                inputs=[m.const, m.terrain.data, m.arrays, control.arrays, state_in.arrays, state_out.arrays],
                device=m.device,
                block_dim=self.block_dim,
            )
            return
        n = m.params.num_substeps
        # one fresh state per substep, so a tape sees no array written twice
        prev = state_in
        for k in range(n):
            nxt = state_out if k == n - 1 else State(m.num_envs, m.device, m.requires_grad)
            wp.launch(
                substep_kernel,
                m.num_envs,
                inputs=[m.const, m.terrain.data, m.arrays, control.arrays, prev.arrays, nxt.arrays],
                device=m.device,
            )
            prev = nxt

    def spatial_order_of(self, state: State) -> wp.array:
        """The envs sorted by level weight (64 bins), then by the Morton code of their position (x, y) on a 4096 x 4096
        grid over the map (:data:`vwarp.vehicle.kernels.spatial_key_kernel`): an int32 array whose first ``num_envs``
        entries are the env ids in that order (a view of the sort's buffer: the next call overwrites it)."""
        m = self.model
        n = m.num_envs
        if self._sort_keys is None:
            self._sort_keys = wp.empty(2 * n, dtype=wp.int32, device=m.device)
            self._sort_values = wp.empty(2 * n, dtype=wp.int32, device=m.device)
        wp.launch(K.spatial_key_kernel, n, inputs=[m.terrain.data, m.arrays, state.arrays, self._sort_keys, self._sort_values], device=m.device)
        wp.utils.radix_sort_pairs(self._sort_keys, self._sort_values, n, end_bit=K.SPATIAL_KEY_BITS)
        return self._sort_values[:n]

    def _step_shards(self, state_in: State, state_out: State, control: Control) -> list:
        """Launch arguments of the fused step per env shard (views of the arrays; built once per
        combination of states and control, which double buffering keeps to two)."""
        key = (id(state_in), id(state_out), id(control), self.cpu_threads, *(getattr(o, "_rebinds", 0) for o in (self.model, control, state_in, state_out)))
        hit = self._shards.get(key)
        if hit is not None and hit[0] is state_in and hit[1] is state_out and hit[2] is control:
            return hit[3]
        if len(self._shards) >= 8:
            self._shards.clear()
        shards = [
            (hi - lo, *(slice_struct(a, lo, hi) for a in (self.model.arrays, control.arrays, state_in.arrays, state_out.arrays)))
            for lo, hi in shard_ranges(self.model.num_envs, self.cpu_threads)
        ]
        self._shards[key] = (state_in, state_out, control, shards)
        return shards

    def _launch_shard(self, shard) -> None:
        n, model_arrays, control_arrays, arrays_in, arrays_out = shard
        m = self.model
        wp.launch(
            FUSED_KERNELS[(self.register_cap, self.ray_cast, self.chassis_groups)],
            n,
            inputs=[m.const, m.terrain.data, model_arrays, control_arrays, arrays_in, arrays_out],
            device=m.device,
        )

    def euler(self, state: State, out_rpy: wp.array | None = None, out_body_vel: wp.array | None = None):
        """Roll, pitch, yaw (rad) and body-frame velocity (m/s) of each env as Warp arrays (num_envs, vec3)."""
        m = self.model
        _check_batch(state, "the state", m)
        for name, a in (("out_rpy", out_rpy), ("out_body_vel", out_body_vel)):
            if a is not None and not _is_per_env(a, wp.vec3, m.num_envs, m.device):
                raise ValueError(f"{name} must be a Warp array of vec3 with one entry per env ({m.num_envs}) on {m.device}")
        rpy = out_rpy if out_rpy is not None else wp.zeros(m.num_envs, dtype=wp.vec3, device=m.device)
        bv = out_body_vel if out_body_vel is not None else wp.zeros(m.num_envs, dtype=wp.vec3, device=m.device)
        wp.launch(K.euler_kernel, m.num_envs, inputs=[state.arrays, rpy, bv], device=m.device)
        return rpy, bv

    def wheel_poses(self, state: State) -> np.ndarray:
        """World poses of the four wheels per env as a host array (num_envs, 4, 7): position (m) and quaternion xyzw.

        The wheel quaternion includes steering and spin (about the axle), for display.
        """
        s = state.numpy()
        p = self.model.params
        mounts = p.derived()["mounts"]
        out = np.zeros((self.model.num_envs, 4, 7))
        for e in range(self.model.num_envs):
            q = s["rot"][e]
            for i in range(4):
                local = mounts[i] + np.array([0.0, 0.0, s["susp"][e][i]])
                out[e, i, :3] = s["pos"][e] + quat_rotate(q, local)
                delta = ackermann(float(s["steer"][e]), i, p.wheelbase, p.track)
                qs = quat_axis_angle([0, 0, 1], delta)
                qspin = quat_axis_angle([0, 1, 0], float(s["spin_angle"][e]))
                out[e, i, 3:] = quat_mul(quat_mul(q, qs), qspin)
        return out
