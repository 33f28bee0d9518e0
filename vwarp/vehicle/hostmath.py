"""Host-side (numpy) helpers shared by the simulator, the Newton reference and the viewer.

Quaternions are ``(x, y, z, w)`` (Warp's order), rotating body -> world.
"""

from __future__ import annotations

import math

import numpy as np


def quat_axis_angle(axis, angle: float) -> np.ndarray:
    """Quaternion of a rotation by ``angle`` (rad) about the unit vector ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    s = math.sin(0.5 * angle)
    return np.array([a[0] * s, a[1] * s, a[2] * s, math.cos(0.5 * angle)])


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz]
    )


def quat_rotate(q, v) -> np.ndarray:
    """Vector ``v`` rotated by the unit quaternion ``q``."""
    x, y, z, w = q
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=np.float64)
    return 2.0 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2.0 * w * np.cross(u, v)


def ackermann(steer: float, wheel: int, wheelbase: float, track: float) -> float:
    """Road-wheel angle (rad) of ``wheel`` (0 FL, 1 FR, 2 RL, 3 RR) for a centre-wheel angle ``steer`` (rad).

    The host twin of :func:`vwarp.vehicle.kernels.ackermann_angle`: atan(L / (R -+ t/2)), rear wheels 0.
    """
    if wheel >= 2:
        return 0.0
    side = 1.0 if wheel == 0 else -1.0
    ts = math.tan(steer)
    return math.atan(wheelbase * ts / (wheelbase - side * 0.5 * track * ts))
