"""Vehicle parameters: one dataclass, two presets (the 1/10-scale test car "v4w" and the paper's "hmmwv").

Frames: the chassis frame has its origin at the centre of gravity (CG), x forward, y left, z up.
Wheel order everywhere: 0 front-left, 1 front-right, 2 rear-left, 3 rear-right.

Derived quantities (mount points, inertia, contact stiffness) are computed from the physical
parameters by :meth:`VehicleParams.derived` so that each fact lives in one place.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from ..checks import is_real

GRAVITY = 9.81  # m/s^2


def point_inertia(mass: float, offset) -> np.ndarray:
    """Inertia tensor (3, 3), kg m^2, of a point mass ``mass`` (kg) at ``offset`` (3,) m from the reference point."""
    r = np.asarray(offset, dtype=np.float64)
    return mass * (np.dot(r, r) * np.eye(3) - np.outer(r, r))


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of a four-wheeled, all-wheel-drive vehicle with locked differentials.

    Lengths in m, masses in kg, angles in rad, times in s, torques in N m, speeds in m/s.

    Attributes:
        name: preset name.
        mass: total mass (chassis, wheels and everything), kg.
        body_length, body_width, body_height: outer box of the body (used for the inertia of the
            sprung mass and for the chassis contact points).
        wheelbase: front-to-rear axle distance.
        track: left-to-right wheel-centre distance.
        cg_x: CG position ahead of the mid-point between the axles (0 = equal axle loads).
        cg_height: CG height above flat ground at static equilibrium.
        ground_clearance: height of the body's underside above flat ground at static equilibrium.
        wheel_radius, wheel_width, wheel_mass: one wheel (tyre and rim).
        unsprung_mass: mass moving with a wheel along its suspension (wheel, hub, upright).
        susp_travel: suspension travel from full droop (0) to the bump stop.
        susp_sag_fraction: share of the travel used at static equilibrium (sets the preload).
        susp_frequency: natural frequency of the sprung mass on one spring, Hz (sets the stiffness).
        susp_damping_ratio: damping ratio of the suspension.
        antiroll_ratio: stiffness of each axle's anti-roll bar as a multiple of its spring rate
            (roll stiffness = (1 + 2 * antiroll_ratio) x that of the springs alone).
        tyre_deflection: static radial deflection of a tyre under its share of the weight (sets the
            tyre's radial stiffness).
        tyre_long_stiffness: longitudinal slip stiffness per unit load (N per unit slip per N of load).
        tyre_lateral_ratio: cornering stiffness (per rad) over longitudinal slip stiffness. With
            locked differentials the wheels of a turning car scrub; the resulting understeer grows
            like (track / wheelbase)^2 / tyre_lateral_ratio, so a ratio of 3-4 keeps the low-speed
            turn radius within ~5-10 % of wheelbase / tan(steer), as soft, grippy off-road tyres do.
        tyre_relaxation: relaxation length of the tyre's tangential deflection, m.
        max_steer: maximum steering angle of the virtual centre wheel (bicycle model), rad.
        steer_rate: maximum steering rate of the servo, rad/s.
        steer_time_constant: time constant of the steering servo, s.
        max_speed: speed command range is [-max_speed, max_speed], m/s.
        motor_torque: stall torque at the wheels, summed over all wheels, N m.
        free_speed_factor: the motor's no-load wheel speed as a multiple of max_speed / wheel_radius.
        brake_torque: maximum brake torque at the wheels, summed, N m.
        drive_inertia: rotational inertia of the locked drivetrain at the wheels (4 wheels, shafts,
            reflected motor), kg m^2.
        drive_damping: viscous loss of the drivetrain at the wheels, N m s/rad.
        speed_kp: throttle per m/s of speed error (the throttle u in [-1, 1] scales motor or brake).
        speed_ki: throttle per m of integrated speed error.
        substep: physics time step, s.
        control_dt: duration of one control step, s (10 Hz as the paper).
    """

    name: str
    mass: float
    body_length: float
    body_width: float
    body_height: float
    wheelbase: float
    track: float
    cg_x: float
    cg_height: float
    ground_clearance: float
    wheel_radius: float
    wheel_width: float
    wheel_mass: float
    unsprung_mass: float
    susp_travel: float
    susp_sag_fraction: float
    susp_frequency: float
    susp_damping_ratio: float
    antiroll_ratio: float
    tyre_deflection: float
    tyre_long_stiffness: float
    tyre_lateral_ratio: float
    tyre_relaxation: float
    max_steer: float
    steer_rate: float
    steer_time_constant: float
    max_speed: float
    motor_torque: float
    free_speed_factor: float
    brake_torque: float
    drive_inertia: float
    drive_damping: float
    speed_kp: float
    speed_ki: float
    substep: float = 0.002
    control_dt: float = 0.1

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("name", "cg_x"):
                continue
            if is_real(v) and type(v) not in (int, float):  # a numpy scalar (np.float64 is a float subclass): kept as a
                v = float(v)  # Python float, so that the config and the preset's JSON stay plain
                object.__setattr__(self, f.name, v)
            if not (is_real(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"VehicleParams.{f.name} must be a positive finite number, got {v!r}")
        n = self.control_dt / self.substep
        if abs(n - round(n)) > 1e-6:
            raise ValueError(f"control_dt ({self.control_dt}) must be a whole multiple of substep ({self.substep})")
        if not 0.0 < self.susp_sag_fraction < 1.0:
            raise ValueError(f"susp_sag_fraction must lie in (0, 1), got {self.susp_sag_fraction}")
        if abs(self.cg_x) >= 0.5 * self.wheelbase:
            raise ValueError("cg_x must lie between the axles")
        if self.ground_clearance >= self.cg_height:
            raise ValueError("ground_clearance must be below cg_height")

    @property
    def num_substeps(self) -> int:
        """Physics substeps per control step."""
        return int(round(self.control_dt / self.substep))

    def replace(self, **changes) -> "VehicleParams":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain-data copy (for configs and checkpoints)."""
        return asdict(self)

    # ------------------------------------------------------------------ derived quantities
    def axle_loads(self) -> tuple[float, float]:
        """Static normal load on one front and one rear wheel, N (from the CG position)."""
        w = self.mass * GRAVITY
        rear_arm = 0.5 * self.wheelbase + self.cg_x  # CG to rear axle
        front_share = rear_arm / self.wheelbase
        return 0.5 * w * front_share, 0.5 * w * (1.0 - front_share)

    def derived(self) -> dict:
        """All quantities the simulator needs, computed from the physical parameters.

        Returns a dict with (SI units): ``inertia`` (3, 3) inertia tensor about the CG in the chassis frame (kg m^2),
        ``mounts`` (4, 3) wheel-centre positions at full droop in the chassis frame, ``susp_k`` and
        ``susp_c`` per wheel (4,), ``susp_preload`` per wheel (4,) spring compression at full droop (m),
        ``contact_k``/``contact_c`` tyre radial stiffness/damping (``contact_c_depth``: the penetration, m, over which
        the damping ramps in), ``stop_k``/``stop_c`` bump and rebound
        stops, ``tyre_k``/``tyre_c`` tangential tyre stiffness/damping, ``body_k``/``body_c``/``body_c_depth`` chassis
        contact, ``body_probes`` (33, 2, 3) chassis contact rays (anchor, end) in the chassis frame,
        ``body_probe_groups`` (G, 2) [first, end) index runs of them culled together,
        ``static_compression`` (4,) suspension compression at rest, ``wheel_loads`` (4,) N.
        """
        m = self.mass
        f_load, r_load = self.axle_loads()
        loads = np.array([f_load, f_load, r_load, r_load])
        quarter = loads / GRAVITY  # sprung mass carried by each corner (kg)
        omega_s = 2.0 * math.pi * self.susp_frequency
        susp_k = quarter * omega_s**2
        susp_c = 2.0 * self.susp_damping_ratio * np.sqrt(susp_k * quarter)
        sag = self.susp_sag_fraction * self.susp_travel
        static_spring = loads / susp_k  # total spring compression at rest, m
        preload = static_spring - sag
        if np.any(preload < 0):
            raise ValueError("suspension too stiff for the requested sag: lower susp_frequency or susp_sag_fraction")
        contact_k = float(loads.mean() / self.tyre_deflection)
        dt = self.substep
        mu = self.unsprung_mass
        # Explicit stability of the unsprung mass: omega * dt must stay well below 2.
        antiroll_k = self.antiroll_ratio * susp_k
        omega_c = math.sqrt((contact_k + susp_k.max() + 2.0 * antiroll_k.max()) / mu)
        if omega_c * dt > 0.6:
            raise ValueError(
                f"substep {dt} s is too long for the tyre stiffness ({contact_k:.0f} N/m on {mu} kg): "
                f"omega*dt = {omega_c * dt:.2f} > 0.6; use a shorter substep or a larger tyre_deflection"
            )
        contact_c = 2.0 * 1.0 * math.sqrt(contact_k * mu)  # critically damped: restitution ~ 0
        contact_c_depth = 0.25 * self.tyre_deflection  # the damping ramps in over a quarter of the static deflection
        stop_k = mu * (0.35 / dt) ** 2
        stop_c = 2.0 * math.sqrt(stop_k * mu)
        # Tangential tyre: slip stiffness C = k * sigma per wheel at the nominal load.
        tyre_k = float(self.tyre_long_stiffness * loads.mean() / self.tyre_relaxation)
        tyre_c = 0.2 * math.sqrt(tyre_k * quarter.mean())
        tyre_k_lat = self.tyre_lateral_ratio * tyre_k
        tyre_c_lat = 0.2 * math.sqrt(tyre_k_lat * quarter.mean())
        # Chassis contact: a stiff spring for a quarter of the mass, critically damped.
        body_k = 0.25 * m * (0.25 / dt) ** 2
        body_c = 2.0 * math.sqrt(body_k * 0.25 * m)
        body_c_depth = 0.25 * (0.25 * m * GRAVITY / body_k)  # a quarter of the depth that holds a quarter of the weight
        # Geometry. z of the wheel centre at rest, relative to the CG:
        z_wheel_rest = -(self.cg_height - (self.wheel_radius - self.tyre_deflection))
        z_mount = z_wheel_rest - sag  # full droop lies `sag` below the rest position
        xf = 0.5 * self.wheelbase - self.cg_x
        xr = -0.5 * self.wheelbase - self.cg_x
        yl = 0.5 * self.track
        mounts = np.array([[xf, yl, z_mount], [xf, -yl, z_mount], [xr, yl, z_mount], [xr, -yl, z_mount]])
        # Inertia: sprung box (body) plus four wheels as point masses at their rest positions, taken about
        # the centroid of these masses (the stated CG need not be where a uniform box and the wheels put
        # it: summed about the stated CG, the parallel-axis terms of that offset made the v4w's roll
        # inertia 13 % too high). The mass distribution is so placed that its centroid is the CG.
        m_body = m - 4 * self.wheel_mass
        L, W, H = self.body_length, self.body_width, self.body_height
        z_body = self.ground_clearance + 0.5 * H - self.cg_height  # body box centre relative to CG
        points = [(m_body, np.array([0.0, 0.0, z_body]))] + [(self.wheel_mass, np.array([x, y, z_wheel_rest])) for x, y, _ in mounts]
        # The full tensor: the wheels' heights and the CG's place along the wheelbase leave a product of inertia
        # I_xz (1.8 % of I_xx for the hmmwv), so the chassis axes are not quite principal.
        centroid = sum(mi * r for mi, r in points) / m
        inertia = np.diag(m_body / 12.0 * np.array([W**2 + H**2, L**2 + H**2, L**2 + W**2]))
        for mi, r in points:
            inertia += point_inertia(mi, r - centroid)
        # Chassis contact rays: from inside the body down to its underside (a 7 x 3 grid, 0.15 L and 0.4 W apart:
        # rocks between the wheels meet the belly; a 4 x 2 grid let a ridge or rock narrower than 0.8 W between its
        # rows sink 40 mm into the v4w's body, the wheels carrying the car) and forward/backward to the bumpers'
        # lower edges, so that the body can rest on a rock.
        zb = self.ground_clearance - self.cg_height  # underside, relative to CG
        za = zb + 0.6 * H
        probes = []
        for fx in (-0.45, -0.3, -0.15, 0.0, 0.15, 0.3, 0.45):
            for fy in (-0.4, 0.0, 0.4):
                probes.append([[fx * L, fy * W, za], [fx * L, fy * W, zb]])
        for sx in (1.0, -1.0):
            for fy in (-0.4, 0.4):
                probes.append([[sx * 0.3 * L, fy * W, zb + 0.3 * H], [sx * 0.5 * L, fy * W, zb + 0.15 * H]])
        # roof corners and body sides, so that a car on its back or side rests on its body
        zt = zb + H
        for sx in (-0.4, 0.4):
            for fy in (-0.45, 0.45):
                probes.append([[sx * L, fy * W, zt - 0.6 * H], [sx * L, fy * W, zt]])
        for sx in (-0.3, 0.3):
            for sy in (-1.0, 1.0):
                probes.append([[sx * L, 0.0, zb + 0.5 * H], [sx * L, sy * 0.5 * W, zb + 0.5 * H]])
        return dict(
            inertia=inertia,
            mounts=mounts,
            susp_k=susp_k,
            susp_c=susp_c,
            susp_preload=preload,
            antiroll_k=antiroll_k,
            contact_k=contact_k,
            contact_c=contact_c,
            contact_c_depth=contact_c_depth,
            stop_k=stop_k,
            stop_c=stop_c,
            tyre_k=tyre_k,
            tyre_c=tyre_c,
            tyre_k_lat=tyre_k_lat,
            tyre_c_lat=tyre_c_lat,
            body_k=body_k,
            body_c=body_c,
            body_c_depth=body_c_depth,
            body_probes=np.array(probes),
            # contiguous runs of body_probes tested together against the terrain's bound (kernels.chassis_group_clear):
            # the belly's rear and front halves, the bumpers, the roof and sides
            body_probe_groups=np.array([[0, 12], [12, 21], [21, 25], [25, 33]]),
            static_compression=np.full(4, sag),
            wheel_loads=loads,
            z_wheel_rest=z_wheel_rest,
        )


# 1/10-scale 4WD rock crawler (Traxxas platform of the paper's V4W) in low gear with locked
# differentials. Body 0.863 x 0.249 x 0.2 m as the paper; the remaining figures are plausible for such
# a car: 0.07 m wheels, 0.50 m wheelbase, 0.20 m track, 3.2 kg, CG at 0.12 m, 4 cm of travel, 1 m/s
# top speed, 30 deg steering.
V4W = VehicleParams(
    name="v4w",
    mass=3.2,
    body_length=0.863,
    body_width=0.249,
    body_height=0.2,
    wheelbase=0.50,
    track=0.20,
    cg_x=0.0,
    cg_height=0.12,
    ground_clearance=0.075,
    wheel_radius=0.07,
    wheel_width=0.045,
    wheel_mass=0.12,
    unsprung_mass=0.18,
    susp_travel=0.04,
    susp_sag_fraction=0.35,
    susp_frequency=3.0,
    susp_damping_ratio=0.6,
    antiroll_ratio=4.0,
    tyre_deflection=0.004,
    tyre_long_stiffness=12.0,
    tyre_lateral_ratio=3.0,
    tyre_relaxation=0.02,
    max_steer=math.radians(30.0),
    steer_rate=math.radians(300.0),
    steer_time_constant=0.05,
    max_speed=1.0,
    motor_torque=2.4,
    free_speed_factor=1.4,
    brake_torque=4.0,
    drive_inertia=0.004,
    drive_damping=0.005,
    speed_kp=2.0,
    speed_ki=4.0,
    substep=0.002,
)

# The paper's simulated vehicle: Chrono's HMMWV (tyre radius 0.467 m, wheelbase 3.378 m, 30.23 deg
# maximum steering, ~2,087 kg chassis, 4 m/s top speed in the original code). Track 1.8 m and CG
# height 0.9 m are typical of the HMMWV.
HMMWV = VehicleParams(
    name="hmmwv",
    mass=2087.0 + 4 * 37.6,
    body_length=4.6,
    body_width=2.1,
    body_height=1.4,
    wheelbase=3.378,
    track=1.8,
    cg_x=0.25,
    cg_height=0.9,
    ground_clearance=0.42,
    wheel_radius=0.467,
    wheel_width=0.254,
    wheel_mass=37.6,
    unsprung_mass=90.0,
    susp_travel=0.25,
    susp_sag_fraction=0.4,
    susp_frequency=1.4,
    susp_damping_ratio=0.45,
    antiroll_ratio=3.0,
    tyre_deflection=0.02,
    tyre_long_stiffness=12.0,
    tyre_lateral_ratio=4.0,
    tyre_relaxation=0.15,
    max_steer=math.radians(30.23),
    steer_rate=math.radians(120.0),
    steer_time_constant=0.08,
    max_speed=4.0,
    motor_torque=16000.0,
    free_speed_factor=1.4,
    brake_torque=30000.0,
    drive_inertia=40.0,
    drive_damping=20.0,
    speed_kp=1.0,
    speed_ki=0.5,
    substep=0.002,
)

PRESETS: dict[str, VehicleParams] = {"v4w": V4W, "hmmwv": HMMWV}


def vehicle_preset(name: str, **overrides) -> VehicleParams:
    """The preset ``"v4w"`` or ``"hmmwv"``, with optional field overrides."""
    if name not in PRESETS:
        raise ValueError(f"unknown vehicle preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name].replace(**overrides) if overrides else PRESETS[name]
