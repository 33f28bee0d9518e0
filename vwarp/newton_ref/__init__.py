"""Newton multibody reference of the vwarp vehicle: the same :class:`~vwarp.vehicle.VehicleParams` as a
Newton articulation on a ``newton.Heightfield``, stepped by ``SolverMuJoCo`` (mujoco-warp).

Needs the optional dependencies ``newton`` (1.9) and ``mujoco-warp`` (4.1, which Newton 1.9 requires;
Newton 1.8 and mujoco-warp 4.0 were used before 2026-12-20: the notes below were found with them and
the tests still hold with 1.9 / 4.1).

API (close to :class:`vwarp.vehicle.Simulator`, host arrays)::

    sim = NewtonVehicleSim(params_or_preset, terrain_map_or_TerrainSet, num_envs, device, level=0)
    sim.reset(env_ids, poses)            # rows (x, y, yaw): at rest on the ground, like vwarp's reset
    sim.step(speed_cmd, steer_cmd)       # one control step (params.control_dt = 0.1 s); scalars or (num_envs,)
    sim.position(), sim.quaternion()     # (num_envs, 3) CG position; (num_envs, 4) xyzw
    sim.rpy(), sim.body_velocity()       # Z-Y-X roll/pitch/yaw; CG velocity in the chassis frame
    sim.angular_velocity(), sim.suspension(), sim.wheel_speed(), sim.steer_angle(), sim.overflow_flags()

The same model behind vwarp's :class:`~vwarp.vehicle.Simulator` interface (:mod:`vwarp.newton_ref.backend`),
so that the navigation env, its observations, rewards and termination, the planners and the evaluation run
on it unchanged::

    env = TerrainNavEnv(num_envs, preset, terrain=..., fixed_level=L, backend="newton",
                        backend_options=dict(solver="mujoco"))     # env.sim is a NewtonSimulator
    python -m vwarp.evaluate --policy RUN_DIR --backend newton      # or --planner op|np|wmvct|mppi|lookahead
    python benchmarks/cross_check.py --policy RUN_DIR --trials 50   # sim-to-sim transfer, both backends

``NewtonSimulator(model, level, solver="mujoco", **NewtonVehicleSim kwargs)``: ``step(state_in,
state_out, control)`` runs one Newton control step with ``control.speed`` (m/s) / ``control.steer``
(rad) and a Warp kernel copies each world's chassis state into the vwarp ``State`` (``pos`` m, ``rot``
xyzw, ``vel`` m/s of the CG, ``omega`` rad/s, ``susp`` m, ``spin`` rad/s, ``steer`` rad; no host round
trip); ``reset`` / ``reset_masked`` re-place the Newton joints on the host. One terrain level for all
envs, fixed at construction (no curriculum); not differentiable; the model's domain-randomisation scales
are not applied (a reset of an env whose scales are not 1 is refused). The vwarp backend never imports newton.

The model (:func:`build_vehicle`, one Newton world per env via ``ModelBuilder.replicate``):

* chassis: a link on a free joint; a box ``body_length x body_width x body_height`` (its underside at
  ``ground_clearance``) for contact; mass = ``mass - 4 unsprung_mass``; centre of mass and inertia
  such that the whole articulation has vwarp's CG (the chassis frame origin) and vwarp's inertia.
* suspension: per wheel a prismatic joint along chassis z at ``derived()["mounts"]``; q = compression
  (0 = full droop), limits ``[0, susp_travel]``; a Warp kernel applies the preloaded spring, damper and
  anti-roll bars as ``joint_f`` every substep (the preload is lowered by the unsprung weight / k, as
  vwarp's springs carry the whole weight and its unsprung masses are weightless).
* steering: front wheels on a revolute joint about z with a stiff position actuator (target = the
  Ackermann angle of vwarp's rate-limited first-order steering servo, computed in the same kernel).
* drive: each wheel on a revolute joint about its axle with a velocity actuator (target
  ``(v_cmd + PI correction on the chassis' forward speed) / r``, all four equal = locked differentials),
  torque limited to ``motor_torque / 4``, armature so that four wheels make ``drive_inertia``.
* tyres: rigid ellipsoids (semi-axes r, width / 2, r) of radius ``wheel_radius - tyre_deflection`` (vwarp's
  compliant tyre sits that much lower at rest: same ride height and rolling radius), friction 0.9
  (terrain too), MuJoCo's default soft contact (solref 0.02 s, 1), pyramidal friction cone.
* terrain: the level as one ``newton.Heightfield`` per world (:func:`heightfield_from_map`: vwarp's
  ``heights[i, j]`` with axis 0 = +x is Newton's ``data[row = j, col = i]``, columns along +x, both
  with vertices on the border of the extent, origin at the centre), resampled to cells of at most
  ``wheel_radius / 3``. Newton/MuJoCo triangulate each cell, vwarp interpolates bilinearly, and the
  Newton terrain ends at the map's edge (vwarp continues it as a flat skirt).
* stepping: the control kernel + all substeps (``params.substep``, 2 ms) of one control step are
  captured once as a Warp graph and replayed (Warp >= 1.19 has CPU graphs; 30x less Python launch
  overhead: ~11 ms -> ~0.2 ms per substep for one world on the CPU).

Solvers tried on the CPU device (2-core machine, shared with other jobs, so rates are rough;
``python -m vwarp.newton_ref.survey``: one v4w on flat ground, settle 1 s, drive 2 s at 0.6 m/s;
env-steps/s = 0.1 s control steps per second; first figures with the default ellipsoid tyres, in
brackets with cylinder tyres):

=============  =====================================================================================
solver         result
=============  =====================================================================================
mujoco         works: mujoco-warp runs on Warp's CPU device. Settles at z = 0.1196 (expected 0.120),
               0.603 m/s for 0.60 commanded, 66-93 env-steps/s for one world [0.602 m/s], and the
               only one that is also used on the rugged levels. The default.
mujoco_cpu     MuJoCo's C library (``use_mujoco_cpu=True``): the same physics (z 0.1197, 0.602 m/s)
               but only world 0 is simulated and no graph capture: 19-23 env-steps/s.
featherstone   runs with explicit drives through ``joint_f`` and penalty contact gains from vwarp's
               tyre (:func:`~vwarp.newton_ref.vehicle.penalty_contact`; Newton's defaults ke 2.5e3,
               kd 100, kf 1e3 are explicitly unstable on 0.12 kg wheels): z 0.1160 [0.1187],
               0.606 m/s [0.603], 13-20 env-steps/s.
xpbd           runs (steering and wheels as XPBD joint-target drives: XPBD has no armature and no
               effort limits) but does not drive straight at the command: 0.06 m/s and 22 deg of yaw
               after 2 s [cylinders: 0.76 m/s for 0.60], 19-28 env-steps/s. With the drives as
               explicit ``joint_f`` instead it went NaN within 25 substeps (torques on the light
               upright and steering links, inertia ~5e-6 kg m^2).
semi_implicit  NaN within 10 substeps even with no control at all: its joints are penalty springs
               (``joint_attach_ke`` 1e4, ``joint_attach_kd`` 1e2) applied to the angular error too, so
               on links of ~5e-6 kg m^2 the explicit limit needs dt < sqrt(I / ke) ~ 1e-5 s (still NaN
               at 0.2 ms with gains scaled to the masses).
=============  =====================================================================================

On the GPU (one H100, 2026-12-14, ``benchmarks/cross_check.py --device cuda:0``) only ``mujoco`` was
run, the solver every comparison uses: hmmwv on training level 30, 2,069 / 13,420 env-steps/s at 1,024 /
16,384 worlds (671 k world-steps/s of 2 ms) against vwarp's 0.23 / 2.8 M in the same run
(``benchmarks/RESULTS.md``, "GPU lease 3"); model build 32-58 s, and the first run on a fresh machine
also compiles mujoco-warp's kernels (over 150 s).

Problems found in Newton 1.8 / mujoco-warp 4.0.0 and how this module avoids them (the avoidances stay with 1.9 / 4.1):

* Warp's CPU graph capture records, but does not run, the bodies of ``wp.capture_while`` loops
  (mujoco-warp's solver iterations), while top-level launches do run: the control step executed while
  capturing is invalid. The capture therefore happens in the constructor and the reset that follows
  overwrites every state it touched; graph replay is then bit-identical to stepping without a graph.
* Newton's default ``ModelBuilder.rigid_gap`` (0.1 m) becomes each MuJoCo geom's ``gap``: mujoco-warp
  then runs GJK/EPA on every heightfield prism within 0.1 m of a geom and counts them as candidates.
  Shapes here use ``gap = 0``.
* mujoco-warp keeps at most ``MJ_MAXCONPAIR = 50`` prisms per geom-heightfield pair per substep (the
  first 50 in row order; it then writes up to 4 contacts from those): on the 1 cm v4w maps a tyre in
  a rock crevice or the body on a rock exceeds that (``height field collision overflow`` printed every
  substep). Hence the resampling to ``wheel_radius / 3`` and :meth:`NewtonVehicleSim.overflow_flags`
  (the print is switched off by default; ``warn_overflow=True`` keeps it).
* Cylinder tyres blow up on rough ground with mujoco-warp (not with MuJoCo C): when a cylinder's flat
  side face touches the vertical wall of a heightfield prism (a wheel driving along the grid beside a
  rock), mujoco-warp's hfield-convex path returns a contact at the cylinder's centre height with
  normal -z and depth = the cylinder's diameter (-131.9 mm for the v4w), which launches the car.
  Reproduced from the compiled MjModel and qpos with mujoco-warp alone; native ``mj_forward`` gives
  six contacts of <= 0.41 mm there. Not fixed by more ``ccd_iterations`` (35 -> 500), multi-CCD or a
  thicker heightfield base. Ellipsoid (default) or sphere tyres have no flat faces and do not trigger it.

Not modelled as in vwarp: the relaxation-length tyre (MuJoCo's contact is a soft constraint with
Coulomb friction), the motor's torque-speed curve, the separate brake torque and drag brake (the
velocity drives hold the wheels at a zero command), and the per-env domain-randomisation scales.
"""

from .backend import NewtonSimulator
from .vehicle import (
    SOLVERS,
    NewtonVehicleGeometry,
    NewtonVehicleSim,
    build_vehicle,
    heightfield_from_map,
    penalty_contact,
    resample_map,
    vehicle_geometry,
)

__all__ = [
    "SOLVERS",
    "NewtonSimulator",
    "NewtonVehicleGeometry",
    "NewtonVehicleSim",
    "build_vehicle",
    "heightfield_from_map",
    "penalty_contact",
    "resample_map",
    "vehicle_geometry",
]
