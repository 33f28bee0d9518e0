"""Warp kernels of the planners (one module, so that Warp compiles them once).

* :data:`footprint_kernel` -- terrain heights under a vehicle footprint at batched poses (WMVCT's model
  input and its training data);
* :data:`bicycle_rollout_kernel` -- WMVCT's constant-steering rollouts of a kinematic bicycle model,
  batched over envs x steering samples, with the footprint heights at every step;
* :data:`replicate_state_kernel` -- MPPI: copy each env's full vehicle state into its K rollout slots;
* :data:`mppi_cost_kernel` -- MPPI: per-step running cost of every rollout (goal distance, tilt, flip).

Units: metres, radians, seconds. Frames as :mod:`vwarp.terrain.elevation_map` (x forward, y left, z up).
"""

from __future__ import annotations

import warp as wp

from ..terrain.device import TerrainData, terrain_height
from ..vehicle import kernels as VK


@wp.func
def footprint_features(
    t: TerrainData, w: float, x: float, y: float, yaw: float, offsets: wp.array(dtype=wp.vec2), inv_scale: float,
    out: wp.array2d(dtype=wp.float32), row: int,
):
    """Heights at ``offsets`` (vehicle frame, m, relative to the CG) of a vehicle at ``(x, y, yaw)``,
    minus their mean, times ``inv_scale`` (1/m) -> ``out[row, :]``. Returns the mean height (m)."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    f = offsets.shape[0]
    acc = float(0.0)
    for k in range(f):
        o = offsets[k]
        h = terrain_height(t, w, x + c * o[0] - s * o[1], y + s * o[0] + c * o[1])
        out[row, k] = h
        acc += h
    mean = acc / float(f)
    for k in range(f):
        out[row, k] = (out[row, k] - mean) * inv_scale
    return mean


@wp.kernel(enable_backward=False)
def footprint_kernel(
    t: TerrainData,
    xs: wp.array(dtype=wp.float32),
    ys: wp.array(dtype=wp.float32),
    yaws: wp.array(dtype=wp.float32),
    ws: wp.array(dtype=wp.float32),
    offsets: wp.array(dtype=wp.vec2),
    inv_scale: float,
    feats: wp.array2d(dtype=wp.float32),
    z: wp.array(dtype=wp.float32),
):
    """One thread per query pose: footprint features ``feats[q, :]`` and mean footprint height ``z[q]`` (m)."""
    q = wp.tid()
    z[q] = footprint_features(t, ws[q], xs[q], ys[q], yaws[q], offsets, inv_scale, feats, q)


@wp.kernel(enable_backward=False)
def bicycle_rollout_kernel(
    t: TerrainData,
    xs: wp.array(dtype=wp.float32),
    ys: wp.array(dtype=wp.float32),
    yaws: wp.array(dtype=wp.float32),
    ws: wp.array(dtype=wp.float32),
    steer: wp.array(dtype=wp.float32),
    num_steps: int,
    step_length: float,
    wheelbase: float,
    rear_to_cg: float,
    offsets: wp.array(dtype=wp.vec2),
    inv_scale: float,
    feats: wp.array2d(dtype=wp.float32),
    poses: wp.array(dtype=wp.vec3),
    z: wp.array(dtype=wp.float32),
):
    """Thread ``(e, s)``: env ``e`` drives ``num_steps`` steps of ``step_length`` m with the constant steering
    angle ``steer[s]`` (rad) under a kinematic bicycle model referenced at the CG (slip angle
    ``beta = atan(rear_to_cg * tan(steer) / wheelbase)``). Row ``(e * S + s) * num_steps + k`` of ``feats``,
    ``poses`` (x, y, yaw) and ``z`` (terrain height under the footprint, m) describes step ``k + 1``."""
    e, s = wp.tid()
    S = steer.shape[0]
    d = steer[s]
    tan_d = wp.tan(d)
    beta = wp.atan(rear_to_cg * tan_d / wheelbase)
    dyaw = step_length * wp.cos(beta) * tan_d / wheelbase
    x = xs[e]
    y = ys[e]
    yaw = yaws[e]
    w = ws[e]
    for k in range(num_steps):
        mid = yaw + 0.5 * dyaw + beta
        x = x + step_length * wp.cos(mid)
        y = y + step_length * wp.sin(mid)
        yaw = yaw + dyaw
        row = (e * S + s) * num_steps + k
        poses[row] = wp.vec3(x, y, yaw)
        z[row] = footprint_features(t, w, x, y, yaw, offsets, inv_scale, feats, row)


@wp.kernel(enable_backward=False)
def replicate_state_kernel(src: VK.StateArrays, samples: int, dst: VK.StateArrays):
    """Thread ``j`` of ``N * samples``: ``dst[j] = src[j // samples]`` (every field of the vehicle state)."""
    j = wp.tid()
    VK.store_vars(dst, j, VK.load_vars(src, j // samples))


@wp.struct
class MPPICost:
    """Constants of :data:`mppi_cost_kernel` (see :class:`vwarp.planners.mppi.MPPIPlanner` for their meaning)."""

    samples: int
    horizon: int
    inv_dist: float  # 1 / horizon travel distance, 1/m
    success_radius: float
    half_x: float
    half_y: float
    w_goal: float
    w_run: float
    w_tilt: float
    w_angle: float
    tilt_threshold: float
    w_flip: float
    flip_cos: float


@wp.kernel(enable_backward=False)
def mppi_cost_kernel(
    c: MPPICost,
    pos: wp.array(dtype=wp.vec3),
    rot: wp.array(dtype=wp.quat),
    goals: wp.array(dtype=wp.vec2),
    d0: wp.array(dtype=wp.float32),
    step: int,
    cost: wp.array(dtype=wp.float32),
    status: wp.array(dtype=wp.int32),
):
    """Thread ``j`` (rollout ``j % samples`` of env ``j // samples``) after rollout step ``step`` (0-based).

    ``status``: 0 running, 1 reached the goal, 2 flipped or left the map (both latch: a finished rollout
    accrues nothing more). Running cost per step, divided by the horizon:
    ``w_run * (d_t - d_0) / D + w_tilt * sum max(0, |angle| - threshold)^2 + w_angle * (roll^2 + pitch^2)``;
    on the last step (or when the rollout finishes) ``w_goal * (d_t - d_0) / D``; ``w_flip`` once on a flip.
    """
    j = wp.tid()
    if status[j] != 0:
        return
    e = j // c.samples
    p = pos[j]
    q = rot[j]
    g = goals[e]
    dx = g[0] - p[0]
    dy = g[1] - p[1]
    dist = wp.sqrt(dx * dx + dy * dy)
    rel = (dist - d0[e]) * c.inv_dist
    x = q[0]
    y = q[1]
    zq = q[2]
    ww = q[3]
    roll = wp.atan2(2.0 * (ww * x + y * zq), 1.0 - 2.0 * (x * x + y * y))
    pitch = wp.asin(wp.clamp(2.0 * (ww * y - zq * x), -1.0, 1.0))
    er = wp.max(wp.abs(roll) - c.tilt_threshold, 0.0)
    ep = wp.max(wp.abs(pitch) - c.tilt_threshold, 0.0)
    inv_h = 1.0 / float(c.horizon)
    acc = inv_h * (c.w_run * rel + c.w_tilt * (er * er + ep * ep) + c.w_angle * (roll * roll + pitch * pitch))
    up_z = wp.quat_rotate(q, wp.vec3(0.0, 0.0, 1.0))[2]
    st = int(0)
    if dist <= c.success_radius:
        st = 1
        # the remaining steps count as spent at the goal
        acc = acc + inv_h * c.w_run * rel * float(c.horizon - step - 1)
    if up_z < c.flip_cos or wp.abs(p[0]) > c.half_x or wp.abs(p[1]) > c.half_y:
        st = 2
        acc = acc + c.w_flip
    if st != 0 or step == c.horizon - 1:
        acc = acc + c.w_goal * rel
    cost[j] = cost[j] + acc
    status[j] = st
