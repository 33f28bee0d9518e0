"""The vwarp vehicle as a Newton articulation on a heightfield, stepped by a Newton solver.

See :mod:`vwarp.newton_ref` for the model, the solvers tried and the problems found.

Frames and conventions follow :mod:`vwarp.vehicle.params`: chassis origin at the CG, x forward, y left,
z up; wheel order 0 front-left, 1 front-right, 2 rear-left, 3 rear-right. Quaternions are xyzw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..vehicle.hostmath import quat_axis_angle, quat_mul, quat_rotate
from ..vehicle.kernels import ackermann_angle
from ..terrain import reference as terrain_ref
from ..terrain.elevation_map import ElevationMap
from ..terrain.terrain_set import TerrainSet
from ..vehicle.params import GRAVITY, VehicleParams, point_inertia, vehicle_preset

FRICTION = 0.9
# Contact detection gap [m]. Newton's default (builder.rigid_gap = 0.1 m) becomes the MuJoCo geoms' gap:
# mujoco-warp then tests every heightfield prism within 0.1 m of a geom (GJK/EPA each) and counts those
# as contact candidates, which overflows its 50 per pair on a fine terrain grid and is ~4x slower.
CONTACT_GAP = 0.0
SOLVERS = ("mujoco", "mujoco_cpu", "xpbd", "featherstone", "semi_implicit")


def _newton():
    try:
        import newton  # noqa: PLC0415
    except ImportError as e:  # pragma: no cover - exercised only without the optional dependency
        raise ImportError("vwarp.newton_ref needs the optional dependency newton (pip install 'vwarp[newton]' mujoco-warp)") from e
    return newton


# ----------------------------------------------------------------------------------------- terrain
def heightfield_from_map(m: ElevationMap):
    """A :class:`newton.Heightfield` with the same surface (at the vertices) as the vwarp map ``m``.

    vwarp stores ``heights[i, j]`` with axis 0 along +x and axis 1 along +y; Newton (and MuJoCo) store
    ``data[row, col]`` with columns along +x and rows along +y, both spanning ``[-hx, hx] x [-hy, hy]``
    with vertices on the border. So ``data = heights.T``, ``ncol = nx``, ``nrow = ny``, ``hx = size_x / 2``,
    ``hy = size_y / 2``. Between vertices Newton/MuJoCo use two triangles per cell, vwarp a bilinear patch.
    A constant map is given a 1 mm height range so that the surface sits at its value (Newton puts
    uniform data at ``min_z``).
    """
    newton = _newton()
    h = np.asarray(m.heights, dtype=np.float32)
    lo, hi = float(h.min()), float(h.max())
    if hi - lo < 1e-6:
        hi = lo + 1e-3
    data = np.ascontiguousarray(h.T)
    return newton.Heightfield(data=data, nrow=h.shape[1], ncol=h.shape[0], hx=0.5 * m.size_x, hy=0.5 * m.size_y, min_z=lo, max_z=hi)


def resample_map(m: ElevationMap, max_cell: float) -> ElevationMap:
    """``m`` on the coarsest regular grid over the same extent whose cells are at most ``max_cell`` metres.

    Vertices are sampled from vwarp's bilinear surface (so a grid of the same shape returns ``m`` itself).
    """
    nx = max(2, int(math.ceil(m.size_x / max_cell - 1e-9)) + 1)
    ny = max(2, int(math.ceil(m.size_y / max_cell - 1e-9)) + 1)
    if nx >= m.shape[0] and ny >= m.shape[1]:
        return m
    nx, ny = min(nx, m.shape[0]), min(ny, m.shape[1])
    xs = np.linspace(-m.size_x / 2, m.size_x / 2, nx)
    ys = np.linspace(-m.size_y / 2, m.size_y / 2, ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return ElevationMap(terrain_ref.height(m, m, 0.0, gx, gy).astype(np.float32), m.size_x, m.size_y)


def _ground_height(m: ElevationMap, x, y):
    return terrain_ref.height(m, m, 0.0, x, y)


# ----------------------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class NewtonVehicleGeometry:
    """Quantities of the Newton articulation derived from :class:`VehicleParams` (SI units).

    Attributes:
        wheel_radius: collision radius of the (rigid) wheel cylinders, ``wheel_radius - tyre_deflection``:
            vwarp's compliant tyre sits that much lower at rest, so ride height and rolling radius agree.
        chassis_mass, chassis_com, chassis_inertia: the chassis link: total mass less four unsprung
            masses; its centre of mass placed so that the articulation's CG is the chassis origin; vwarp's
            inertia tensor (3, 3) about the CG less the unsprung masses (and the chassis' offset) as points.
        susp_preload: (4,) spring compression at full droop, m: vwarp's less the unsprung weight / k
            (vwarp's springs carry the whole weight, here the unsprung masses weigh on the ground).
        upright_mass: per corner, the part of the unsprung mass that is not the wheel (split between the
            suspension and steering links at the front).
        wheel_inertia: (3,) principal inertia of one wheel (cylinder; spin axis y).
        wheel_armature: added spin inertia per wheel so that four wheels make ``drive_inertia``.
        steer_kp, steer_kd, steer_armature: steering position servo of each front wheel.
        wheel_kd: velocity gain of each wheel's drive (N m s/rad), torque limited to ``motor_torque / 4``.
    """

    wheel_radius: float
    chassis_mass: float
    chassis_inertia: np.ndarray
    upright_mass: float
    wheel_inertia: np.ndarray
    wheel_armature: float
    steer_kp: float
    steer_kd: float
    steer_armature: float
    wheel_kd: float
    mounts: np.ndarray
    body_offset_z: float
    chassis_com: np.ndarray
    susp_preload: np.ndarray


#: radius of the (spherical) upright and steering links, as a fraction of the wheel radius
UPRIGHT_RADIUS_FACTOR = 0.3


def vehicle_geometry(p: VehicleParams, friction: float = FRICTION) -> NewtonVehicleGeometry:
    """Derive the Newton articulation's masses, inertias and gains from ``p`` (``friction``: the ground's Coulomb
    coefficient, which sizes the steering servo)."""
    d = p.derived()
    r = p.wheel_radius - p.tyre_deflection
    mu = p.unsprung_mass
    m_c = p.mass - 4.0 * mu
    if m_c <= 0:
        raise ValueError("unsprung masses exceed the total mass")
    # The unsprung masses sit at the wheel centres (at rest); put the chassis' own centre of mass where
    # the whole articulation's CG comes out at the chassis frame origin (vwarp's CG), and take their
    # point inertias (and the chassis' offset) off vwarp's total inertia about the CG.
    z = d["z_wheel_rest"]
    rest = np.array([[x, y, z] for x, y, _ in d["mounts"]])
    com = -mu * rest.sum(axis=0) / m_c

    mw = p.wheel_mass
    w = p.wheel_width
    i_roll = mw * (3 * r * r + w * w) / 12.0
    wheel_inertia = np.array([i_roll, 0.5 * mw * r * r, i_roll])
    upright_mass = max(mu - mw, 1e-3 * mu)
    # and the unsprung bodies' own inertias (each wheel's about its centre, the upright links' as spheres of
    # UPRIGHT_RADIUS_FACTOR * r, see build_vehicle), so that the whole articulation has vwarp's tensor
    own = 4.0 * (np.diag(wheel_inertia) + 0.4 * upright_mass * (UPRIGHT_RADIUS_FACTOR * r) ** 2 * np.eye(3))
    inertia = np.array(d["inertia"], dtype=np.float64) - sum(point_inertia(mu, r) for r in rest) - point_inertia(m_c, com) - own
    if np.linalg.eigvalsh(inertia).min() <= 0:
        raise ValueError(f"chassis inertia not positive definite after removing the unsprung masses: {inertia}")
    # vwarp's springs carry the whole weight (its unsprung masses are weightless): here they carry the
    # sprung weight, so the preload drops by the unsprung weight to keep the static sag.
    sag = p.susp_sag_fraction * p.susp_travel
    preload = (d["wheel_loads"] - mu * GRAVITY) / d["susp_k"] - sag
    if np.any(preload < 0):
        raise ValueError("unsprung weight exceeds the spring preload; lower unsprung_mass")
    armature = max(p.drive_inertia / 4.0 - wheel_inertia[1], 0.0)
    # Steering: stiff enough that a torque of mu * N * r (the whole friction force at the rim) turns
    # the wheel by only 0.01 rad; natural frequency 10 Hz (well above the servo's 1 / time constant).
    n_front = float(d["wheel_loads"][0])
    steer_kp = friction * n_front * r / 0.01
    omega = 2.0 * math.pi * 10.0
    i_steer = steer_kp / omega**2
    steer_arm = max(i_steer - i_roll, 0.0)
    steer_kd = 2.0 * i_steer * omega
    # Drive: the full per-wheel torque at 5 % of top wheel speed (a stiff, locked drivetrain).
    wheel_kd = (p.motor_torque / 4.0) / (0.05 * p.max_speed / r)
    z_body = p.ground_clearance + 0.5 * p.body_height - p.cg_height
    return NewtonVehicleGeometry(
        wheel_radius=r,
        chassis_mass=m_c,
        chassis_inertia=inertia,
        upright_mass=upright_mass,
        wheel_inertia=wheel_inertia,
        wheel_armature=armature,
        steer_kp=steer_kp,
        steer_kd=steer_kd,
        steer_armature=steer_arm,
        wheel_kd=wheel_kd,
        mounts=np.array(d["mounts"]),
        body_offset_z=z_body,
        chassis_com=com,
        susp_preload=preload,
    )


def _sphere_inertia(m, rad):
    i = 0.4 * m * rad * rad
    return wp.mat33(i, 0.0, 0.0, 0.0, i, 0.0, 0.0, 0.0, i)


def penalty_contact(p: VehicleParams, dt: float) -> dict:
    """Contact gains (ke N/m, kd N s/m, kf N s/m) of tyres and body for Newton's penalty-contact solvers.

    SolverSemiImplicit and SolverFeatherstone integrate contact forces explicitly: Newton's defaults
    (ke 2.5e3, kd 100, kf 1e3) on a 0.12 kg wheel at dt = 2 ms give kd dt / m = 1.7 and kf dt / m = 17
    (explicit stability needs < 2), hence their NaNs. Here: vwarp's tyre and body contact springs,
    critically damped, and a friction slope kf = 0.5 m / dt.
    """
    d = p.derived()
    mu = p.unsprung_mass
    tyre = dict(ke=float(d["contact_k"]), kd=float(d["contact_c"]), kf=0.5 * p.wheel_mass / dt)
    body = dict(ke=float(d["body_k"]), kd=float(d["body_c"]), kf=0.5 * mu / dt)
    return dict(tyre=tyre, body=body)


def build_vehicle(
    builder,
    p: VehicleParams,
    geom: NewtonVehicleGeometry | None = None,
    friction: float = FRICTION,
    force_drive: bool = False,
    contact: dict | None = None,
    wheel_shape: str = "ellipsoid",
):
    """Add one vehicle (an articulation rooted in a free joint) to a :class:`newton.ModelBuilder`.

    Returns a dict of the vehicle's local body/joint indices: ``chassis`` (body), ``free``, ``susp`` (4),
    ``steer`` (2, front wheels), ``wheel`` (4) joints, and ``shapes``.

    ``force_drive``: drive the wheels and the steering with forces computed by vwarp's control kernel
    (``joint_f``) instead of joint targets, for solvers without implicit joint drives.
    ``contact``: penalty gains from :func:`penalty_contact` (``None``: Newton's defaults; SolverMuJoCo
    ignores them and uses MuJoCo's default soft contact, solref (0.02, 1)).
    """
    newton = _newton()
    g = geom if geom is not None else vehicle_geometry(p, friction)
    d = p.derived()
    cfg = newton.ModelBuilder.ShapeConfig(density=0.0, mu=friction, mu_torsional=0.0, mu_rolling=0.0, restitution=0.0, gap=CONTACT_GAP)
    body_cfg = cfg.copy() if hasattr(cfg, "copy") else newton.ModelBuilder.ShapeConfig(**vars(cfg))
    if contact is not None:
        for c_, k in ((cfg, "tyre"), (body_cfg, "body")):
            c_.ke, c_.kd, c_.kf = contact[k]["ke"], contact[k]["kd"], contact[k]["kf"]
    ci = g.chassis_inertia
    chassis = builder.add_link(
        xform=wp.transform(wp.vec3(0.0, 0.0, p.cg_height), wp.quat_identity()),
        mass=g.chassis_mass,
        com=wp.vec3(*g.chassis_com),
        inertia=wp.mat33(*ci.ravel()),
        label="chassis",
        lock_inertia=True,
    )
    shapes = [
        builder.add_shape_box(
            chassis,
            xform=wp.transform(wp.vec3(0.0, 0.0, g.body_offset_z), wp.quat_identity()),
            hx=0.5 * p.body_length,
            hy=0.5 * p.body_width,
            hz=0.5 * p.body_height,
            cfg=body_cfg,
            label="body",
        )
    ]
    free = builder.add_joint_free(chassis, label="chassis_free")
    joints = [free]
    q_cyl = wp.quat_from_axis_angle(wp.vec3(1.0, 0.0, 0.0), -0.5 * math.pi)  # cylinder axis z -> y
    wi = g.wheel_inertia
    susp, steer, wheel = [], [], []
    none_mode = newton.JointTargetMode.EFFORT if force_drive else None
    for i in range(4):
        front = i < 2
        m_up = g.upright_mass * (0.5 if front else 1.0)
        rad = UPRIGHT_RADIUS_FACTOR * g.wheel_radius
        s_link = builder.add_link(mass=m_up, inertia=_sphere_inertia(m_up, rad), label=f"upright_{i}", lock_inertia=True)
        # suspension: q = compression (0 at full droop, susp_travel at the bump stop), wheel centre at mount + q z;
        # spring, damper and anti-roll bar act through joint_f (vwarp's control kernel), as in vwarp
        j = builder.add_joint_prismatic(
            chassis,
            s_link,
            parent_xform=wp.transform(wp.vec3(*g.mounts[i]), wp.quat_identity()),
            child_xform=wp.transform(),
            axis=newton.Axis.Z,
            limit_lower=0.0,
            limit_upper=p.susp_travel,
            limit_ke=float(d["stop_k"]),
            limit_kd=float(d["stop_c"]),
            actuator_mode=newton.JointTargetMode.EFFORT,
            label=f"susp_{i}",
        )
        joints.append(j)
        susp.append(j)
        parent = s_link
        if front:
            st_link = builder.add_link(mass=m_up, inertia=_sphere_inertia(m_up, rad), label=f"steer_link_{i}", lock_inertia=True)
            lim = 1.5 * p.max_steer
            j = builder.add_joint_revolute(
                s_link,
                st_link,
                axis=newton.Axis.Z,
                target_q=0.0,
                target_ke=0.0 if force_drive else g.steer_kp,
                target_kd=0.0 if force_drive else g.steer_kd,
                armature=g.steer_armature,
                limit_lower=-lim,
                limit_upper=lim,
                actuator_mode=none_mode if force_drive else newton.JointTargetMode.POSITION,
                label=f"steer_{i}",
            )
            joints.append(j)
            steer.append(j)
            parent = st_link
        w_link = builder.add_link(
            mass=p.wheel_mass, inertia=wp.mat33(wi[0], 0.0, 0.0, 0.0, wi[1], 0.0, 0.0, 0.0, wi[2]), label=f"wheel_{i}", lock_inertia=True
        )
        if wheel_shape == "cylinder":
            tyre = builder.add_shape_cylinder(
                w_link, xform=wp.transform(wp.vec3(), q_cyl), radius=g.wheel_radius, half_height=0.5 * p.wheel_width, cfg=cfg, label=f"tyre_{i}"
            )
        elif wheel_shape == "ellipsoid":
            tyre = builder.add_shape_ellipsoid(w_link, rx=g.wheel_radius, ry=0.5 * p.wheel_width, rz=g.wheel_radius, cfg=cfg, label=f"tyre_{i}")
        elif wheel_shape == "sphere":
            tyre = builder.add_shape_sphere(w_link, radius=g.wheel_radius, cfg=cfg, label=f"tyre_{i}")
        else:
            raise ValueError(f"unknown wheel_shape {wheel_shape!r}; choose cylinder, ellipsoid or sphere")
        shapes.append(tyre)
        j = builder.add_joint_revolute(
            parent,
            w_link,
            axis=newton.Axis.Y,
            target_qd=0.0,
            target_kd=0.0 if force_drive else g.wheel_kd,
            armature=g.wheel_armature,
            effort_limit=p.motor_torque / 4.0,
            actuator_mode=none_mode if force_drive else newton.JointTargetMode.VELOCITY,
            label=f"wheel_{i}",
        )
        joints.append(j)
        wheel.append(j)
    builder.add_articulation(joints, label="vehicle")
    # the body box encloses the wheels (a crawler's shell): no contacts inside one vehicle
    for a in range(len(shapes)):
        for b in range(a + 1, len(shapes)):
            builder.add_shape_collision_filter_pair(shapes[a], shapes[b])
    return dict(chassis=chassis, free=free, susp=susp, steer=steer, wheel=wheel, shapes=shapes)


# ----------------------------------------------------------------------------------------- control kernel
@wp.struct
class ControlConst:
    dt: float
    max_speed: float
    max_steer: float
    steer_rate: float
    steer_tau: float
    wheelbase: float
    track: float
    wheel_radius: float
    speed_kp: float
    speed_ki: float
    integ_limit: float
    stop_speed: float
    susp_k: wp.vec4
    susp_c: wp.vec4
    susp_preload: wp.vec4
    antiroll_k: wp.vec4
    chassis_com: wp.vec3
    force_drive: int
    wheel_kd: float
    wheel_torque: float
    steer_kp: float
    steer_kd: float


@wp.kernel(enable_backward=False)
def _control_kernel(
    c: ControlConst,
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    chassis: wp.array(dtype=int),
    susp_q: wp.array2d(dtype=int),
    susp_dof: wp.array2d(dtype=int),
    steer_q: wp.array2d(dtype=int),
    steer_dof: wp.array2d(dtype=int),
    wheel_dof: wp.array2d(dtype=int),
    cmd_speed: wp.array(dtype=float),
    cmd_steer: wp.array(dtype=float),
    ctl_steer: wp.array(dtype=float),
    ctl_integ: wp.array(dtype=float),
    target_q: wp.array(dtype=float),
    target_qd: wp.array(dtype=float),
    joint_f: wp.array(dtype=float),
):
    e = wp.tid()
    dt = c.dt
    # steering servo (first order, rate limited) on the virtual centre wheel, as vwarp
    st = ctl_steer[e]
    st_target = wp.clamp(cmd_steer[e], -c.max_steer, c.max_steer)
    st = st + dt * wp.clamp((st_target - st) / c.steer_tau, -c.steer_rate, c.steer_rate)
    ctl_steer[e] = st
    for k in range(2):
        delta = ackermann_angle(st, k, c.wheelbase, c.track)
        if c.force_drive == 0:
            target_q[steer_q[e, k]] = delta
        else:
            qi = steer_q[e, k]
            di = steer_dof[e, k]
            joint_f[di] = c.steer_kp * (delta - joint_q[qi]) - c.steer_kd * joint_qd[di]
    # speed: wheel-speed target v / r plus a PI correction on the chassis' forward speed (slip)
    tf = body_q[chassis[e]]
    rot = wp.transform_get_rotation(tf)
    qd_c = body_qd[chassis[e]]
    v = wp.spatial_top(qd_c) - wp.cross(wp.spatial_bottom(qd_c), wp.quat_rotate(rot, c.chassis_com))
    v_fwd = wp.dot(v, wp.quat_rotate(rot, wp.vec3(1.0, 0.0, 0.0)))
    v_t = wp.clamp(cmd_speed[e], -c.max_speed, c.max_speed)
    integ = ctl_integ[e]
    omega_t = float(0.0)
    if wp.abs(v_t) < c.stop_speed:
        integ = 0.0  # parked: the drives hold the wheels
    else:
        err = v_t - v_fwd
        integ = wp.clamp(integ + dt * err, -c.integ_limit, c.integ_limit)
        corr = wp.clamp(c.speed_kp * err + c.speed_ki * integ, -0.5 * c.max_speed, 0.5 * c.max_speed)
        omega_t = (v_t + corr) / c.wheel_radius
    ctl_integ[e] = integ
    for i in range(4):
        di = wheel_dof[e, i]
        if c.force_drive == 0:
            target_qd[di] = omega_t
        else:
            joint_f[di] = wp.clamp(c.wheel_kd * (omega_t - joint_qd[di]), -c.wheel_torque, c.wheel_torque)
    # suspension: preloaded spring, damper, anti-roll bar (force on the wheel along -z when positive)
    for i in range(4):
        o = wp.where(i % 2 == 0, i + 1, i - 1)
        q = joint_q[susp_q[e, i]]
        qo = joint_q[susp_q[e, o]]
        qd = joint_qd[susp_dof[e, i]]
        f = c.susp_k[i] * (q + c.susp_preload[i]) + c.susp_c[i] * qd + c.antiroll_k[i] * (q - qo)
        joint_f[susp_dof[e, i]] = -f


@wp.kernel(enable_backward=False)
def _chassis_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    chassis: wp.array(dtype=int),
    com: wp.vec3,
    pos: wp.array(dtype=wp.vec3),
    rot: wp.array(dtype=wp.quat),
    rpy: wp.array(dtype=wp.vec3),
    body_vel: wp.array(dtype=wp.vec3),
    omega: wp.array(dtype=wp.vec3),
):
    e = wp.tid()
    tf = body_q[chassis[e]]
    q = wp.transform_get_rotation(tf)
    pos[e] = wp.transform_get_translation(tf)
    rot[e] = q
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    rpy[e] = wp.vec3(
        wp.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
        wp.asin(wp.clamp(2.0 * (w * y - z * x), -1.0, 1.0)),
        wp.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
    )
    qd = body_qd[chassis[e]]
    # Newton's body twist holds the velocity of the centre of mass: move it to the frame origin (the CG)
    v = wp.spatial_top(qd) - wp.cross(wp.spatial_bottom(qd), wp.quat_rotate(q, com))
    body_vel[e] = wp.quat_rotate_inv(q, v)
    omega[e] = wp.spatial_bottom(qd)


# ----------------------------------------------------------------------------------------- simulator
class NewtonVehicleSim:
    """``num_envs`` vwarp vehicles as Newton articulations on a heightfield, one world per env.

    Args:
        params: :class:`VehicleParams` or a preset name.
        terrain: an :class:`ElevationMap`, or a :class:`TerrainSet` with ``level`` (an int for all envs or
            a sequence of ``num_envs`` levels; per-env levels need the mujoco-warp backend).
        num_envs: number of vehicles (Newton worlds).
        device: Warp device (``"cpu"``, ``"cuda:0"``; ``None`` = Warp's default).
        level: terrain level(s) when ``terrain`` is a :class:`TerrainSet` (default 0).
        solver: one of ``"mujoco"`` (SolverMuJoCo on mujoco-warp, the default), ``"mujoco_cpu"`` (MuJoCo's
            C library; simulates only world 0), ``"xpbd"``, ``"featherstone"``, ``"semi_implicit"``.
        substep: physics time step (default ``params.substep``); must divide ``params.control_dt``.
        friction: Coulomb friction of terrain and tyres (default 0.9).
        use_graph: capture one control step (control kernel + all substeps) as a Warp graph and replay
            it (CPU graphs exist since Warp 1.19): 30x less Python launch overhead on the CPU.
        solver_kwargs: extra keyword arguments for the solver's constructor.
        hfield_cell: largest heightfield cell (m) handed to Newton; finer maps are resampled from vwarp's
            bilinear surface. Default ``wheel_radius / 3`` (v4w: 1 cm -> 2.3 cm): mujoco-warp tests every
            prism under a geom with GJK/EPA and keeps at most 50 per geom pair. ``0`` keeps the map.
        wheel_shape: collision shape of the tyres: ``"ellipsoid"`` (default; semi-axes r, width/2, r, a
            rounded tyre), ``"cylinder"`` or ``"sphere"``. See the package docstring for why not cylinder.
        warn_overflow: let mujoco-warp print its heightfield-overflow warning (off by default; see
            :meth:`overflow_flags`).

    The control step is ``params.control_dt`` (0.1 s). Every substep a Warp kernel runs vwarp's
    low-level control: the rate-limited steering servo with Ackermann angles (position targets of the
    two steering joints), a wheel-speed target ``(v_cmd + PI correction on forward speed) / r`` for all
    four wheel drives (= locked differentials), and the suspension forces (preloaded spring, damper,
    anti-roll bars) on the prismatic joints.
    """

    def __init__(
        self,
        params: VehicleParams | str,
        terrain: ElevationMap | TerrainSet,
        num_envs: int = 1,
        device=None,
        level=0,
        solver: str = "mujoco",
        substep: float | None = None,
        friction: float = FRICTION,
        use_graph: bool = True,
        solver_kwargs: dict | None = None,
        hfield_cell: float | None = None,
        wheel_shape: str = "ellipsoid",
        warn_overflow: bool = False,
    ):
        newton = _newton()
        self.params = vehicle_preset(params) if isinstance(params, str) else params
        p = self.params
        if solver not in SOLVERS:
            raise ValueError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        self.num_envs = n = int(num_envs)
        self.device = wp.get_device(device)
        self.solver_name = solver
        self.substep = float(substep if substep is not None else p.substep)
        ns = p.control_dt / self.substep
        if abs(ns - round(ns)) > 1e-6:
            raise ValueError(f"substep {self.substep} must divide control_dt {p.control_dt}")
        self.num_substeps = int(round(ns))
        self.geom = vehicle_geometry(p, friction)
        # explicit drives through joint_f where the solver has no implicit joint drive that we can use
        # (Featherstone: PD targets are explicit too; XPBD's targets are implicit constraints, no effort limit)
        self.force_drive = solver in ("featherstone", "semi_implicit")
        # maximal-coordinate solvers do not update joint_q / joint_qd: recover them before the control kernel
        self._needs_ik = solver in ("xpbd", "semi_implicit")
        # joint armature is honoured by MuJoCo and Featherstone only
        self._has_armature = solver in ("mujoco", "mujoco_cpu", "featherstone")
        contact = penalty_contact(p, self.substep) if solver in ("semi_implicit", "featherstone") else None
        self._contact = contact

        # terrain maps per env
        if isinstance(terrain, TerrainSet):
            levels = np.broadcast_to(np.asarray(level, dtype=np.int64), (n,))
            cache = {}
            self.maps = []
            for lv in levels:
                if int(lv) not in cache:
                    cache[int(lv)] = terrain.level_map(int(lv))
                self.maps.append(cache[int(lv)])
        elif isinstance(terrain, ElevationMap):
            self.maps = [terrain] * n
        else:
            raise TypeError(f"terrain must be an ElevationMap or a TerrainSet, got {type(terrain).__name__}")
        cell = p.wheel_radius / 3.0 if hfield_cell is None else float(hfield_cell)
        resampled = {}
        for mp in self.maps:
            if id(mp) not in resampled:
                resampled[id(mp)] = resample_map(mp, cell) if cell > 0 else mp
        #: the maps Newton collides with (``maps`` resampled to ``hfield_cell``)
        self.hmaps = [resampled[id(mp)] for mp in self.maps]
        hfields = {}

        # one world per env: vehicle + its heightfield
        builder = newton.ModelBuilder()
        self._local = None
        template = None
        distinct = len({id(m) for m in self.hmaps})
        if distinct == 1:
            template = newton.ModelBuilder()
            self._local = build_vehicle(template, p, self.geom, friction, self.force_drive, contact, wheel_shape)
            template.add_shape_heightfield(heightfield=heightfield_from_map(self.hmaps[0]), cfg=self._ground_cfg(friction, contact), label="terrain")
            builder.replicate(template, n)
        else:
            for e in range(n):
                wb = newton.ModelBuilder()
                loc = build_vehicle(wb, p, self.geom, friction, self.force_drive, contact, wheel_shape)
                self._local = loc
                key = id(self.hmaps[e])
                if key not in hfields:
                    hfields[key] = heightfield_from_map(self.hmaps[e])
                wb.add_shape_heightfield(heightfield=hfields[key], cfg=self._ground_cfg(friction, contact), label="terrain")
                builder.add_world(wb)
        self.model = model = builder.finalize(device=self.device)
        self._index_model()

        # solver
        kw = dict(solver_kwargs or {})
        self.collision = None
        self.contacts = None
        if solver == "mujoco":
            self.solver = newton.solvers.SolverMuJoCo(model, **kw)
            if not warn_overflow:
                # mujoco-warp prints (wp.printf, to stdout) every substep that a geom-heightfield pair finds more
                # than 50 prisms in contact; the flag stays readable through overflow_flags()
                from mujoco_warp import OverflowType  # noqa: PLC0415

                opt = self.solver.mjw_model.opt
                opt.warn_overflow = int(opt.warn_overflow) & ~int(OverflowType.HFIELD)
        elif solver == "mujoco_cpu":
            self.solver = newton.solvers.SolverMuJoCo(model, use_mujoco_cpu=True, **kw)
            use_graph = False
        else:
            cls = dict(xpbd=newton.solvers.SolverXPBD, featherstone=newton.solvers.SolverFeatherstone, semi_implicit=newton.solvers.SolverSemiImplicit)[solver]
            self.solver = cls(model, **kw)
            self.collision = newton.CollisionPipeline(model)
            self.contacts = self.collision.contacts()
        self.states = [model.state(), model.state()]
        self.control = model.control()
        if self.control.joint_f is None:
            self.control.joint_f = wp.zeros(model.joint_dof_count, dtype=float, device=self.device)
        self.cmd_speed = wp.zeros(n, dtype=float, device=self.device)
        self.cmd_steer = wp.zeros(n, dtype=float, device=self.device)
        self.ctl_steer = wp.zeros(n, dtype=float, device=self.device)
        self.ctl_integ = wp.zeros(n, dtype=float, device=self.device)
        self._out = dict(
            pos=wp.zeros(n, dtype=wp.vec3, device=self.device),
            rot=wp.zeros(n, dtype=wp.quat, device=self.device),
            rpy=wp.zeros(n, dtype=wp.vec3, device=self.device),
            body_vel=wp.zeros(n, dtype=wp.vec3, device=self.device),
            omega=wp.zeros(n, dtype=wp.vec3, device=self.device),
        )
        self._const = self._make_const()
        self._graph = None
        if use_graph:
            # Capture one control step (control kernel and all substeps) as a graph. Under Warp's CPU
            # capture the bodies of capture_while loops (mujoco-warp's solver iterations) are recorded
            # but not run, so the step run while capturing is not a valid step: the reset below
            # overwrites every state it touched.
            with wp.ScopedCapture(device=self.device) as cap:
                self._control_step()
            self._graph = cap.graph
        self.time = 0.0
        self.reset(np.arange(n), np.zeros((n, 3)))

    # ------------------------------------------------------------------ construction helpers
    @staticmethod
    def _ground_cfg(friction, contact=None):
        newton = _newton()
        cfg = newton.ModelBuilder.ShapeConfig(mu=friction, mu_torsional=0.0, mu_rolling=0.0, restitution=0.0, gap=CONTACT_GAP)
        if contact is not None:
            cfg.ke, cfg.kd, cfg.kf = contact["tyre"]["ke"], contact["tyre"]["kd"], contact["tyre"]["kf"]
        return cfg

    def _index_model(self):
        m = self.model
        n = self.num_envs
        loc = self._local
        body_world = m.body_world.numpy()
        joint_world = m.joint_world.numpy()
        q_start = m.joint_q_start.numpy()
        qd_start = m.joint_qd_start.numpy()
        bodies = [np.flatnonzero(body_world == e) for e in range(n)]
        joints = [np.flatnonzero(joint_world == e) for e in range(n)]
        self._bodies_per_env = len(bodies[0])
        chassis = np.array([b[loc["chassis"]] for b in bodies], dtype=np.int32)
        jf = np.array([j[loc["free"]] for j in joints])
        self._free_q = q_start[jf]
        self._free_qd = qd_start[jf]
        self._susp_q = np.array([[q_start[j[k]] for k in loc["susp"]] for j in joints], dtype=np.int32)
        self._susp_dof = np.array([[qd_start[j[k]] for k in loc["susp"]] for j in joints], dtype=np.int32)
        self._steer_q = np.array([[q_start[j[k]] for k in loc["steer"]] for j in joints], dtype=np.int32)
        self._steer_dof = np.array([[qd_start[j[k]] for k in loc["steer"]] for j in joints], dtype=np.int32)
        self._wheel_q = np.array([[q_start[j[k]] for k in loc["wheel"]] for j in joints], dtype=np.int32)
        self._wheel_dof = np.array([[qd_start[j[k]] for k in loc["wheel"]] for j in joints], dtype=np.int32)
        dev = self.device
        self.chassis_body = chassis
        self._idx = dict(
            chassis=wp.array(chassis, dtype=int, device=dev),
            susp_q=wp.array(self._susp_q, dtype=int, device=dev),
            susp_dof=wp.array(self._susp_dof, dtype=int, device=dev),
            steer_q=wp.array(self._steer_q, dtype=int, device=dev),
            steer_dof=wp.array(self._steer_dof, dtype=int, device=dev),
            wheel_dof=wp.array(self._wheel_dof, dtype=int, device=dev),
        )

    def _make_const(self) -> ControlConst:
        p = self.params
        d = p.derived()
        g = self.geom
        c = ControlConst()
        c.dt = self.substep
        c.max_speed = p.max_speed
        c.max_steer = p.max_steer
        c.steer_rate = p.steer_rate
        c.steer_tau = p.steer_time_constant
        c.wheelbase = p.wheelbase
        c.track = p.track
        c.wheel_radius = g.wheel_radius
        c.speed_kp = 0.5
        c.speed_ki = 2.0
        c.integ_limit = 0.25 * p.max_speed / c.speed_ki
        c.stop_speed = 0.02 * p.max_speed
        c.susp_k = wp.vec4(*d["susp_k"])
        c.susp_c = wp.vec4(*d["susp_c"])
        c.susp_preload = wp.vec4(*g.susp_preload)
        c.antiroll_k = wp.vec4(*d["antiroll_k"])
        c.chassis_com = wp.vec3(*g.chassis_com)
        c.force_drive = int(self.force_drive)
        # explicit drives (force_drive): keep kd * dt / inertia well below 2
        arm = 1.0 if self._has_armature else 0.0
        i_spin = g.wheel_inertia[1] + arm * g.wheel_armature
        c.wheel_kd = min(g.wheel_kd, 0.5 * i_spin / self.substep)
        c.wheel_torque = p.motor_torque / 4.0
        i_steer = g.wheel_inertia[0] + arm * g.steer_armature
        omega = min(2.0 * math.pi * 10.0, 0.3 / self.substep)
        c.steer_kp = i_steer * omega * omega
        c.steer_kd = min(2.0 * i_steer * omega, 0.5 * i_steer / self.substep)
        return c

    # ------------------------------------------------------------------ reset
    def rest_pose(self, env: int, x: float, y: float, yaw: float, drop: float = 0.0):
        """Chassis position (3,), quaternion xyzw (4,) and suspension compressions (4,) at rest at ``(x, y, yaw)``.

        As :func:`vwarp.vehicle.kernels.reset_kernel`: roll and pitch follow the plane through the
        ground under the four wheels, the CG at the static ride height along its normal, raised so no
        wheel starts below ground, plus ``drop``.
        """
        p = self.params
        d = p.derived()
        m = self.hmaps[env]
        mounts = self.geom.mounts
        cy, sy = math.cos(yaw), math.sin(yaw)
        wx = x + cy * mounts[:, 0] - sy * mounts[:, 1]
        wy = y + sy * mounts[:, 0] + cy * mounts[:, 1]
        h = _ground_height(m, wx, wy)
        pitch = math.atan2(0.5 * (h[2] + h[3]) - 0.5 * (h[0] + h[1]), p.wheelbase)
        roll = math.atan2((0.5 * (h[0] + h[2]) - 0.5 * (h[1] + h[3])) * math.cos(pitch), p.track)
        q = quat_mul(quat_mul(quat_axis_angle([0, 0, 1], yaw), quat_axis_angle([0, 1, 0], pitch)), quat_axis_angle([1, 0, 0], roll))
        cos_tilt = quat_rotate(q, [0, 0, 1])[2]
        rest = float(d["static_compression"].mean())
        pre = self.geom.susp_preload  # this model's springs (they carry the sprung weight only)
        comp = np.clip((rest + pre) * cos_tilt - pre, 0.0, p.susp_travel)
        h_cg = float(h.mean()) + p.cg_x * (0.5 * (h[0] + h[1]) - 0.5 * (h[2] + h[3])) / p.wheelbase  # the plane under the CG
        pos = np.array([x, y, h_cg + (p.cg_height + rest - comp.mean()) / max(cos_tilt, 0.1)])
        lift = 0.0
        for i in range(4):
            c = pos + quat_rotate(q, mounts[i] + np.array([0.0, 0.0, comp[i]]))
            # vwarp's rule: the full (unloaded) tyre radius clears the ground, so both backends start at one height
            lift = max(lift, float(_ground_height(m, c[0], c[1])) - (c[2] - p.wheel_radius))
        pos[2] += lift + drop
        return pos, q, comp

    def reset(self, env_ids, poses, drop: float = 0.0) -> None:
        """Place envs ``env_ids`` at ``poses`` (rows ``(x, y, yaw)``: m, m, rad) at rest on their terrain.

        Resets the joints (suspension at its static compression, steering and wheels at zero), all
        velocities, and the steering servo and speed integrator of those envs.
        """
        newton = _newton()
        ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        ps = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        if ids.shape[0] != ps.shape[0]:
            raise ValueError(f"{ids.shape[0]} env ids but {ps.shape[0]} poses")
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_envs):
            raise ValueError(f"env ids must lie in [0, {self.num_envs - 1}]")
        s = self.states[0]
        q = s.joint_q.numpy()
        qd = s.joint_qd.numpy()
        for e, (x, y, yaw) in zip(ids, ps):
            pos, quat, comp = self.rest_pose(int(e), float(x), float(y), float(yaw), drop)
            f = self._free_q[e]
            q[f : f + 3] = pos
            q[f + 3 : f + 7] = quat
            q[self._susp_q[e]] = comp
            q[self._steer_q[e]] = 0.0
            q[self._wheel_q[e]] = 0.0
        qd_world = self.model.joint_world.numpy()
        mask = np.isin(qd_world, ids)
        # zero all velocities of the reset envs (every dof of their joints)
        qd_start = self.model.joint_qd_start.numpy()
        for j in np.flatnonzero(mask):
            qd[qd_start[j] : qd_start[j + 1]] = 0.0
        for st in self.states:
            st.joint_q.assign(q)
            st.joint_qd.assign(qd)
            newton.eval_fk(self.model, st.joint_q, st.joint_qd, st)
        steer = self.ctl_steer.numpy()
        integ = self.ctl_integ.numpy()
        steer[ids] = 0.0
        integ[ids] = 0.0
        self.ctl_steer.assign(steer)
        self.ctl_integ.assign(integ)
        tq = self.control.joint_target_q
        if tq is not None:
            t = tq.numpy()
            t[self._steer_q[ids].reshape(-1)] = 0.0
            tq.assign(t)
        tqd = self.control.joint_target_qd
        if tqd is not None:
            t = tqd.numpy()
            t[self._wheel_dof[ids].reshape(-1)] = 0.0
            tqd.assign(t)

    # ------------------------------------------------------------------ stepping
    def _substep(self, k: int):
        s_in, s_out = self.states[k % 2], self.states[(k + 1) % 2]
        if self._needs_ik:
            _newton().eval_ik(self.model, s_in, s_in.joint_q, s_in.joint_qd)
        wp.launch(
            _control_kernel,
            self.num_envs,
            inputs=[
                self._const,
                s_in.body_q,
                s_in.body_qd,
                s_in.joint_q,
                s_in.joint_qd,
                self._idx["chassis"],
                self._idx["susp_q"],
                self._idx["susp_dof"],
                self._idx["steer_q"],
                self._idx["steer_dof"],
                self._idx["wheel_dof"],
                self.cmd_speed,
                self.cmd_steer,
                self.ctl_steer,
                self.ctl_integ,
                self.control.joint_target_q if self.control.joint_target_q is not None else self.control.joint_f,
                self.control.joint_target_qd if self.control.joint_target_qd is not None else self.control.joint_f,
                self.control.joint_f,
            ],
            device=self.device,
        )
        if self.collision is not None:
            s_in.clear_forces()
            self.collision.collide(s_in, self.contacts)
        self.solver.step(s_in, s_out, self.control, self.contacts, self.substep)

    def _control_step(self):
        for k in range(self.num_substeps):
            self._substep(k)
        if self.num_substeps % 2 == 1:
            self.states[0].assign(self.states[1])
        if self._needs_ik:
            _newton().eval_ik(self.model, self.states[0], self.states[0].joint_q, self.states[0].joint_qd)

    def step(self, speed_cmd, steer_cmd) -> None:
        """Advance every env by one control step (``params.control_dt``) with speed (m/s) and steering (rad) commands.

        ``speed_cmd`` and ``steer_cmd`` are scalars or arrays of ``num_envs`` (host or Warp arrays).
        """
        for arr, v in ((self.cmd_speed, speed_cmd), (self.cmd_steer, steer_cmd)):
            if isinstance(v, wp.array):
                if v.shape != (self.num_envs,) or v.dtype != wp.float32:
                    raise ValueError(f"a command array must be float32 of shape ({self.num_envs},), got {v.dtype.__name__} {v.shape}")
                wp.copy(arr, v)
            else:
                arr.assign(np.broadcast_to(np.asarray(v, dtype=np.float32), (self.num_envs,)).copy())
        if self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            self._control_step()
        self.time += self.params.control_dt

    # ------------------------------------------------------------------ getters (host arrays)
    def _chassis(self):
        s = self.states[0]
        o = self._out
        wp.launch(
            _chassis_kernel,
            self.num_envs,
            inputs=[s.body_q, s.body_qd, self._idx["chassis"], wp.vec3(*self.geom.chassis_com), o["pos"], o["rot"], o["rpy"], o["body_vel"], o["omega"]],
            device=self.device,
        )
        return o

    def position(self) -> np.ndarray:
        """CG positions (num_envs, 3), m."""
        return self._chassis()["pos"].numpy().copy()

    def quaternion(self) -> np.ndarray:
        """Chassis orientations (num_envs, 4), xyzw, body to world."""
        return self._chassis()["rot"].numpy().copy()

    def rpy(self) -> np.ndarray:
        """Roll, pitch, yaw (num_envs, 3), rad (Z-Y-X convention, as vwarp's ``Simulator.euler``)."""
        return self._chassis()["rpy"].numpy().copy()

    def body_velocity(self) -> np.ndarray:
        """CG velocity in the chassis frame (num_envs, 3), m/s."""
        return self._chassis()["body_vel"].numpy().copy()

    def angular_velocity(self) -> np.ndarray:
        """Chassis angular velocity in the world frame (num_envs, 3), rad/s."""
        return self._chassis()["omega"].numpy().copy()

    def suspension(self) -> np.ndarray:
        """Suspension compressions (num_envs, 4), m (0 = full droop)."""
        return self.states[0].joint_q.numpy()[self._susp_q]

    def wheel_speed(self) -> np.ndarray:
        """Wheel spin rates (num_envs, 4), rad/s (positive rolls forward)."""
        return self.states[0].joint_qd.numpy()[self._wheel_dof]

    def overflow_flags(self) -> np.ndarray | None:
        """mujoco-warp's overflow bitmask per env since construction or :meth:`clear_overflow` (``None`` for other solvers).

        Bit ``mujoco_warp.OverflowType.HFIELD`` (32): a geom met more than 50 heightfield prisms in one
        substep; mujoco-warp then keeps the first 50 (in row order) and drops the rest.
        """
        d = getattr(self.solver, "mjw_data", None) if self.solver_name == "mujoco" else None
        return None if d is None else d.overflow.numpy().copy()

    def clear_overflow(self) -> None:
        """Reset the flags of :meth:`overflow_flags`."""
        d = getattr(self.solver, "mjw_data", None) if self.solver_name == "mujoco" else None
        if d is not None:
            d.overflow.zero_()

    def steer_angle(self) -> np.ndarray:
        """Road-wheel angles of the front wheels (num_envs, 2), rad."""
        return self.states[0].joint_q.numpy()[self._steer_q]
