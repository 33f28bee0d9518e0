"""The Newton multibody reference (vwarp.newton_ref) on the CPU: heightfield convention, settling,
straight driving, and agreement with vwarp's own simulator on flat ground (speed and turn radius);
the env's newton backend (TerrainNavEnv(backend="newton")): observations, state copy, a scripted
straight drive with its progress reward, masked resets, and the refusal of bad backend input.

Newton on the CPU is slow (about 10 ms per vehicle per 0.1 s control step), so the scenarios are
short and share one two-world Newton model; skipped when newton or mujoco-warp is not installed.
"""

import math

import numpy as np
import pytest

newton = pytest.importorskip("newton")
pytest.importorskip("mujoco_warp")

from vwarp.newton_ref import NewtonVehicleSim, heightfield_from_map  # noqa: E402
from vwarp.terrain import ElevationMap, flat  # noqa: E402
from vwarp.validate import Rig, _fit_circle, check_turn_radius  # noqa: E402
from vwarp.vehicle import vehicle_preset  # noqa: E402

P = vehicle_preset("v4w")
SPEED = 0.6 * P.max_speed
TURN_SPEED = 0.25 * P.max_speed
TURN_STEER = 0.6 * P.max_steer
SETTLE, DRIVE, TURN_WARMUP, TURN_ARC = 10, 40, 20, 100  # control steps of 0.1 s
STRAIGHT_START = (-8 * P.wheelbase, -4 * P.wheelbase, 0.0)
TURN_START = (0.0, 0.0, 0.0)


def _flat_map():
    L = 24 * P.wheelbase
    return flat(L, L, 121, 121)


def _rear_axle(pos, quat):
    x, y, z, w = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    rear = -0.5 * P.wheelbase - P.cg_x
    return pos[..., 0] + rear * (1 - 2 * (y * y + z * z)), pos[..., 1] + rear * 2 * (x * y + w * z)


@pytest.fixture(scope="module")
def newton_run():
    """Env 0 settles then drives straight; env 1 settles then turns. Returns the recorded series."""
    sim = NewtonVehicleSim(P, _flat_map(), 2, "cpu")
    sim.reset([0, 1], [STRAIGHT_START, TURN_START])
    out = dict(settle_pos=[], settle_rpy=[], v=[], pos=[], quat=[])
    for _ in range(SETTLE):
        sim.step(0.0, 0.0)
    out["settled"] = dict(pos=sim.position(), rpy=sim.rpy(), vel=sim.body_velocity(), susp=sim.suspension())
    for _ in range(max(DRIVE, TURN_WARMUP + TURN_ARC)):
        sim.step([SPEED, TURN_SPEED], [0.0, TURN_STEER])
        out["v"].append(sim.body_velocity())
        out["pos"].append(sim.position())
        out["quat"].append(sim.quaternion())
    for k in ("v", "pos", "quat"):
        out[k] = np.array(out[k])
    out["sim"] = sim
    return out


def test_both_backends_start_a_car_at_one_height(newton_run):
    """Newton's reset lifts the car by vwarp's rule (the unloaded tyre clears the ground): the same start pose as vwarp's
    reset (before: 4 mm lower for the v4w, 20 mm for the hmmwv, so every cross-check began with that error)."""
    from vwarp.terrain import TerrainSet
    from vwarp.vehicle import Model, Simulator

    m = _flat_map()
    model = Model(P, TerrainSet.from_maps(m, m, 2, device="cpu"), 1, device="cpu")
    s = model.state()
    Simulator(model).reset(s, [0], [STRAIGHT_START])
    pos, quat, comp = newton_run["sim"].rest_pose(0, *STRAIGHT_START)
    np.testing.assert_allclose(pos, s.pos.numpy()[0], atol=1e-6)
    np.testing.assert_allclose(comp, s.susp.numpy()[0], atol=1e-6)


@pytest.mark.parametrize("preset", ["v4w", "hmmwv"])
def test_the_articulation_has_vwarps_inertia(preset):
    """Chassis + unsprung point masses + the wheels' and upright links' own inertias = vwarp's tensor about the CG
    (before, the bodies' own inertias came on top: +2 % roll inertia for the v4w)."""
    from vwarp.newton_ref.vehicle import UPRIGHT_RADIUS_FACTOR, vehicle_geometry
    from vwarp.vehicle.params import point_inertia

    p = vehicle_preset(preset)
    d, g = p.derived(), vehicle_geometry(p)
    total = g.chassis_inertia + point_inertia(g.chassis_mass, g.chassis_com)
    for x, y, _ in d["mounts"]:
        total = total + point_inertia(p.unsprung_mass, [x, y, d["z_wheel_rest"]]) + np.diag(g.wheel_inertia)
        total = total + 0.4 * g.upright_mass * (UPRIGHT_RADIUS_FACTOR * g.wheel_radius) ** 2 * np.eye(3)
    np.testing.assert_allclose(total, d["inertia"], rtol=1e-9, atol=1e-12 * np.abs(d["inertia"]).max())


def test_heightfield_index_convention():
    """vwarp heights[i, j] (axis 0 = +x) land on Newton's data[row = j, col = i] (columns along +x)."""
    nx, ny = 7, 4
    h = np.arange(nx * ny, dtype=np.float32).reshape(nx, ny) * 0.01
    m = ElevationMap(h, 3.0, 1.5)
    hf = heightfield_from_map(m)
    assert (hf.nrow, hf.ncol) == (ny, nx)
    assert hf.hx == pytest.approx(1.5) and hf.hy == pytest.approx(0.75)
    z = hf.min_z + np.asarray(hf.data) * (hf.max_z - hf.min_z)
    np.testing.assert_allclose(z, h.T, atol=1e-6)
    # a flat map keeps its height (Newton puts uniform data at min_z)
    hf0 = heightfield_from_map(flat(2.0, 2.0, 5, 5, height=0.3))
    assert hf0.min_z == pytest.approx(0.3)
    assert np.all(np.asarray(hf0.data) == 0.0)


def test_newton_car_settles_on_flat_ground(newton_run):
    s = newton_run["settled"]
    sag = P.susp_sag_fraction * P.susp_travel
    # CG at the static ride height (vwarp's tyre deflection is built into the wheel radius)
    assert abs(s["pos"][0, 2] - P.cg_height) < 2e-3, s["pos"]
    np.testing.assert_allclose(s["susp"][0], sag, rtol=0.10)
    assert np.linalg.norm(s["vel"][0]) < 5e-3
    assert np.degrees(np.abs(s["rpy"][0, :2])).max() < 0.5


def test_newton_car_drives_straight_at_commanded_speed(newton_run):
    v = newton_run["v"][:DRIVE, 0]
    pos = newton_run["pos"][:DRIVE, 0]
    v_end = float(v[-10:, 0].mean())  # mean forward speed over the last second
    assert abs(v_end - SPEED) / SPEED < 0.10, v_end
    travelled = pos[-1, 0] - STRAIGHT_START[0]
    assert travelled > 0.7 * SPEED * DRIVE * P.control_dt
    assert abs(pos[-1, 1] - STRAIGHT_START[1]) < 0.02 * travelled
    assert abs(float(np.mean(v[-10:, 1]))) < 0.05 * SPEED


def _vwarp_run():
    rig = Rig(P, _flat_map(), None, 2, "cpu")
    rig.reset([STRAIGHT_START, TURN_START])
    rig.command(0.0)
    rig.step(SETTLE)
    v, pos, quat = [], [], []
    rig.command([SPEED, TURN_SPEED], [0.0, TURN_STEER])
    for _ in range(max(DRIVE, TURN_WARMUP + TURN_ARC)):
        rig.step()
        v.append(rig.sim.euler(rig.s0)[1].numpy().copy())
        pos.append(rig.get("pos").copy())
        quat.append(rig.get("rot").copy())
    return np.array(v), np.array(pos), np.array(quat)


def test_backends_agree_on_speed_and_turn_radius(newton_run, device):
    v_a, pos_a, quat_a = _vwarp_run()
    v_b, pos_b, quat_b = newton_run["v"], newton_run["pos"], newton_run["quat"]
    # speed tracking: mean forward speed over the last second of the straight drive
    sa, sb = float(v_a[DRIVE - 10 : DRIVE, 0, 0].mean()), float(v_b[DRIVE - 10 : DRIVE, 0, 0].mean())
    assert abs(sb - sa) / sa < 0.10, (sa, sb)
    # turn radius: circle through the rear-axle path over the arc after the warm-up
    arc = slice(TURN_WARMUP, TURN_WARMUP + TURN_ARC)
    ra = _fit_circle(*_rear_axle(pos_a[arc, 1], quat_a[arc, 1]))
    rb = _fit_circle(*_rear_axle(pos_b[arc, 1], quat_b[arc, 1]))
    assert abs(rb - ra) / ra < 0.10, (ra, rb)
    # ... and vwarp's radius is the one its own validation accepts
    R = P.wheelbase / math.tan(TURN_STEER)
    assert abs(ra - R) / R < 0.10
    assert check_turn_radius(P, device).passed


# ------------------------------------------------------------------ the env's newton backend (TerrainNavEnv(backend="newton"))
import subprocess  # noqa: E402
import sys  # noqa: E402

import torch  # noqa: E402
import warp as wp  # noqa: E402

from vwarp.env.nav_env import BACKENDS, TerrainNavEnv  # noqa: E402
from vwarp.env.task import task_config  # noqa: E402
from vwarp.evaluate import EvaluateError, parse_args, run_evaluation  # noqa: E402
from vwarp.newton_ref.backend import NewtonSimulator  # noqa: E402
from vwarp.terrain import TerrainSet  # noqa: E402
from vwarp.vehicle import Model  # noqa: E402

ENV_STEPS = 12  # control steps of the scripted drive through the env
ENV_SPEEDS = (0.6, 0.3)  # speed actions of the two envs (x max_speed = 1 m/s for the v4w)
# straight course on flat ground: start (-1.2, 0, yaw 0), goal (1.2, 0)
COURSE = task_config("v4w", start_heading_noise=0.0, course_half_width=0.0)


def _flat_course_terrain():
    m = flat(3.2, 1.4, 33, 15)
    return TerrainSet.from_maps(m, m, num_levels=2, device="cpu")


@pytest.fixture(scope="module")
def newton_env_run():
    """A two-env TerrainNavEnv on Newton drives straight at two speeds; per step: host positions, rewards, observations."""
    env = TerrainNavEnv(2, "v4w", terrain=_flat_course_terrain(), device="cpu", task=COURSE, fixed_level=1, backend="newton", reward_scale=0.01)
    out = dict(env=env, obs0=env.get_observations().to_dict(), pos=[wp.to_torch(env.state.pos).clone()], reward=[], obs=[], dist=[], rpy=[], speed=[])
    actions = torch.tensor([[0.0, s] for s in ENV_SPEEDS])
    for _ in range(ENV_STEPS):
        obs, r, done, _ = env.step(actions)
        assert not bool(done.any())
        out["pos"].append(wp.to_torch(env.state.pos).clone())
        out["reward"].append(r.clone())
        out["obs"].append(obs["policy"].clone())
        out["dist"].append(env.dist.clone())
        out["rpy"].append(env.rpy.clone())
        out["speed"].append(env.speed_obs.clone())
    for k in ("pos", "reward", "obs", "dist", "rpy", "speed"):
        out[k] = torch.stack(out[k]).numpy()
    return out


def test_newton_env_observations_finite_and_shaped_as_vwarp(newton_env_run):
    ref = TerrainNavEnv(2, "v4w", terrain=_flat_course_terrain(), device="cpu", task=COURSE, fixed_level=1, reward_scale=0.01)
    a, b = ref.get_observations().to_dict(), newton_env_run["obs0"]
    assert set(a) == set(b) == {"policy", "privileged", "relief", "patch"}
    for k in a:
        assert tuple(a[k].shape) == tuple(b[k].shape), k
        assert torch.isfinite(b[k]).all(), k
    assert np.isfinite(newton_env_run["obs"]).all() and np.isfinite(newton_env_run["reward"]).all()
    env = newton_env_run["env"]
    assert env.backend == "newton" and isinstance(env.sim, NewtonSimulator)
    # both backends place the car at the same start (x, y, yaw), CG at about the ride height
    np.testing.assert_allclose(newton_env_run["pos"][0][:, :2], wp.to_torch(ref.state.pos)[:, :2].numpy(), atol=1e-5)
    assert np.abs(newton_env_run["pos"][0][:, 2] - P.cg_height).max() < 0.015


def test_newton_env_state_matches_newton_model(newton_env_run):
    """The vwarp State the task kernels read is Newton's chassis state (pose, CG velocity, suspension, wheels, steering)."""
    env = newton_env_run["env"]
    ns = env.sim.newton
    s = env.state.numpy()
    np.testing.assert_allclose(s["pos"], ns.position(), atol=1e-6)
    np.testing.assert_allclose(s["rot"], ns.quaternion(), atol=1e-6)
    body_v = np.array([_rotate_inv(q, v) for q, v in zip(s["rot"], s["vel"])])
    np.testing.assert_allclose(body_v, ns.body_velocity(), atol=1e-5)
    np.testing.assert_allclose(s["omega"], ns.angular_velocity(), atol=1e-6)
    np.testing.assert_allclose(s["susp"], ns.suspension(), atol=1e-6)
    np.testing.assert_allclose(s["spin"], ns.wheel_speed().mean(axis=1), atol=1e-4)
    assert np.all(s["spin"] > 0)  # rolling forward
    assert np.all(s["load"] == 0) and np.all(s["integ"] == 0)


def _rotate_inv(q, v):
    x, y, z, w = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return R.T @ v


def test_newton_env_straight_drive_speed_and_progress_reward(newton_env_run):
    env = newton_env_run["env"]
    pos, dist = newton_env_run["pos"], newton_env_run["dist"]
    goals = env.goals.numpy()
    dt = P.control_dt
    for e, a in enumerate(ENV_SPEEDS):
        v_cmd = a * P.max_speed
        # towards the goal at about the commanded speed (mean over the last half of the drive)
        k0 = ENV_STEPS // 2
        v = (pos[-1, e, 0] - pos[k0, e, 0]) / ((ENV_STEPS - k0) * dt)
        assert abs(v - v_cmd) / v_cmd < 0.12, (e, v, v_cmd)
        d = np.linalg.norm(goals[e] - pos[:, e, :2], axis=1)
        assert np.all(np.diff(d[k0:]) < -0.5 * v_cmd * dt)  # the goal distance falls every step
        assert abs(pos[-1, e, 1]) < 0.02 * (pos[-1, e, 0] - pos[0, e, 0])
        np.testing.assert_allclose(newton_env_run["speed"][-1, e], v_cmd / P.max_speed, rtol=0.12)
        # the env's distance is the measured one, and the reward is the paper's closed form of it
        np.testing.assert_allclose(dist[:, e], d[1:], atol=1e-5)
        rw = COURSE.reward
        assert np.abs(newton_env_run["rpy"][:, e, :2]).max() < rw.rollover_threshold  # no rollover term on flat ground
        dd = d[:-1] - d[1:]
        expected = 0.01 * (rw.progress_weight * dd - rw.stuck_penalty * (dd < rw.stuck_distance))
        np.testing.assert_allclose(newton_env_run["reward"][:, e], expected, atol=1e-4)
    # the progress term: summed rewards = scale * w1 * distance covered (no stuck steps once rolling)
    assert np.all(newton_env_run["reward"][2:] > 0)


def test_newton_backend_masked_reset_places_only_masked_envs(newton_env_run):
    env = newton_env_run["env"]
    before = env.state.numpy()
    mask = wp.array([False, True], dtype=wp.bool, device="cpu")
    poses = wp.array(np.array([[0.0, 0.0, 0.0], [0.5, 0.1, 0.3]], dtype=np.float32), dtype=wp.vec3, device="cpu")
    env.sim.reset_masked(env.state, mask, poses)
    after = env.state.numpy()
    np.testing.assert_array_equal(after["pos"][0], before["pos"][0])
    np.testing.assert_allclose(after["pos"][1][:2], [0.5, 0.1], atol=1e-6)
    assert np.linalg.norm(after["vel"][1]) < 1e-6 and after["spin"][1] == 0.0
    np.testing.assert_allclose(env.sim.newton.rpy()[1, 2], 0.3, atol=1e-5)
    # a reset on another level than the one Newton was built on is refused
    env.model.level_weight.assign(np.array([1.0, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match="level"):
        env.sim.reset_masked(env.state, mask, poses)
    env.model.level_weight.assign(np.ones(2, dtype=np.float32))
    # domain-randomisation scales are not applied by Newton: refused, not silently ignored
    env.model.friction_scale.assign(np.array([1.0, 0.7], dtype=np.float32))
    with pytest.raises(ValueError, match="friction_scale"):
        env.sim.reset_masked(env.state, mask, poses)
    env.sim.reset_masked(env.state, wp.array([True, False], dtype=wp.bool, device="cpu"), poses)  # env 0 keeps scale 1: allowed
    env.model.friction_scale.assign(np.ones(2, dtype=np.float32))


def test_backend_switch_refuses_bad_input(monkeypatch):
    ts = _flat_course_terrain()
    from vwarp import evaluate

    assert BACKENDS == ("vwarp", "newton") == evaluate.BACKENDS  # evaluate keeps its own copy (no torch import)
    with pytest.raises(ValueError, match="unknown backend 'bullet'"):
        TerrainNavEnv(1, "v4w", terrain=ts, encoder=False, fixed_level=1, backend="bullet")
    with pytest.raises(ValueError, match="fixed_level"):
        TerrainNavEnv(1, "v4w", terrain=ts, encoder=False, backend="newton")
    with pytest.raises(ValueError, match="backend_options"):
        TerrainNavEnv(1, "v4w", terrain=ts, encoder=False, fixed_level=1, backend_options={"solver": "xpbd"})
    with pytest.raises(ValueError, match="not differentiable"):
        NewtonSimulator(Model(P, ts, 1), level=1, differentiable=True)
    with pytest.raises(ValueError, match="not differentiable"):
        NewtonSimulator(Model(P, ts, 1, requires_grad=True), level=1)
    with pytest.raises(ValueError, match="taken from the vwarp model"):
        NewtonSimulator(Model(P, ts, 1), level=1, num_envs=3)
    # the terrain's friction goes to Newton (before: 0.9 whatever the terrain said); a map or another value is refused
    m = flat(3.2, 1.4, 33, 15)
    with pytest.raises(ValueError, match="friction map"):
        NewtonSimulator(Model(P, TerrainSet.from_maps(m, m, 2, device="cpu", friction=np.array([[0.3, 0.9], [0.9, 0.9]])), 1), level=1)
    slippery = TerrainSet.from_maps(m, m, 2, device="cpu", friction=0.3)
    with pytest.raises(ValueError, match="disagrees with the terrain's friction"):
        NewtonSimulator(Model(P, slippery, 1), level=1, friction=0.9)
    import vwarp.newton_ref.vehicle as newton_vehicle

    seen = {}

    class Stop(Exception):
        pass

    def capture(*args, **kwargs):
        seen.update(kwargs)
        raise Stop

    monkeypatch.setattr(newton_vehicle, "NewtonVehicleSim", capture)
    with pytest.raises(Stop):
        NewtonSimulator(Model(P, slippery, 1), level=1)
    assert seen["friction"] == pytest.approx(0.3)
    monkeypatch.undo()
    with pytest.raises(EvaluateError, match="unknown backend"):
        run_evaluation(planner="op", preset="v4w", trials=1, device="cpu", backend="bullet")
    with pytest.raises(SystemExit):
        parse_args(["--planner", "op", "--backend", "bullet"])
    assert parse_args(["--planner", "op", "--backend", "newton"]).backend == "newton"
    # without newton installed: a clear ImportError, not a NameError deep inside
    monkeypatch.setitem(sys.modules, "newton", None)
    with pytest.raises(ImportError, match="newton"):
        TerrainNavEnv(1, "v4w", terrain=ts, encoder=False, fixed_level=1, backend="newton")


def test_vwarp_backend_does_not_import_newton():
    code = (
        "import sys, warp as wp; wp.config.quiet = True\n"
        "from vwarp.env.nav_env import TerrainNavEnv\n"
        "from vwarp.terrain import TerrainSet, flat\n"
        "m = flat(3.2, 1.4, 33, 15)\n"
        "env = TerrainNavEnv(1, 'v4w', terrain=TerrainSet.from_maps(m, m, num_levels=2, device='cpu'), encoder=False, fixed_level=1)\n"
        "env.step(__import__('torch').zeros(1, 2))\n"
        "bad = [k for k in sys.modules if k.split('.')[0] in ('newton', 'mujoco_warp') or k.startswith('vwarp.newton_ref')]\n"
        "assert env.backend == 'vwarp' and not bad, bad\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.parametrize("preset", ["v4w", "hmmwv"])
def test_both_backends_start_a_car_alike_on_a_slope(preset):
    """On a plane sloping 20 deg along x and 15 deg along y, facing up, down and across it, Newton's rest pose (host
    code) is vwarp's reset: the plane's height under the CG (cg_x ahead of the wheels' centroid: the hmmwv's was
    0.13 m lower facing uphill than downhill) and the roll in the pitched frame."""
    from types import SimpleNamespace

    from vwarp.newton_ref.vehicle import vehicle_geometry
    from vwarp.terrain import TerrainSet, plane
    from vwarp.vehicle import Model, Simulator

    p = vehicle_preset(preset)
    L = 12 * p.wheelbase
    m = plane(L, L, 121, 121, slope_x=math.tan(math.radians(20.0)), slope_y=math.tan(math.radians(15.0)))
    poses = [[0.0, 0.0, 0.0], [0.0, 0.0, math.pi], [0.0, 0.0, 0.5 * math.pi]]
    model = Model(p, TerrainSet.from_maps(m, m, 2, device="cpu"), len(poses), device="cpu")
    s = model.state()
    Simulator(model).reset(s, np.arange(len(poses)), poses)
    host = SimpleNamespace(params=p, geom=vehicle_geometry(p), hmaps=[m])
    for k, pose in enumerate(poses):
        pos, quat, _ = NewtonVehicleSim.rest_pose(host, 0, *pose)
        # (to 1 % of the wheel radius: on a tilt the two models' static compressions differ a little, Newton's
        # springs carrying the sprung weight only: 0.6 mm for the v4w, 2 mm for the hmmwv)
        np.testing.assert_allclose(pos, s.pos.numpy()[k], atol=0.01 * p.wheel_radius)
        assert abs(abs(float(np.dot(quat, s.rot.numpy()[k]))) - 1.0) < 1e-6
