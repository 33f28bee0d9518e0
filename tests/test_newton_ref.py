"""The Newton multibody reference (vwarp.newton_ref) on the CPU: heightfield convention, settling,
straight driving, and agreement with vwarp's own simulator on flat ground (speed and turn radius).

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
    return out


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
