"""The differentiable path: one substep from one state buffer into another, with its adjoint.

A module of its own, compiled only when a :class:`vwarp.vehicle.Simulator` with ``differentiable=True``
steps: the adjoint of the unrolled substep (4 wheels x (7 rim + 2 sidewall rays), 33 chassis rays) is a very large
function, and on a machine without Warp's kernel cache NVRTC took more than 6 minutes to build the CUDA
module that held it (GPU lease 2, an H200) — while the env's reset kernels, in the same module then,
waited for it. The forward-only kernels live in :mod:`vwarp.vehicle.kernels` and
:mod:`vwarp.vehicle.fused`.

The resets here have adjoints too: the pose a car starts in depends on its mass scale (the static sag) and on
the terrain under it (height, tilt), and a rollout that starts with a reset on the tape differentiates
through that.
"""

from __future__ import annotations

import warp as wp

from ..terrain.device import TerrainData
from .kernels import ControlArrays, ModelArrays, StateArrays, VehicleConst, load_vars, place_vehicle, store_vars, substep


@wp.kernel
def substep_kernel(
    vc: VehicleConst, t: TerrainData, model: ModelArrays, control: ControlArrays, state_in: StateArrays, state_out: StateArrays
):
    """One substep from ``state_in`` into ``state_out`` (differentiable)."""
    e = wp.tid()
    v = load_vars(state_in, e)
    v = substep(
        vc, t, model.level_weight[e], model.mass_scale[e], model.friction_scale[e], model.motor_scale[e], v, control.speed[e], control.steer[e]
    )
    store_vars(state_out, e, v)


@wp.kernel
def place_kernel(
    vc: VehicleConst, t: TerrainData, model: ModelArrays, env_ids: wp.array(dtype=int), poses: wp.array(dtype=wp.vec3), drop: float, state: StateArrays
):
    """Place env ``env_ids[k]`` at ``poses[k] = (x, y, yaw)`` at rest (differentiable :data:`~vwarp.vehicle.kernels.reset_kernel`)."""
    k = wp.tid()
    e = env_ids[k]
    store_vars(state, e, place_vehicle(vc, t, model.level_weight[e], model.mass_scale[e], poses[k], drop))


@wp.kernel
def place_masked_kernel(
    vc: VehicleConst, t: TerrainData, model: ModelArrays, mask: wp.array(dtype=wp.bool), poses: wp.array(dtype=wp.vec3), drop: float, state: StateArrays
):
    """Place every env ``e`` with ``mask[e]`` at ``poses[e]`` at rest (differentiable :data:`~vwarp.vehicle.kernels.reset_masked_kernel`)."""
    e = wp.tid()
    if mask[e]:
        store_vars(state, e, place_vehicle(vc, t, model.level_weight[e], model.mass_scale[e], poses[e], drop))
