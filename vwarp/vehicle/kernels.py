"""Device code of the vehicle: one substep of the dynamics as composable ``@wp.func``s, and the kernels.

The physics of one substep is written once (:func:`substep`) and called from

* :data:`vwarp.vehicle.fused.step_fused_kernel` — all substeps of a control step for one vehicle per
  thread, state in registers (the fast forward path, no adjoint; its own module, compiled without loop
  unrolling), and
* :data:`vwarp.vehicle.differentiable.substep_kernel` — one substep from one state buffer into another
  (the differentiable path for ``wp.Tape``; nothing is overwritten in place). Its own module: the
  adjoint of the unrolled substep takes NVRTC minutes to build for CUDA, so the forward-only kernels
  here (reset, monitor) must not wait for it.

Model summary (see ``vwarp/vehicle/__init__.py`` for the full description):
chassis = one rigid body (6 DoF) carrying the whole mass; each wheel moves along the chassis' z axis
on a spring-damper with travel stops, its unsprung mass driven by the tyre's radial contact force;
wheels meet the heightfield through rays cast from the wheel centre to its rim (7 directions in the
wheel plane) and to its two sidewalls (along the axle), the chassis through 33 rays to its underside, bumpers, roof and sides (tested in four groups against the
terrain's block bound where ``chassis_groups``: see :func:`make_substep`); compliant, critically damped
normal contact whose damping engages over the first quarter of the static deflection (the force is
continuous at first touch); tyre forces from a tangential deflection state with a relaxation length (brush-like
slip stiffness at speed, true static friction at rest) capped by the friction circle mu*N; locked
differentials (one drivetrain spin), motor torque from a PI speed controller, brakes as a clamping
friction torque, a rate-limited steering servo with Ackermann geometry.
"""

from __future__ import annotations

import warp as wp

from ..terrain.device import TerrainData, terrain_friction, terrain_height_grad, terrain_upper_bound, terrain_upper_bound_box

NUM_WHEEL_RAYS = wp.constant(7)
NUM_BODY_RAYS = wp.constant(33)
#: the tyres' sidewall rays: two per wheel, along the axle to both faces of the tyre
NUM_SIDEWALL_RAYS = wp.constant(8)
#: Most block-bound reads spent on testing whether a group of chassis rays clears the terrain (see :func:`chassis_group_clear`).
BODY_CULL_MAX_READS = wp.constant(16)
#: Height (m) by which a group's box must clear the bound before its rays are skipped: more than the float rounding
#: between the box and the rays' own end points (both through the rotation matrix, the rays' ends as anchor plus
#: length times direction: ~2e-6 m apart), so skipping never drops a ray that would have touched.
BODY_CULL_MARGIN = wp.constant(1.0e-3)


@wp.struct
class VehicleConst:
    """Constant vehicle parameters as kernels see them (SI units; see VehicleParams)."""

    dt: float
    num_substeps: int
    gravity: float
    mass: float
    inertia: wp.mat33  # inertia tensor about the CG, chassis frame (kg m^2)
    inertia_inv: wp.mat33  # its inverse
    mounts: wp.array(dtype=wp.vec3)  # (4,) wheel centre at full droop, chassis frame
    wheel_rays: wp.array(dtype=wp.vec2)  # (7,) (cos, sin) of ray angles from straight down, forward positive
    body_ray_from: wp.array(dtype=wp.vec3)  # (NUM_BODY_RAYS,) ray anchors, chassis frame (with body_ray_dir, from VehicleParams' body_probes)
    body_ray_dir: wp.array(dtype=wp.vec4)  # (NUM_BODY_RAYS,) unit direction (chassis frame) and length (m) of each ray
    body_group_range: wp.array(dtype=wp.vec2i)  # (G,) [first, end) runs of the chassis rays culled together
    body_group_centre: wp.array(dtype=wp.vec3)  # (G,) centre of the box around each run's anchors and ends, chassis frame, m
    body_group_half: wp.array(dtype=wp.vec3)  # (G,) its half extents, m
    susp_k: wp.vec4
    susp_c: wp.vec4
    susp_preload: wp.vec4
    antiroll_k: wp.vec4
    drag_brake_speed: float
    brake_speed_eps: float  # speed against the throttle (m/s) over which the brake blends in (0: motor, eps and more: brake)
    susp_travel: float
    stop_k: float
    stop_c: float
    unsprung_mass: float
    wheel_radius: float
    wheel_half_width: float  # half the tyre's width: the sidewall rays' length, m
    contact_k: float
    contact_c: float
    contact_c_depth: float  # depth over which the tyre's contact damping engages, m
    tyre_k: float
    tyre_c: float
    tyre_k_lat: float
    tyre_c_lat: float
    tyre_relaxation: float
    body_k: float
    body_c: float
    body_c_depth: float  # depth over which the chassis contact's damping engages, m
    body_slip_eps: float
    drive_inertia: float
    drive_damping: float
    motor_torque: float
    motor_free_speed: float
    brake_torque: float
    speed_kp: float
    speed_ki: float
    integ_limit: float
    max_speed: float
    max_steer: float
    steer_rate: float
    steer_tau: float
    wheelbase: float
    track: float
    rest_compression: float
    rest_height: float


@wp.struct
class VehicleVars:
    """The dynamic state of one vehicle (registers inside a kernel)."""

    pos: wp.vec3  # CG position, world, m
    rot: wp.quat  # chassis orientation (x, y, z, w), body -> world
    vel: wp.vec3  # CG velocity, world, m/s
    omega: wp.vec3  # angular velocity, world, rad/s
    susp: wp.vec4  # suspension compression from full droop, m
    susp_rate: wp.vec4  # m/s
    tyre_x: wp.vec4  # tangential tyre deflection along the wheel heading, m
    tyre_y: wp.vec4  # tangential tyre deflection along the wheel axle, m
    spin: float  # drivetrain (all wheels) spin rate, rad/s, positive rolls forward
    spin_angle: float  # integrated spin, rad (for display)
    steer: float  # steering angle of the virtual centre wheel, rad
    integ: float  # integral of the speed error, m
    load: wp.vec4  # normal load per wheel from the last substep, N (output only)


@wp.func
def vec4_set(v: wp.vec4, i: int, x: float):
    """Copy of ``v`` with component ``i`` replaced by ``x`` (functional, differentiable)."""
    return wp.vec4(
        wp.where(i == 0, x, v[0]), wp.where(i == 1, x, v[1]), wp.where(i == 2, x, v[2]), wp.where(i == 3, x, v[3])
    )


@wp.func
def vec4_get(v: wp.vec4, i: int):
    """Component ``i`` of ``v`` by selects: where ``i`` is not a constant, ``v[i]`` makes a GPU kernel keep ``v`` in
    local memory, selects keep it in registers (the same value)."""
    return wp.where(i == 0, v[0], wp.where(i == 1, v[1], wp.where(i == 2, v[2], v[3])))


@wp.func
def opposite_wheel(i: int):
    """The other wheel of the same axle (0 <-> 1, 2 <-> 3)."""
    return wp.where(i % 2 == 0, i + 1, i - 1)


@wp.func
def ackermann_angle(steer: float, wheel: int, wheelbase: float, track: float):
    """Road-wheel angle (rad) of ``wheel`` for a virtual centre-wheel angle ``steer`` (rad); rear wheels 0.

    Inner and outer wheels follow atan(L / (R -+ t/2)) for the turn radius R = L / tan(steer).
    """
    if wheel >= 2:
        return 0.0
    side = wp.where(wheel == 0, 1.0, -1.0)  # left wheel +t/2
    ts = wp.tan(steer)
    return wp.atan(wheelbase * ts / (wheelbase - side * 0.5 * track * ts))


@wp.func
def ray_cast_terrain_from(t: TerrainData, w: float, origin: wp.vec3, direction: wp.vec3, length: float, g_origin: float, origin_known: bool):
    """:func:`ray_cast_terrain` with the origin's gap to the ground (``origin[2]`` minus the height under it, m) given as
    ``g_origin`` where ``origin_known`` (rays that share an origin, as a wheel's rim rays, read it once); otherwise read
    where the march needs it, as :func:`ray_cast_terrain` does. The same result, bit for bit. (Reading a wheel's centre
    once instead of in each marching rim ray: +5 % for the fused step on an H200, benchmarks/RESULTS.md, "GPU lease 15".)"""
    end = origin + direction * length
    depth = float(0.0)
    hit = end
    g_end = end[2] - terrain_height_grad(t, w, end[0], end[1])[0]
    if g_end < 0.0:
        # walk from the origin towards the end and find the first segment that crosses the surface
        g_prev = g_origin
        if not origin_known:
            g_prev = origin[2] - terrain_height_grad(t, w, origin[0], origin[1])[0]
        s_prev = float(0.0)
        found = int(0)
        s_hit = float(0.0)
        if g_prev <= 0.0:
            found = 1
        for k in range(1, 5):
            if found == 0:
                s = float(k) * 0.25
                g = g_end
                if k < 4:
                    p = origin + direction * (s * length)
                    g = p[2] - terrain_height_grad(t, w, p[0], p[1])[0]
                if g <= 0.0:
                    s_hit = s_prev + (s - s_prev) * g_prev / (g_prev - g)
                    found = 1
                else:
                    g_prev = g
                    s_prev = s
        depth = (1.0 - s_hit) * length
        hit = origin + direction * (s_hit * length)
    return wp.vec4(depth, hit[0], hit[1], hit[2])


@wp.func
def ray_cast_terrain(t: TerrainData, w: float, origin: wp.vec3, direction: wp.vec3, length: float):
    """Penetration of the terrain along a ray from ``origin`` (outside the ground) to ``origin + length * direction``.

    The end point's height is read first; when the end point lies below the surface, the ray is marched in 4
    segments from the origin and the crossing interpolated linearly in the vertical gap. (No block-bound test
    comes first: the bound, a maximum over 3 x 3 blocks, rules out too few rays to pay for its read, on the CPU
    (+18 % without it) as on an H100 (+19 %); benchmarks/RESULTS.md, "GPU lease 13".) Returns
    ``wp.vec4(depth, hx, hy, hz)``: ``depth`` = length beyond the surface crossing (m, 0 when the end
    point is above ground) and the crossing point. A ray whose origin is already below ground reports
    depth = length at the origin.
    """
    return ray_cast_terrain_from(t, w, origin, direction, length, 0.0, False)


@wp.func
def batched_crossing(t: TerrainData, w: float, origin: wp.vec3, direction: wp.vec3, length: float, g_end: float):
    """Where (0..1 of ``length``) a ray whose end point lies ``-g_end`` m below ground first crosses the surface: the
    heights at the origin and at 0.25, 0.5 and 0.75 of the ray read together, then the march's choice (the first of
    the points 0.25, 0.5, 0.75, 1 at or below ground, the crossing interpolated from the point before it; the origin
    itself below ground: 0)."""
    p1 = origin + direction * (0.25 * length)
    p2 = origin + direction * (0.5 * length)
    p3 = origin + direction * (0.75 * length)
    g0 = origin[2] - terrain_height_grad(t, w, origin[0], origin[1])[0]
    g1 = p1[2] - terrain_height_grad(t, w, p1[0], p1[1])[0]
    g2 = p2[2] - terrain_height_grad(t, w, p2[0], p2[1])[0]
    g3 = p3[2] - terrain_height_grad(t, w, p3[0], p3[1])[0]
    s_hit = float(0.0)
    if not (g0 <= 0.0):  # (the march's test: a NaN origin gap marches on, as there)
        if g1 <= 0.0:
            s_hit = 0.0 + (0.25 - 0.0) * g0 / (g0 - g1)
        elif g2 <= 0.0:
            s_hit = 0.25 + (0.5 - 0.25) * g1 / (g1 - g2)
        elif g3 <= 0.0:
            s_hit = 0.5 + (0.75 - 0.5) * g2 / (g2 - g3)
        else:
            s_hit = 0.75 + (1.0 - 0.75) * g3 / (g3 - g_end)
    return s_hit


@wp.func
def ray_cast_terrain_batched(t: TerrainData, w: float, origin: wp.vec3, direction: wp.vec3, length: float):
    """:func:`ray_cast_terrain` with its height lookups issued in two independent batches (the same result, bit for bit).

    :func:`ray_cast_terrain` reads the end point's height, then marches from the origin one segment at a
    time: up to five lookups each waiting for the one before. Here the terrain's block bound and
    the end point's height are read together, then the origin's and the three inner points' heights
    together, and the first crossing is picked from those values exactly as the march picks it. More
    reads (a culled ray still reads its end point, a crossing ray all four), but at most two round trips
    to memory instead of five: for a GPU thread that waits on its loads (the fused kernel is latency
    bound, benchmarks/RESULTS.md, "GPU lease 2"). Same arguments and return value (m) as :func:`ray_cast_terrain`.
    """
    end = origin + direction * length
    depth = float(0.0)
    hit = end
    bound = terrain_upper_bound(t, w, end[0], end[1])
    g_end = end[2] - terrain_height_grad(t, w, end[0], end[1])[0]
    extent = wp.max(wp.abs(end[0] - origin[0]), wp.abs(end[1] - origin[1]))
    if extent <= t.block and wp.min(origin[2], end[2]) > bound:
        return wp.vec4(depth, hit[0], hit[1], hit[2])
    if g_end < 0.0:
        s_hit = batched_crossing(t, w, origin, direction, length, g_end)
        depth = (1.0 - s_hit) * length
        hit = origin + direction * (s_hit * length)
    return wp.vec4(depth, hit[0], hit[1], hit[2])


@wp.func
def ray_cast_terrain_culled_first(t: TerrainData, w: float, origin: wp.vec3, direction: wp.vec3, length: float):
    """:func:`ray_cast_terrain` with its march's height lookups issued in one batch (the same result, bit for bit).

    The terrain's block bound is read first and a ray above it is skipped (the march itself no longer reads it), then
    the end point's height; a ray whose end point lies below ground then reads the origin's and the three inner points' heights
    together (as :func:`ray_cast_terrain_batched` does) instead of one after another. A ray that crosses near its end
    (a tyre on the ground) so waits on three round trips to memory instead of five; an untouching ray reads the bound
    and, unless culled, its end point. Same arguments and return value (m) as :func:`ray_cast_terrain`.
    """
    end = origin + direction * length
    depth = float(0.0)
    hit = end
    extent = wp.max(wp.abs(end[0] - origin[0]), wp.abs(end[1] - origin[1]))
    if extent <= t.block and wp.min(origin[2], end[2]) > terrain_upper_bound(t, w, end[0], end[1]):
        return wp.vec4(depth, hit[0], hit[1], hit[2])
    g_end = end[2] - terrain_height_grad(t, w, end[0], end[1])[0]
    if g_end < 0.0:
        s_hit = batched_crossing(t, w, origin, direction, length, g_end)
        depth = (1.0 - s_hit) * length
        hit = origin + direction * (s_hit * length)
    return wp.vec4(depth, hit[0], hit[1], hit[2])


@wp.func
def chassis_group_clear(vc: VehicleConst, t: TerrainData, w: float, pos: wp.vec3, r: wp.mat33, g: int):
    """True when every chassis ray of group ``g`` lies above the terrain's block bound, so none can touch (skipping
    them then gives the same forces, bit for bit, as casting each: a ray above ground adds exactly zero).

    The group's box (``vc.body_group_centre[g]`` +- ``vc.body_group_half[g]``, chassis frame; ``r`` the chassis
    rotation matrix) is turned into its world box, whose lowest point must clear :func:`terrain_upper_bound_box`
    over its footprint by ``BODY_CULL_MARGIN`` (m). A few bound reads replace the group's rays' own tests while it
    is clear of the rocks; otherwise its rays are cast, each as :func:`ray_cast_terrain` casts it.
    """
    c = pos + r * vc.body_group_centre[g]
    h = vc.body_group_half[g]
    hx = wp.abs(r[0, 0]) * h[0] + wp.abs(r[0, 1]) * h[1] + wp.abs(r[0, 2]) * h[2]
    hy = wp.abs(r[1, 0]) * h[0] + wp.abs(r[1, 1]) * h[1] + wp.abs(r[1, 2]) * h[2]
    hz = wp.abs(r[2, 0]) * h[0] + wp.abs(r[2, 1]) * h[1] + wp.abs(r[2, 2]) * h[2]
    bound = terrain_upper_bound_box(t, w, c[0] - hx, c[0] + hx, c[1] - hy, c[1] + hy, BODY_CULL_MAX_READS)
    return c[2] - hz - BODY_CULL_MARGIN > bound


@wp.func
def surface_normal(t: TerrainData, w: float, x: float, y: float):
    """Unit upward normal of the level at (x, y)."""
    hg = terrain_height_grad(t, w, x, y)
    return wp.normalize(wp.vec3(-hg[1], -hg[2], 1.0))


@wp.func
def damping_ramp(depth: float, full_depth: float):
    """Share (0..1) of a contact's damping at penetration ``depth`` (m): rising linearly to 1 at ``full_depth``.

    A damper at full strength from the first touch makes the normal force jump from 0 to c * rate as a
    ray starts to penetrate; ramping it in keeps the force continuous in the state (Hunt-Crossley-like),
    which finite differences and the tape's gradients both need.
    """
    return wp.min(depth / full_depth, 1.0)


@wp.func
def tyre_update(z: float, slip: float, roll_speed: float, relax: float, dt: float):
    """Tangential tyre deflection after ``dt``: dz/dt = slip - |roll_speed| z / relax (exact for constant inputs)."""
    a = roll_speed / relax
    decay = wp.exp(-a * dt)
    # (1 - exp(-a dt)) / a, with its limit dt at a -> 0
    phi = wp.where(a * dt > 1.0e-4, (1.0 - decay) / wp.max(a, 1.0e-12), dt * (1.0 - 0.5 * a * dt))
    return z * decay + slip * phi


def make_substep(ray_cast, chassis_groups: bool):
    """The substep function (below) with ``ray_cast`` as its terrain ray cast (one of :data:`RAY_CAST_FUNCS`: the same
    results, another order of memory reads; with :func:`ray_cast_terrain` a wheel's rim rays share one read of its
    centre's gap to the ground, :func:`ray_cast_terrain_from`). ``chassis_groups``: skip
    a group of chassis rays at once while :func:`chassis_group_clear` (the same results; faster on the CPU, where
    each skipped ray saves its arithmetic, slower on a GPU, where a warp runs both branches: benchmarks/RESULTS.md,
    session 20); otherwise every chassis ray is cast (the march reads its end point's height first)."""
    rim_shares_centre = ray_cast is ray_cast_terrain  # the march takes the centre's gap from the wheel loop

    @wp.func
    def rubbing_contact(
        vc: VehicleConst, t: TerrainData, level_weight: float, friction_scale: float, s: VehicleVars, origin: wp.vec3, direction: wp.vec3, length: float, v_extra: wp.vec3
    ):
        """The chassis contact's law along one ray from ``origin`` (chassis probes, tyre sidewalls): a stiff,
        critically damped normal force and Coulomb friction against the sliding of the point, which moves with
        the chassis (plus ``v_extra``, m/s). Returns ``(force, point)`` (N, world; zero force without a hit)."""
        hit = ray_cast(t, level_weight, origin, direction, length)
        depth = hit[0]
        hp = wp.vec3(hit[1], hit[2], hit[3])
        f = wp.vec3(0.0, 0.0, 0.0)
        if depth > 0.0:
            n = surface_normal(t, level_weight, hp[0], hp[1])
            d_n = depth * wp.max(-wp.dot(direction, n), 0.0)
            v_p = s.vel + wp.cross(s.omega, hp - s.pos) + v_extra
            fn = wp.max(vc.body_k * d_n - vc.body_c * wp.dot(v_p, n) * damping_ramp(d_n, vc.body_c_depth), 0.0)
            v_t = v_p - n * wp.dot(v_p, n)
            mu = terrain_friction(t, hp[0], hp[1]) * friction_scale
            f = n * fn - v_t * (mu * fn / wp.sqrt(wp.dot(v_t, v_t) + vc.body_slip_eps * vc.body_slip_eps))
        return f, hp

    @wp.func
    def chassis_ray(vc: VehicleConst, s: VehicleVars, r_mat: wp.mat33, k: int):
        """Chassis ray ``k`` in the world: ``(origin, unit direction, length)`` (m), from its anchor
        ``vc.body_ray_from[k]`` along ``vc.body_ray_dir[k]`` (chassis frame), with ``r_mat`` the chassis' rotation
        matrix (body -> world) of this substep: one matrix for the 33 rays instead of two quaternion rotations, a
        length and a division per ray (+19 % for the CPU's step; on a GPU +11 % without fast math, nothing more with it)."""
        dl = vc.body_ray_dir[k]
        return s.pos + r_mat * vc.body_ray_from[k], r_mat * wp.vec3(dl[0], dl[1], dl[2]), dl[3]

    @wp.func
    def sidewall_ray(vc: VehicleConst, s: VehicleVars, r_mat: wp.mat33, steer: float, ez: wp.vec3, j: int):
        """Sidewall ray ``j`` (0-7) in the world: from the centre of wheel ``j // 2`` along ``+axle`` (even ``j``; the
        wheel's axle is the chassis' +y turned by the wheel's steering angle) or ``-axle`` to a face of the tyre,
        ``vc.wheel_half_width`` m, so that a rock wall beside the wheel pushes it away (the
        rim rays lie in the wheel plane and cannot). ``r_mat`` is the chassis' rotation matrix and ``steer`` the servo's angle
        (rad) of this substep, ``ez`` the
        chassis' up axis (world); the wheel's centre and its speed along ``ez`` come from ``s``'s suspension, as in
        the wheel loop. Returns ``(origin, unit direction, length, velocity of the wheel centre along ez)`` (m, m/s).
        The ray takes the chassis contact's law (:func:`rubbing_contact`), and the whole force goes into the chassis at
        the contact: its stiffness and damping suit the chassis' mass, not the unsprung mass (through the strut, their
        part along the suspension axis made the wheel's update unstable); no drivetrain torque (the contact lies on the
        axle's line)."""
        i = j // 2
        delta = ackermann_angle(steer, i, vc.wheelbase, vc.track)
        axle = r_mat * wp.vec3(-wp.sin(delta), wp.cos(delta), 0.0)
        centre = s.pos + r_mat * (vc.mounts[i] + wp.vec3(0.0, 0.0, vec4_get(s.susp, i)))
        return centre, axle * wp.where(j % 2 == 0, 1.0, -1.0), vc.wheel_half_width, ez * vec4_get(s.susp_rate, i)

    @wp.func
    def substep(
        vc: VehicleConst,
        t: TerrainData,
        level_weight: float,
        mass_scale: float,
        friction_scale: float,
        motor_scale: float,
        s: VehicleVars,
        speed_cmd: float,
        steer_cmd: float,
    ):
        """Advance one vehicle by one substep ``vc.dt``; returns the new :class:`VehicleVars`.

        ``speed_cmd`` in m/s (clamped to +-max_speed), ``steer_cmd`` in rad (clamped to +-max_steer).
        """
        dt = vc.dt
        m = vc.mass * mass_scale
        rot = s.rot
        # the chassis' rotation matrix (body -> world), once per substep: every body-to-world turn below goes through it
        # (instead of a quaternion rotation each: +6 % for the fused step on an H100; benchmarks/RESULTS.md, "GPU lease 16")
        r_mat = wp.quat_to_matrix(rot)
        ex = wp.vec3(r_mat[0, 0], r_mat[1, 0], r_mat[2, 0])
        ey = wp.vec3(r_mat[0, 1], r_mat[1, 1], r_mat[2, 1])
        ez = wp.vec3(r_mat[0, 2], r_mat[1, 2], r_mat[2, 2])

        # ---- low-level control: steering servo and PI speed controller -> throttle u in [-1, 1]
        steer_target = wp.clamp(steer_cmd, -vc.max_steer, vc.max_steer)
        steer_vel = wp.clamp((steer_target - s.steer) / vc.steer_tau, -vc.steer_rate, vc.steer_rate)
        steer = s.steer + dt * steer_vel
        v_target = wp.clamp(speed_cmd, -vc.max_speed, vc.max_speed)
        v_fwd = wp.dot(s.vel, ex)
        err = v_target - v_fwd
        integ = wp.clamp(s.integ + dt * err, -vc.integ_limit, vc.integ_limit)
        u = wp.tanh(vc.speed_kp * err + vc.speed_ki * integ)

        force = wp.vec3(0.0, 0.0, -m * vc.gravity)
        torque = wp.vec3(0.0, 0.0, 0.0)
        drive_torque_tyres = float(0.0)  # sum over wheels of the tyre torques on the drivetrain

        new_susp = s.susp
        new_rate = s.susp_rate
        new_tx = s.tyre_x
        new_ty = s.tyre_y
        loads = wp.vec4(0.0, 0.0, 0.0, 0.0)

        for i in range(4):
            delta = ackermann_angle(steer, i, vc.wheelbase, vc.track)
            cd = wp.cos(delta)
            sd = wp.sin(delta)
            fwd = r_mat * wp.vec3(cd, sd, 0.0)
            axle = r_mat * wp.vec3(-sd, cd, 0.0)
            comp = s.susp[i]
            comp_rate = s.susp_rate[i]
            local = vc.mounts[i] + wp.vec3(0.0, 0.0, comp)
            centre = s.pos + r_mat * local
            r_arm = centre - s.pos
            v_centre = s.vel + wp.cross(s.omega, r_arm) + ez * comp_rate

            # contact of the rim: rays from the centre in the wheel plane
            n_sum = wp.vec3(0.0, 0.0, 0.0)
            p_sum = wp.vec3(0.0, 0.0, 0.0)
            fn_total = float(0.0)
            if wp.static(rim_shares_centre):
                # the 7 rays share the centre: its gap to the ground read once for all their marches
                g_centre = centre[2] - terrain_height_grad(t, level_weight, centre[0], centre[1])[0]
            for k in range(NUM_WHEEL_RAYS):
                cs = vc.wheel_rays[k]
                dirv = -ez * cs[0] + fwd * cs[1]
                if wp.static(rim_shares_centre):
                    hit = ray_cast_terrain_from(t, level_weight, centre, dirv, vc.wheel_radius, g_centre, True)
                else:
                    hit = ray_cast(t, level_weight, centre, dirv, vc.wheel_radius)
                depth = hit[0]
                if depth > 0.0:
                    hp = wp.vec3(hit[1], hit[2], hit[3])
                    n = surface_normal(t, level_weight, hp[0], hp[1])
                    d_n = depth * wp.max(-wp.dot(dirv, n), 0.0)
                    rate = -wp.dot(v_centre, n)
                    fn = wp.max(vc.contact_k * d_n + vc.contact_c * rate * damping_ramp(d_n, vc.contact_c_depth), 0.0)
                    n_sum = n_sum + n * fn
                    p_sum = p_sum + hp * fn
                    fn_total = fn_total + fn

            f_wheel = wp.vec3(0.0, 0.0, 0.0)
            tx = s.tyre_x[i]
            ty = s.tyre_y[i]
            if fn_total > 0.0:
                n = wp.normalize(n_sum)
                cp = p_sum / fn_total
                t_long = wp.normalize(fwd - n * wp.dot(fwd, n))
                t_lat = wp.cross(n, t_long)
                arm = cp - centre
                v_cp = s.vel + wp.cross(s.omega, cp - s.pos) + ez * comp_rate + wp.cross(axle * s.spin, arm)
                slip_x = wp.dot(v_cp, t_long)
                slip_y = wp.dot(v_cp, t_lat)
                roll_speed = wp.abs(wp.dot(s.vel + wp.cross(s.omega, cp - s.pos), t_long))
                mu = terrain_friction(t, cp[0], cp[1]) * friction_scale
                tx = tyre_update(tx, slip_x, roll_speed, vc.tyre_relaxation, dt)
                ty = tyre_update(ty, slip_y, roll_speed, vc.tyre_relaxation, dt)
                cap = mu * fn_total
                # the deflection cannot exceed what the friction circle can hold (sliding)
                el_x = vc.tyre_k * tx
                el_y = vc.tyre_k_lat * ty
                el_len = wp.sqrt(el_x * el_x + el_y * el_y + 1.0e-20)
                shrink = wp.min(1.0, cap / el_len)
                tx = tx * shrink
                ty = ty * shrink
                fx = -(vc.tyre_k * tx + vc.tyre_c * slip_x)
                fy = -(vc.tyre_k_lat * ty + vc.tyre_c_lat * slip_y)
                f_len = wp.sqrt(fx * fx + fy * fy + 1.0e-20)
                scale = wp.min(1.0, cap / f_len)
                f_t = (t_long * fx + t_lat * fy) * scale
                # the rays' springs add up to n_sum (|n_sum| < fn_total where they meet faces of different
                # normals, e.g. floor and face at a step: their sum along n alone over-counted the push by up to
                # sqrt 2); each ray's contact holds up to mu times its own normal force, so the friction cap (and the
                # reported load) stays mu * fn_total
                f_wheel = n_sum + f_t
                # tyre torque on the drivetrain about the axle
                drive_torque_tyres = drive_torque_tyres + wp.dot(wp.cross(arm, f_t), axle)
                # forces off the suspension axis go straight into the chassis, at the contact point (the part
                # along it through the strut, below); the tyre force's moment about the axle turns the wheel (the
                # drivetrain, above), not the chassis. (The normal force's axle moment, non-zero where the terrain
                # normal is not radial, e.g. at a step face, stays on the chassis: RESULTS.md, session 14.)
                f_perp = f_wheel - ez * wp.dot(f_wheel, ez)
                force = force + f_perp
                torque = torque + wp.cross(cp - s.pos, f_perp) - axle * wp.dot(wp.cross(arm, f_t), axle)
            else:
                tx = 0.0
                ty = 0.0
            new_tx = vec4_set(new_tx, i, tx)
            new_ty = vec4_set(new_ty, i, ty)
            loads = vec4_set(loads, i, fn_total)

            # suspension: spring with preload, damper, rebound (comp < 0) and bump (comp > travel) stops
            # anti-roll bar: couples the compressions of the two wheels of an axle
            f_spring = vc.susp_k[i] * (comp + vc.susp_preload[i]) + vc.susp_c[i] * comp_rate + vc.antiroll_k[i] * (comp - s.susp[opposite_wheel(i)])
            # (a stop only pushes: its damper cannot make it hold on while it opens)
            f_stop = float(0.0)
            if comp < 0.0:
                f_stop = wp.max(-vc.stop_k * comp - vc.stop_c * comp_rate, 0.0)
            if comp > vc.susp_travel:
                f_stop = wp.min(-vc.stop_k * (comp - vc.susp_travel) - vc.stop_c * comp_rate, 0.0)
            f_strut = f_spring - f_stop  # force pushing the chassis up and the wheel down
            f_axial = wp.dot(f_wheel, ez)
            acc = (f_axial - f_strut) / (vc.unsprung_mass * mass_scale)
            rate_new = comp_rate + dt * acc
            new_rate = vec4_set(new_rate, i, rate_new)
            new_susp = vec4_set(new_susp, i, comp + dt * rate_new)
            force = force + ez * f_strut
            torque = torque + wp.cross(r_mat * vc.mounts[i], ez * f_strut)

        # ---- the tyres' sidewalls (NUM_SIDEWALL_RAYS) and the chassis (NUM_BODY_RAYS; with chassis_groups a group of
        # its rays skipped at once while its box clears the terrain), all with the chassis contact's law. Without the
        # groups, one loop casts them all: one copy of the ray cast and contact law in the kernel's code, instead of a
        # sidewall loop inside the wheel loop (an H100 ran the fused step 51 % faster, with the march's bound read
        # dropped: on its 100 kB of code, warps waited on instruction fetch 60 % of the time; RESULTS.md, lease 13).
        # (Names of their own: the group loops are not unrolled in the differentiable module (the 8-ray sidewall loop
        # is), and Warp makes a name that a dynamic loop assigns a loop-carried variable; reusing the wheel loop's names
        # let the adjoint of one ray read another's force.)
        if wp.static(chassis_groups):
            for j_side in range(NUM_SIDEWALL_RAYS):
                o_side, d_side, l_side, v_side = sidewall_ray(vc, s, r_mat, steer, ez, j_side)
                f_side, hp_side = rubbing_contact(vc, t, level_weight, friction_scale, s, o_side, d_side, l_side, v_side)
                force = force + f_side
                torque = torque + wp.cross(hp_side - s.pos, f_side)
            for g in range(vc.body_group_range.shape[0]):
                if not chassis_group_clear(vc, t, level_weight, s.pos, r_mat, g):
                    run = vc.body_group_range[g]
                    for kb in range(run[0], run[1]):
                        o_body, d_body, l_body = chassis_ray(vc, s, r_mat, kb)
                        f_body, hp_body = rubbing_contact(vc, t, level_weight, friction_scale, s, o_body, d_body, l_body, wp.vec3(0.0, 0.0, 0.0))
                        force = force + f_body
                        torque = torque + wp.cross(hp_body - s.pos, f_body)
        else:
            for kr in range(NUM_SIDEWALL_RAYS + NUM_BODY_RAYS):
                origin = s.pos
                direction = ez
                length = float(0.0)
                v_extra = wp.vec3(0.0, 0.0, 0.0)
                if kr < NUM_SIDEWALL_RAYS:
                    origin, direction, length, v_extra = sidewall_ray(vc, s, r_mat, steer, ez, kr)
                else:
                    origin, direction, length = chassis_ray(vc, s, r_mat, kr - NUM_SIDEWALL_RAYS)
                f_ray, hp_ray = rubbing_contact(vc, t, level_weight, friction_scale, s, origin, direction, length, v_extra)
                force = force + f_ray
                torque = torque + wp.cross(hp_ray - s.pos, f_ray)

        # ---- drivetrain: motor in the direction of the throttle, brake when the throttle opposes the spin
        # (the motion's direction is the chassis' forward speed, as an ESC with a speed sensor sees it);
        # at a zero speed command the ESC's drag brake holds the wheels (the car parks).
        free = vc.motor_free_speed
        spin = s.spin
        # the brake takes over from the motor as the speed against the throttle grows from 0 to brake_speed_eps (a
        # car at rest has a forward speed of round-off, either sign: a switch on its sign braked on noise)
        braking = wp.clamp(-wp.sign(u) * v_fwd / vc.brake_speed_eps, 0.0, 1.0)
        motor = (1.0 - braking) * u * vc.motor_torque * motor_scale * wp.max(1.0 - wp.abs(spin) / free, 0.0)
        brake = braking * wp.abs(u) * vc.brake_torque
        drag = wp.clamp(1.0 - wp.abs(v_target) / vc.drag_brake_speed, 0.0, 1.0)
        motor = motor * (1.0 - drag)
        brake = wp.max(brake, drag * vc.brake_torque)
        spin_acc = (motor + drive_torque_tyres - vc.drive_damping * spin) / vc.drive_inertia
        spin_free = spin + dt * spin_acc
        # the brake is a friction torque: it reduces |spin| but never reverses it
        dspin = dt * brake / vc.drive_inertia
        spin_new = wp.where(spin_free > 0.0, wp.max(spin_free - dspin, 0.0), wp.min(spin_free + dspin, 0.0))
        # reactions on the chassis (about the mean axle, the chassis' y axis) of the torques between it and the
        # drivetrain: the motor, the drivetrain's damping and the brake as applied (what the clamp let through).
        # Braking so loads the front axle with the lever arm of the CG height, not of its height above the hubs.
        brake_applied = vc.drive_inertia * (spin_free - spin_new) / dt
        torque = torque - ey * (motor - vc.drive_damping * spin - brake_applied)

        # ---- rigid body: semi-implicit Euler, angular part in the body frame
        vel = s.vel + force * (dt / m)
        r_inv = wp.transpose(r_mat)
        w_b = r_inv * s.omega
        tau_b = r_inv * torque
        i_w = (vc.inertia * w_b) * mass_scale
        w_dot = (vc.inertia_inv * (tau_b - wp.cross(w_b, i_w))) / mass_scale
        omega = r_mat * (w_b + w_dot * dt)
        pos = s.pos + vel * dt
        dq = wp.quat(omega[0], omega[1], omega[2], 0.0) * rot
        rot_new = wp.normalize(wp.quat(rot[0] + 0.5 * dt * dq[0], rot[1] + 0.5 * dt * dq[1], rot[2] + 0.5 * dt * dq[2], rot[3] + 0.5 * dt * dq[3]))

        out = VehicleVars()
        out.pos = pos
        out.rot = rot_new
        out.vel = vel
        out.omega = omega
        out.susp = new_susp
        out.susp_rate = new_rate
        out.tyre_x = new_tx
        out.tyre_y = new_ty
        out.spin = spin_new
        out.spin_angle = s.spin_angle + dt * spin_new
        out.steer = steer
        out.integ = integ
        out.load = loads
        return out

    return substep


#: the terrain ray casts a substep can use, by name: the same results, another order of memory reads
RAY_CAST_FUNCS = {"march": ray_cast_terrain, "batched": ray_cast_terrain_batched, "culled_first": ray_cast_terrain_culled_first}
#: the substep per (ray cast, chassis groups): the variants of the fused kernel (CUDA's default: ("march", False))
SUBSTEPS = {(name, groups): make_substep(func, groups) for name, func in RAY_CAST_FUNCS.items() for groups in (True, False)}
#: the marching substep with the chassis rays culled in groups: the CPU's fused kernel and the differentiable kernel
substep = SUBSTEPS[("march", True)]


@wp.struct
class StateArrays:
    """Device arrays of a batched vehicle state (one entry per env)."""

    pos: wp.array(dtype=wp.vec3)
    rot: wp.array(dtype=wp.quat)
    vel: wp.array(dtype=wp.vec3)
    omega: wp.array(dtype=wp.vec3)
    susp: wp.array(dtype=wp.vec4)
    susp_rate: wp.array(dtype=wp.vec4)
    tyre_x: wp.array(dtype=wp.vec4)
    tyre_y: wp.array(dtype=wp.vec4)
    spin: wp.array(dtype=float)
    spin_angle: wp.array(dtype=float)
    steer: wp.array(dtype=float)
    integ: wp.array(dtype=float)
    load: wp.array(dtype=wp.vec4)


@wp.struct
class ModelArrays:
    """Per-env static parameters: level weight of Eq. 1 and domain-randomisation scales."""

    level_weight: wp.array(dtype=float)
    mass_scale: wp.array(dtype=float)
    friction_scale: wp.array(dtype=float)
    motor_scale: wp.array(dtype=float)


@wp.struct
class ControlArrays:
    """Per-env targets: speed (m/s) and steering angle of the virtual centre wheel (rad)."""

    speed: wp.array(dtype=float)
    steer: wp.array(dtype=float)


@wp.func
def load_vars(a: StateArrays, e: int):
    v = VehicleVars()
    v.pos = a.pos[e]
    v.rot = a.rot[e]
    v.vel = a.vel[e]
    v.omega = a.omega[e]
    v.susp = a.susp[e]
    v.susp_rate = a.susp_rate[e]
    v.tyre_x = a.tyre_x[e]
    v.tyre_y = a.tyre_y[e]
    v.spin = a.spin[e]
    v.spin_angle = a.spin_angle[e]
    v.steer = a.steer[e]
    v.integ = a.integ[e]
    v.load = a.load[e]
    return v


@wp.func
def store_vars(a: StateArrays, e: int, v: VehicleVars):
    a.pos[e] = v.pos
    a.rot[e] = v.rot
    a.vel[e] = v.vel
    a.omega[e] = v.omega
    a.susp[e] = v.susp
    a.susp_rate[e] = v.susp_rate
    a.tyre_x[e] = v.tyre_x
    a.tyre_y[e] = v.tyre_y
    a.spin[e] = v.spin
    a.spin_angle[e] = v.spin_angle
    a.steer[e] = v.steer
    a.integ[e] = v.integ
    a.load[e] = v.load


@wp.func
def place_vehicle(vc: VehicleConst, t: TerrainData, w: float, mass_scale: float, pose: wp.vec3, drop: float):
    """A vehicle at rest at ``pose = (x, y, yaw)`` on level weight ``w``, ``drop`` m above the ground.

    ``mass_scale`` is the env's mass multiplier: the static suspension compression is that of the
    scaled weight (a heavier car starts lower, in equilibrium).

    Roll and pitch follow the plane through the ground heights under the four wheels; the CG sits above
    (x, y) at the ride height along that plane's normal, raised so that no wheel starts below ground, and
    the suspension holds the static compression for the normal load on that tilt.
    """
    q_yaw = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), pose[2])
    h = wp.vec4(0.0, 0.0, 0.0, 0.0)
    for i in range(4):
        m = vc.mounts[i]
        q = wp.quat_rotate(q_yaw, wp.vec3(m[0], m[1], 0.0))
        h = vec4_set(h, i, terrain_height_grad(t, w, pose[0] + q[0], pose[1] + q[1])[0])
    pitch = wp.atan2(0.5 * (h[2] + h[3]) - 0.5 * (h[0] + h[1]), vc.wheelbase)
    # the side slope in the pitched frame (the plane's cross slope times cos pitch): the body then lies in the plane
    roll = wp.atan2((0.5 * (h[0] + h[2]) - 0.5 * (h[1] + h[3])) * wp.cos(pitch), vc.track)
    rot = q_yaw * wp.quat_from_axis_angle(wp.vec3(0.0, 1.0, 0.0), pitch) * wp.quat_from_axis_angle(wp.vec3(1.0, 0.0, 0.0), roll)
    # the plane's height under the CG, which lies cg_x ahead of the wheels' centroid (mounts at x = +-L/2 - cg_x)
    cg_x = -0.25 * (vc.mounts[0][0] + vc.mounts[1][0] + vc.mounts[2][0] + vc.mounts[3][0])
    h_cg = 0.25 * (h[0] + h[1] + h[2] + h[3]) + cg_x * (0.5 * (h[0] + h[1]) - 0.5 * (h[2] + h[3])) / vc.wheelbase
    # static compression for the normal load on this tilt: F_i * cos(tilt) / k_i - preload_i
    cos_tilt = wp.quat_rotate(rot, wp.vec3(0.0, 0.0, 1.0))[2]
    comp = wp.vec4(0.0, 0.0, 0.0, 0.0)
    for i in range(4):
        f_rest = vc.susp_k[i] * (vc.rest_compression + vc.susp_preload[i]) * mass_scale
        comp = vec4_set(comp, i, wp.clamp(f_rest * cos_tilt / vc.susp_k[i] - vc.susp_preload[i], 0.0, vc.susp_travel))
    mean_comp = 0.25 * (comp[0] + comp[1] + comp[2] + comp[3])
    # the CG sits above (x, y), at the ride height measured along the plane's normal
    pos = wp.vec3(pose[0], pose[1], h_cg + (vc.rest_height + vc.rest_compression - mean_comp) / wp.max(cos_tilt, 0.1))
    # lift so that the bottom of every wheel clears the ground under it
    lift = float(0.0)
    for i in range(4):
        c = pos + wp.quat_rotate(rot, vc.mounts[i] + wp.vec3(0.0, 0.0, comp[i]))
        g = terrain_height_grad(t, w, c[0], c[1])[0] - (c[2] - vc.wheel_radius)
        lift = wp.max(lift, g)
    v = VehicleVars()
    v.pos = pos + wp.vec3(0.0, 0.0, lift + drop)
    v.rot = rot
    v.vel = wp.vec3(0.0, 0.0, 0.0)
    v.omega = wp.vec3(0.0, 0.0, 0.0)
    v.susp = comp
    v.susp_rate = wp.vec4(0.0, 0.0, 0.0, 0.0)
    v.tyre_x = wp.vec4(0.0, 0.0, 0.0, 0.0)
    v.tyre_y = wp.vec4(0.0, 0.0, 0.0, 0.0)
    v.spin = 0.0
    v.spin_angle = 0.0
    v.steer = 0.0
    v.integ = 0.0
    v.load = wp.vec4(0.0, 0.0, 0.0, 0.0)
    return v


@wp.kernel(enable_backward=False)
def reset_kernel(
    vc: VehicleConst,
    t: TerrainData,
    model: ModelArrays,
    env_ids: wp.array(dtype=int),
    poses: wp.array(dtype=wp.vec3),
    drop: float,
    state: StateArrays,
):
    """Place env ``env_ids[k]`` at ``poses[k] = (x, y, yaw)`` at rest (see :func:`place_vehicle`)."""
    k = wp.tid()
    e = env_ids[k]
    store_vars(state, e, place_vehicle(vc, t, model.level_weight[e], model.mass_scale[e], poses[k], drop))


@wp.kernel(enable_backward=False)
def reset_masked_kernel(
    vc: VehicleConst,
    t: TerrainData,
    model: ModelArrays,
    mask: wp.array(dtype=wp.bool),
    poses: wp.array(dtype=wp.vec3),
    drop: float,
    state: StateArrays,
):
    """Place every env ``e`` with ``mask[e]`` at ``poses[e]`` at rest; other envs are untouched."""
    e = wp.tid()
    if mask[e]:
        store_vars(state, e, place_vehicle(vc, t, model.level_weight[e], model.mass_scale[e], poses[e], drop))


@wp.kernel(enable_backward=False)
def monitor_kernel(
    vc: VehicleConst, t: TerrainData, model: ModelArrays, state: StateArrays, min_clearance: wp.array(dtype=float), nonfinite: wp.array(dtype=int)
):
    """Track per env the lowest (wheel-centre height - ground height under it) seen (m) and flag non-finite states."""
    e = wp.tid()
    v = load_vars(state, e)
    bad = int(0)
    for j in range(3):
        if not (wp.isfinite(v.pos[j]) and wp.isfinite(v.vel[j]) and wp.isfinite(v.omega[j])):
            bad = 1
    for j in range(4):
        if not (wp.isfinite(v.rot[j]) and wp.isfinite(v.susp[j]) and wp.isfinite(v.tyre_x[j]) and wp.isfinite(v.tyre_y[j])):
            bad = 1
    if not (wp.isfinite(v.spin) and wp.isfinite(v.steer)):
        bad = 1
    if bad == 1:
        nonfinite[e] = 1
    else:
        w = model.level_weight[e]
        lowest = min_clearance[e]
        for i in range(4):
            c = v.pos + wp.quat_rotate(v.rot, vc.mounts[i] + wp.vec3(0.0, 0.0, v.susp[i]))
            lowest = wp.min(lowest, c[2] - terrain_height_grad(t, w, c[0], c[1])[0])
        min_clearance[e] = lowest


#: bits of the spatial sort key (:func:`spatial_key_kernel`): 6 for the level weight, then 12 + 12 for x and y
SPATIAL_KEY_BITS = 30


@wp.func
def spread_bits_12(v: int):
    """The low 12 bits of ``v`` spread to the even bits 0, 2, ..., 22 (one half of a Morton code)."""
    x = v & 0xFFF
    x = (x | (x << 8)) & 0x00FF00FF
    x = (x | (x << 4)) & 0x0F0F0F0F
    x = (x | (x << 2)) & 0x33333333
    x = (x | (x << 1)) & 0x55555555
    return x


@wp.func
def grid_bin(u: float, half: float, bins: int):
    """Bin (0 .. bins - 1) of ``u`` on ``[-half, half]`` (same unit as ``half``: m for a position), clamped; a NaN
    ``u`` gives bin 0."""
    f = (u + half) / (2.0 * half) * float(bins)
    if not (f > 0.0):  # also NaN
        return 0
    if f >= float(bins - 1):
        return bins - 1
    return int(f)


@wp.kernel(enable_backward=False)
def spatial_key_kernel(t: TerrainData, model: ModelArrays, state: StateArrays, keys: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.int32)):
    """Sort key of env ``e`` (its level weight in 64 bins, then the Morton code of its position on a 4096 x 4096 grid
    over the map; :data:`SPATIAL_KEY_BITS` bits) and ``values[e] = e``, for ordering the envs so that the threads of a
    GPU warp step cars on the same level and near each other (the same branches, the same cached heights)."""
    e = wp.tid()
    p = state.pos[e]
    level = grid_bin(model.level_weight[e] - 0.5, 0.5, 64)
    code = spread_bits_12(grid_bin(p[0], t.half_x, 4096)) | (spread_bits_12(grid_bin(p[1], t.half_y, 4096)) << 1)
    keys[e] = (level << 24) | code
    values[e] = e


@wp.func
def quat_to_rpy(q: wp.quat):
    """Roll, pitch, yaw (rad, Z-Y-X convention) of a body -> world quaternion (x, y, z, w)."""
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    roll = wp.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = wp.asin(wp.clamp(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = wp.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return wp.vec3(roll, pitch, yaw)


@wp.kernel(enable_backward=False)
def euler_kernel(state: StateArrays, rpy: wp.array(dtype=wp.vec3), body_vel: wp.array(dtype=wp.vec3)):
    """Roll, pitch, yaw (rad, Z-Y-X convention) and the CG velocity in the chassis frame (m/s) per env."""
    e = wp.tid()
    q = state.rot[e]
    rpy[e] = quat_to_rpy(q)
    body_vel[e] = wp.quat_rotate_inv(q, state.vel[e])
