"""The differentiable path: one substep from one state buffer into another, with its adjoint.

A module of its own, compiled only when a :class:`vwarp.vehicle.Simulator` with ``differentiable=True``
steps: the adjoint of the unrolled substep (4 wheels x 7 rim rays, 20 chassis rays) is a very large
function, and on a machine without Warp's kernel cache NVRTC took more than 6 minutes to build the CUDA
module that held it (GPU lease 2, an H200) — while the env's reset kernels, in the same module then,
waited for it. The forward-only kernels live in :mod:`vwarp.vehicle.kernels` and
:mod:`vwarp.vehicle.fused`.
"""

from __future__ import annotations

import warp as wp

from ..terrain.device import TerrainData
from .kernels import ControlArrays, ModelArrays, StateArrays, VehicleConst, load_vars, store_vars, substep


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
