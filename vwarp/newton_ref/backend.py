"""The Newton reference behind vwarp's :class:`~vwarp.vehicle.Simulator` interface: the env's ``backend="newton"``.

:class:`NewtonSimulator` is a :class:`~vwarp.vehicle.Simulator` whose vehicles are the
:class:`~vwarp.newton_ref.vehicle.NewtonVehicleSim` articulations (one Newton world per env). It keeps
vwarp's API (``step(state_in, state_out, control)``, ``reset``, ``reset_masked``, ``euler``,
``wheel_poses``) so that :class:`vwarp.env.nav_env.TerrainNavEnv`, its task kernels, the planners and
the evaluation run unchanged on the Newton model: after every control step (and every reset) a Warp
kernel copies the chassis state of each Newton world into a vwarp :class:`~vwarp.vehicle.State` on the
same device (no host round trip in :meth:`NewtonSimulator.step`).

What the vwarp :class:`~vwarp.vehicle.State` receives from Newton (SI units, world frame unless noted):

* ``pos`` (m): the chassis frame origin = the CG (as vwarp's); ``rot``: chassis quaternion xyzw, body
  to world; ``vel`` (m/s): velocity of the CG (Newton's body twist holds the velocity of the chassis
  link's own centre of mass, moved here to the frame origin); ``omega`` (rad/s): angular velocity.
* ``susp`` / ``susp_rate`` (m, m/s): the prismatic joints' compressions from full droop and their rates
  (vwarp's convention: wheel centre at mount + susp along chassis z).
* ``spin`` (rad/s), ``spin_angle`` (rad): mean of the four wheel joints (the drives are locked, all four
  follow one target); ``steer`` (rad): the steering servo's virtual centre-wheel angle.
* ``tyre_x``, ``tyre_y``, ``integ``, ``load``: zero. Newton's tyres have no deflection state, its speed
  integrator has other gains (a vwarp model replicating this state, as MPPI does, starts its integrator
  at zero), and its contact forces are not read back.

The Newton state is kept inside the simulator (Newton's solver owns it): ``state_in`` of :meth:`step`
is not read; the step always continues from the last step or reset. ``reset`` / ``reset_masked`` run on
the host (they read the mask and poses back and re-place the Newton joints), which is fine for
evaluation but adds a device sync per env step to the env's automatic reset.

Limits (checked, with a clear error): one terrain level for every env, fixed at construction (each
Newton world carries its level as a heightfield; a curriculum that changes levels per episode is
refused at the first reset on another level); no differentiable mode (``wp.Tape`` does not reach
through the Newton solvers here); the model's domain-randomisation scales (``mass_scale``,
``friction_scale``, ``motor_scale``) are not applied by Newton (see :mod:`vwarp.newton_ref`): a reset of an env
whose scales are not 1 is refused.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..vehicle import kernels as K
from ..vehicle.simulator import Control, Model, Simulator, State

#: the model's per-env domain-randomisation multipliers, which the Newton vehicle does not apply
DR_SCALES = ("mass_scale", "friction_scale", "motor_scale")


def _require_newton(solver: str) -> None:
    """Raise ImportError naming the missing optional dependency (newton, and mujoco-warp for ``solver="mujoco"``)."""
    try:
        import newton  # noqa: F401, PLC0415
    except ImportError as e:
        raise ImportError(
            f"backend='newton' needs the package newton (pip install 'vwarp[newton]'); import failed: {e}"
        ) from e
    if solver in ("mujoco", "mujoco_cpu"):
        try:
            import mujoco_warp  # noqa: F401, PLC0415
        except ImportError as e:
            raise ImportError(f"backend='newton' with solver {solver!r} needs mujoco-warp (pip install 'vwarp[newton]'); import failed: {e}") from e


@wp.kernel(enable_backward=False)
def newton_to_vwarp_state_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    chassis: wp.array(dtype=int),
    susp_q: wp.array2d(dtype=int),
    susp_dof: wp.array2d(dtype=int),
    wheel_q: wp.array2d(dtype=int),
    wheel_dof: wp.array2d(dtype=int),
    ctl_steer: wp.array(dtype=float),
    com: wp.vec3,
    mask: wp.array(dtype=wp.bool),
    use_mask: int,
    out: K.StateArrays,
):
    """Write env ``e``'s chassis, suspension, wheel and steering state from Newton into vwarp's ``out``.

    ``com``: the chassis link's centre of mass in its frame (m); the frame origin is vwarp's CG. With
    ``use_mask == 1`` only envs with ``mask[e]`` are written.
    """
    e = wp.tid()
    if use_mask == 1:
        if not mask[e]:
            return
    tf = body_q[chassis[e]]
    q = wp.transform_get_rotation(tf)
    qd = body_qd[chassis[e]]
    w = wp.spatial_bottom(qd)
    v = K.VehicleVars()
    v.pos = wp.transform_get_translation(tf)
    v.rot = q
    v.vel = wp.spatial_top(qd) - wp.cross(w, wp.quat_rotate(q, com))
    v.omega = w
    v.susp = wp.vec4(joint_q[susp_q[e, 0]], joint_q[susp_q[e, 1]], joint_q[susp_q[e, 2]], joint_q[susp_q[e, 3]])
    v.susp_rate = wp.vec4(joint_qd[susp_dof[e, 0]], joint_qd[susp_dof[e, 1]], joint_qd[susp_dof[e, 2]], joint_qd[susp_dof[e, 3]])
    v.tyre_x = wp.vec4()
    v.tyre_y = wp.vec4()
    spin = float(0.0)
    angle = float(0.0)
    for i in range(4):
        spin += joint_qd[wheel_dof[e, i]]
        angle += joint_q[wheel_q[e, i]]
    v.spin = 0.25 * spin
    v.spin_angle = 0.25 * angle
    v.steer = ctl_steer[e]
    v.integ = 0.0
    v.load = wp.vec4()
    K.store_vars(out, e, v)


class NewtonSimulator(Simulator):
    """vwarp's :class:`~vwarp.vehicle.Simulator` interface on the Newton multibody reference (see the module docstring).

    Args:
        model: the vwarp :class:`~vwarp.vehicle.Model` (vehicle parameters, terrain set, env count,
            device). Its terrain is handed to Newton at ``level``.
        level: the terrain level index of every env (the env's ``fixed_level``); required.
        differentiable: must be False (no gradients through Newton here).
        solver: Newton solver, one of :data:`vwarp.newton_ref.SOLVERS` (default ``"mujoco"``, the only
            one validated on rugged levels).
        **newton_kwargs: further :class:`~vwarp.newton_ref.vehicle.NewtonVehicleSim` arguments
            (``friction``, ``hfield_cell`` (m), ``wheel_shape``, ``use_graph``, ``solver_kwargs``, ...).

    Attributes:
        newton: the :class:`~vwarp.newton_ref.vehicle.NewtonVehicleSim` (its getters give host arrays).
        level: the terrain level of every env.
    """

    def __init__(self, model: Model, level: int | None = None, differentiable: bool = False, solver: str = "mujoco", **newton_kwargs):
        if differentiable or model.requires_grad:
            raise ValueError("the newton backend is not differentiable: use backend='vwarp' for wp.Tape gradients")
        if level is None:
            raise ValueError(
                "the newton backend needs one fixed terrain level for every env (TerrainNavEnv(..., fixed_level=L)): each Newton "
                "world carries its level as a heightfield built once, so a curriculum that changes levels per episode cannot run on it"
            )
        lv = int(level)
        if lv != level or not 0 <= lv < model.terrain.num_levels:
            raise ValueError(f"level must be an integer in [0, {model.terrain.num_levels - 1}], got {level!r}")
        for k in ("device", "num_envs", "level", "terrain", "params"):
            if k in newton_kwargs:
                raise ValueError(f"{k!r} is taken from the vwarp model; do not pass it to the newton backend")
        _require_newton(solver)
        super().__init__(model)
        from .vehicle import NewtonVehicleSim  # noqa: PLC0415

        # the terrain's friction: Newton takes one coefficient for the ground (a map would be silently ignored)
        fr = np.asarray(model.terrain.friction_map)
        if fr.max() - fr.min() > 1e-6:
            raise ValueError("the newton backend takes one friction coefficient for the whole terrain: this terrain has a friction map")
        friction = round(float(fr.flat[0]), 6)  # float32 storage: 0.9 back as 0.9
        if "friction" in newton_kwargs and abs(float(newton_kwargs["friction"]) - friction) > 1e-6:
            raise ValueError(f"friction={newton_kwargs['friction']} disagrees with the terrain's friction {friction:g}")
        newton_kwargs["friction"] = friction
        self.level = lv
        self._level_weight = float(model.terrain.level_weight(lv))
        self.newton = NewtonVehicleSim(model.params, model.terrain, model.num_envs, device=model.device, level=lv, solver=solver, **newton_kwargs)
        ns = self.newton
        dev = model.device
        self._wheel_q = wp.array(ns._wheel_q, dtype=int, device=dev)
        self._com = wp.vec3(*ns.geom.chassis_com)
        self._no_mask = wp.zeros(1, dtype=wp.bool, device=dev)

    @property
    def solver_name(self) -> str:
        """The Newton solver in use."""
        return self.newton.solver_name

    def _copy_out(self, state: State, mask: wp.array | None = None) -> None:
        """Newton's current state -> ``state`` (all envs, or those with ``mask[e]``), one kernel launch."""
        ns = self.newton
        s = ns.states[0]
        idx = ns._idx
        wp.launch(
            newton_to_vwarp_state_kernel,
            self.model.num_envs,
            inputs=[
                s.body_q, s.body_qd, s.joint_q, s.joint_qd, idx["chassis"], idx["susp_q"], idx["susp_dof"], self._wheel_q, idx["wheel_dof"],
                ns.ctl_steer, self._com, mask if mask is not None else self._no_mask, 0 if mask is None else 1,
            ],
            outputs=[state.arrays],
            device=self.model.device,
        )

    def _check_levels(self, ids: np.ndarray) -> None:
        w = self.model.level_weight.numpy()[ids]
        if ids.size and not np.allclose(w, self._level_weight, atol=1e-6):
            bad = ids[~np.isclose(w, self._level_weight, atol=1e-6)]
            raise ValueError(
                f"the newton backend was built on level {self.level} (weight {self._level_weight:.4f}) but env(s) {bad[:10].tolist()} are on "
                f"weight(s) {np.unique(w[~np.isclose(w, self._level_weight, atol=1e-6)])[:5].tolist()}: per-episode levels need backend='vwarp'"
            )

    def _check_scales(self, ids: np.ndarray) -> None:
        """Refuse domain-randomisation scales other than 1 on envs ``ids``: Newton's model does not apply them."""
        for name in DR_SCALES:
            v = getattr(self.model, name).numpy()[ids]
            off = ~np.isclose(v, 1.0, rtol=0.0, atol=1e-6)
            if off.any():
                raise ValueError(
                    f"the newton backend does not apply the model's {name} (env(s) {ids[off][:10].tolist()} have "
                    f"{np.unique(v[off])[:5].tolist()}): its vehicle is built from the preset's parameters alone; use backend='vwarp' for domain randomisation"
                )

    def reset(self, state: State, env_ids, poses, drop: float = 0.0) -> None:
        """Place envs ``env_ids`` at ``poses`` (rows ``(x, y, yaw)``: m, m, rad) at rest on the Newton terrain, ``drop`` m higher.

        ``env_ids`` / ``poses`` may be numpy or Warp arrays (read back to the host). Writes those envs into ``state``.
        """
        ids = (env_ids.numpy() if isinstance(env_ids, wp.array) else np.asarray(env_ids)).astype(np.int64).reshape(-1)
        ps = poses.numpy() if isinstance(poses, wp.array) else np.asarray(poses, dtype=np.float32)
        ps = np.asarray(ps, dtype=np.float64).reshape(-1, 3)
        if ids.shape[0] != ps.shape[0]:
            raise ValueError(f"{ids.shape[0]} env ids but {ps.shape[0]} poses")
        if ids.size == 0:
            return
        self._check_levels(ids)
        self._check_scales(ids)
        self.newton.reset(ids, ps, drop=float(drop))
        mask = np.zeros(self.model.num_envs, dtype=bool)
        mask[ids] = True
        self._copy_out(state, wp.array(mask, dtype=wp.bool, device=self.model.device))

    def reset_masked(self, state: State, mask: wp.array, poses: wp.array, drop: float = 0.0) -> None:
        """Place every env ``e`` with ``mask[e]`` at ``poses[e]`` (vec3 ``(x, y, yaw)``), others untouched.

        Unlike vwarp's, this reads ``mask`` (and, when any is set, ``poses``) back to the host.
        """
        ids = np.flatnonzero(mask.numpy())
        if ids.size == 0:
            return
        self._check_levels(ids)
        self._check_scales(ids)
        self.newton.reset(ids, poses.numpy()[ids].astype(np.float64), drop=float(drop))
        self._copy_out(state, mask)

    def step(self, state_in: State, state_out: State, control: Control) -> None:
        """One control step (``params.control_dt``) of every env on Newton with ``control``'s speed (m/s) and steering (rad).

        ``state_in`` is not read (Newton keeps its own state); ``state_out`` receives the new state.
        """
        if state_in is state_out:
            raise ValueError("state_in and state_out must be different State objects (double buffering)")
        self.newton.step(control.speed, control.steer)
        self._copy_out(state_out)

    def sync_state(self, state: State) -> None:
        """Write Newton's current state of every env into ``state``."""
        self._copy_out(state)
