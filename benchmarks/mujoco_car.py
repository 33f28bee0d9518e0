"""A native-MuJoCo car comparable to a vwarp preset, on the same elevation map as an hfield.

Used by ``benchmarks/sim_throughput.py`` for the per-core comparison with MuJoCo; it is a reference
model for timing, not a second implementation of the vwarp vehicle.

The car: one free body (the chassis, a box of the preset's ``body_length x body_width x body_height``)
carrying the sprung mass and the inertia of :meth:`VehicleParams.derived` less the unsprung masses;
per corner a wheel body on a *slide* joint along the chassis' z axis (suspension spring, preload,
damper and travel limits from the preset) and a *hinge* joint about its axle (a cylinder of the preset's
``wheel_radius`` and ``wheel_width``, a velocity actuator limited to a quarter of the motor torque, the
drivetrain inertia as armature). No steering: the timing drives it straight. Friction 0.9
(the terrain material of the paper), time step ``params.substep``, ``implicitfast`` integrator.

Heightfield convention: a vwarp :class:`~vwarp.terrain.ElevationMap` stores ``heights[i, j]`` with axis 0
along +x and axis 1 along +y, vertices spanning ``[-size/2, size/2]``. A MuJoCo hfield stores
``nrow x ncol`` values with *rows along y* and columns along x (row 0 at -y, column 0 at -x, when the data
are given directly rather than read from an image), normalised to [0, 1] and scaled by ``size[2]``
above the geom's origin. So ``hfield_data = ((heights - h_min) / (h_max - h_min)).T`` and the geom sits at
``z = h_min``. :func:`check_hfield` verifies this with ``mj_ray`` at the grid vertices.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from vwarp.terrain import ElevationMap
from vwarp.vehicle import GRAVITY, VehicleParams
from vwarp.vehicle.params import point_inertia

FRICTION = 0.9


def _f(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(v))


def car_mjcf(p: VehicleParams, hmap: ElevationMap, base_depth: float | None = None) -> str:
    """MJCF text of the car ``p`` on the hfield ``hmap`` (see the module docstring).

    ``hmap`` must not be perfectly flat (MuJoCo needs a positive elevation range).
    """
    d = p.derived()
    h = np.asarray(hmap.heights, dtype=np.float64)
    h_min, h_max = float(h.min()), float(h.max())
    if not h_max > h_min:
        raise ValueError("the hfield needs a positive elevation range")
    nx, ny = h.shape
    base = base_depth if base_depth is not None else max(0.1 * (h_max - h_min), 2.0 * p.wheel_radius)

    mu = p.unsprung_mass
    m_chassis = p.mass - 4.0 * mu
    mounts = d["mounts"]
    z_rest = d["z_wheel_rest"]
    # chassis inertia about the CG: the total less the unsprung masses as point masses at rest
    inertia = np.array(d["inertia"], dtype=np.float64)
    for x, y, _ in mounts:
        inertia -= point_inertia(mu, [x, y, z_rest])
    if np.linalg.eigvalsh(inertia).min() <= 0:
        raise ValueError(f"chassis inertia not positive definite after removing the unsprung masses: {inertia}")
    full_inertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    r, w = p.wheel_radius, p.wheel_width
    i_axle = 0.5 * mu * r * r
    i_other = mu * (3.0 * r * r + w * w) / 12.0
    armature = max(p.drive_inertia / 4.0 - i_axle, 0.0)
    omega_max = p.free_speed_factor * p.max_speed / r
    torque_max = p.motor_torque / 4.0
    kv = torque_max / (0.2 * p.max_speed / r)  # full torque at 20 % speed error
    box_z = p.ground_clearance + 0.5 * p.body_height - p.cg_height

    wheels, acts = [], []
    for i, (x, y, z) in enumerate(mounts):
        k, c, pre = d["susp_k"][i], d["susp_c"][i], d["susp_preload"][i]
        wheels.append(
            f"""
      <body name="wheel{i}" pos="{_f([x, y, z])}">
        <inertial pos="0 0 0" mass="{mu:.6g}" diaginertia="{i_other:.6g} {i_axle:.6g} {i_other:.6g}"/>
        <joint name="susp{i}" type="slide" axis="0 0 1" range="0 {p.susp_travel:.6g}" limited="true"
               stiffness="{k:.6g}" springref="{-pre:.6g}" damping="{c:.6g}"/>
        <joint name="spin{i}" type="hinge" axis="0 1 0" armature="{armature:.6g}" damping="{p.drive_damping / 4.0:.6g}"/>
        <geom name="tyre{i}" type="cylinder" size="{r:.6g} {0.5 * w:.6g}" zaxis="0 1 0" contype="1" conaffinity="2"
              friction="{FRICTION} 0.005 0.0001"/>
      </body>"""
        )
        acts.append(
            f'<velocity name="drive{i}" joint="spin{i}" kv="{kv:.6g}" ctrlrange="{-omega_max:.6g} {omega_max:.6g}" '
            f'forcerange="{-torque_max:.6g} {torque_max:.6g}" forcelimited="true"/>'
        )
    # vwarp heights[i, j]: i along +x, j along +y; MuJoCo hfield rows along y, columns along x
    data = ((h - h_min) / (h_max - h_min)).T
    # the MJCF ``elevation`` attribute is read like an image, top row (+y) first: flip so that the
    # compiled ``hfield_data`` has row 0 at -y
    data = data[::-1]
    elevation = " ".join(f"{v:.6g}" for v in data.ravel())
    return f"""<mujoco model="vwarp_{p.name}_car">
  <option timestep="{p.substep:.9g}" integrator="implicitfast" gravity="0 0 {-GRAVITY}"/>
  <size memory="16M"/>
  <asset>
    <hfield name="terrain" nrow="{ny}" ncol="{nx}" size="{0.5 * hmap.size_x:.9g} {0.5 * hmap.size_y:.9g} {h_max - h_min:.9g} {base:.9g}"
            elevation="{elevation}"/>
  </asset>
  <worldbody>
    <geom name="terrain" type="hfield" hfield="terrain" pos="0 0 {h_min:.9g}" contype="2" conaffinity="1"
          friction="{FRICTION} 0.005 0.0001"/>
    <body name="chassis" pos="0 0 {p.cg_height + h_max:.6g}">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="{m_chassis:.6g}" fullinertia="{_f(full_inertia)}"/>
      <geom name="body" type="box" pos="0 0 {box_z:.6g}" size="{_f([0.5 * p.body_length, 0.5 * p.body_width, 0.5 * p.body_height])}"
            contype="1" conaffinity="2" friction="{FRICTION} 0.005 0.0001"/>{''.join(wheels)}
    </body>
  </worldbody>
  <actuator>
    {chr(10).join('    ' + a for a in acts)}
  </actuator>
</mujoco>
"""


class MujocoCar:
    """A compiled car model and its data, with helpers to place and drive it."""

    def __init__(self, p: VehicleParams, hmap: ElevationMap):
        self.params = p
        self.hmap = hmap
        self.model = mujoco.MjModel.from_xml_string(car_mjcf(p, hmap))
        self.data = mujoco.MjData(self.model)
        self._drive = [self.model.actuator(f"drive{i}").id for i in range(4)]
        self._mounts = p.derived()["mounts"]

    def ground_height(self, x: float, y: float) -> float:
        """Bilinear height of the vwarp map at (x, y), clamped to its extent (m)."""
        m = self.hmap
        fi, fj = m.world_to_index(x, y)
        nx, ny = m.shape
        i, j = min(int(fi), nx - 2), min(int(fj), ny - 2)
        a, b = fi - i, fj - j
        h = m.heights
        return float((1 - a) * (1 - b) * h[i, j] + a * (1 - b) * h[i + 1, j] + (1 - a) * b * h[i, j + 1] + a * b * h[i + 1, j + 1])

    def place(self, x: float, y: float, yaw: float) -> None:
        """Reset to rest at (x, y) with heading ``yaw``, level, the lowest wheel just touching the highest ground under the car."""
        p = self.params
        mujoco.mj_resetData(self.model, self.data)
        c, s = math.cos(yaw), math.sin(yaw)
        top = -np.inf
        for fx in np.linspace(-0.5, 0.5, 5):
            for fy in np.linspace(-0.5, 0.5, 3):
                lx, ly = fx * p.body_length, fy * max(p.body_width, p.track + p.wheel_width)
                top = max(top, self.ground_height(x + c * lx - s * ly, y + s * lx + c * ly))
        z_bottom = self._mounts[0][2] - p.wheel_radius  # wheel bottom at full droop, relative to the CG
        q = self.data.qpos
        q[0:3] = [x, y, top - z_bottom + 0.005]
        q[3:7] = [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]
        mujoco.mj_forward(self.model, self.data)

    def command(self, speed: float) -> None:
        """Wheel speed target of all four wheels for a forward speed ``speed`` (m/s)."""
        w = float(np.clip(speed, -self.params.max_speed, self.params.max_speed)) / self.params.wheel_radius
        for a in self._drive:
            self.data.ctrl[a] = w

    def chassis_pose(self) -> np.ndarray:
        """(x, y, z, qw, qx, qy, qz) of the chassis."""
        return self.data.qpos[:7].copy()


def check_hfield(car: MujocoCar, samples: int = 200, seed: int = 0) -> float:
    """Largest |MuJoCo hfield height - vwarp map height| (m) at random grid vertices, by vertical ``mj_ray``."""
    m, d = car.model, car.data
    h = car.hmap.heights
    nx, ny = h.shape
    xs, ys = car.hmap.grid()
    rng = np.random.default_rng(seed)
    gid = m.geom("terrain").id
    top = float(h.max()) + 1.0
    geomid = np.zeros(1, dtype=np.int32)
    worst = 0.0
    for _ in range(samples):
        i, j = int(rng.integers(1, nx - 1)), int(rng.integers(1, ny - 1))
        dist = mujoco.mj_ray(m, d, np.array([xs[i], ys[j], top]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        if geomid[0] != gid:
            continue  # hit the car (it is parked somewhere on the map)
        worst = max(worst, abs((top - dist) - float(h[i, j])))
    return worst
