"""Physics validation of the vehicle simulator against closed-form expectations.

``python -m vwarp.validate [--preset v4w|hmmwv|all] [--json] [--device cpu]`` prints one row per check
(expected, measured, tolerance, pass) and exits non-zero if any check fails. ``--json`` prints a list
of objects with keys ``name``, ``expected``, ``measured``, ``tolerance``, ``passed`` (and ``detail``).

Each check builds its own small terrain (flat ground, planes, a step, a ridge, the rock levels) so
that the closed-form answer is known. The test suite runs the same checks on the CPU device.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field, replace

import numpy as np
import warp as wp

from .terrain import ElevationMap, TerrainSet, flat, named_terrain, plane
from .vehicle import GRAVITY, Model, Simulator, VehicleParams, vehicle_preset

MU = 0.9


@dataclass
class CheckResult:
    """Outcome of one validation check (units given in ``detail``)."""

    name: str
    expected: float
    measured: float
    tolerance: float
    passed: bool
    detail: str = ""

    def to_dict(self) -> dict:
        return dict(
            name=self.name,
            expected=float(self.expected),
            measured=float(self.measured),
            tolerance=float(self.tolerance),
            passed=bool(self.passed),
            detail=self.detail,
        )


class Rig:
    """A small harness: one simulator on a terrain set, double-buffered states, per-env levels."""

    def __init__(self, p: VehicleParams, flat_map: ElevationMap, rugged_map: ElevationMap | None, num_envs: int, device, weights=None, friction=MU):
        rugged_map = rugged_map if rugged_map is not None else flat_map
        self.terrain = TerrainSet.from_maps(flat_map, rugged_map, num_levels=2, device=device, friction=friction)
        self.model = Model(p, self.terrain, num_envs, device=device)
        if weights is not None:
            self.model.level_weight.assign(np.asarray(weights, dtype=np.float32))
        self.sim = Simulator(self.model)
        self.s0, self.s1 = self.model.state(), self.model.state()
        self.control = self.model.control()
        self.n = num_envs

    def reset(self, poses, drop=0.0):
        self.sim.reset(self.s0, np.arange(self.n), np.asarray(poses, dtype=np.float32).reshape(self.n, 3), drop=drop)

    def command(self, speed, steer=0.0):
        self.control.speed.assign(np.broadcast_to(np.asarray(speed, dtype=np.float32), (self.n,)).copy())
        self.control.steer.assign(np.broadcast_to(np.asarray(steer, dtype=np.float32), (self.n,)).copy())

    def step(self, k=1):
        for _ in range(k):
            self.sim.step(self.s0, self.s1, self.control)
            self.s0, self.s1 = self.s1, self.s0

    def get(self, name):
        return getattr(self.s0, name).numpy()

    def rpy(self):
        r, _ = self.sim.euler(self.s0)
        return r.numpy()


def _flat_map(p: VehicleParams, size_in_wheelbases=24.0, cells=241):
    L = size_in_wheelbases * p.wheelbase
    return flat(L, L, cells, cells)


def _steps(p: VehicleParams, seconds: float) -> int:
    return int(round(seconds / p.control_dt))


# --------------------------------------------------------------------------------------------- checks
def check_rest_sag(p: VehicleParams, device) -> CheckResult:
    """Static sag within 10 % of the per-wheel load / k; at rest |v| < 1 mm/s, no bounce above 1 mm."""
    rig = Rig(p, _flat_map(p), None, 1, device)
    rig.reset([[0, 0, 0]], drop=0.01 * p.wheel_radius)
    rig.command(0.0)
    zs = []
    for _ in range(_steps(p, 4.0)):
        rig.step()
        zs.append(rig.get("pos")[0, 2])
    d = p.derived()
    expected = d["wheel_loads"] / d["susp_k"]  # total spring compression
    measured = rig.get("susp")[0] + d["susp_preload"]
    rel = np.abs(measured - expected) / expected
    zs = np.array(zs)
    tail = zs[-_steps(p, 1.0):]
    speed = float(np.linalg.norm(rig.get("vel")[0]))
    bounce = float(tail.max() - tail.min())
    ok = bool(rel.max() < 0.10 and speed < 1e-3 and bounce < 1e-3)
    return CheckResult(
        "rest_sag", float(expected.mean()), float(measured.mean()), 0.10, ok,
        f"spring compression m (max rel. error {rel.max():.3f}); |v| at rest {speed * 1e3:.3f} mm/s; z range over last 1 s {bounce * 1e3:.3f} mm",
    )


def check_speed_tracking(p: VehicleParams, device) -> CheckResult:
    """On flat ground the forward speed settles within 5 % of the command."""
    rig = Rig(p, _flat_map(p, 60.0, 301), None, 1, device)
    rig.reset([[-25 * p.wheelbase, 0, 0]])
    target = 0.6 * p.max_speed
    rig.command(target)
    rig.step(_steps(p, 6.0))
    vs = []
    for _ in range(_steps(p, 1.0)):
        rig.step()
        vs.append(rig.sim.euler(rig.s0)[1].numpy()[0, 0])
    v = float(np.mean(vs))
    return CheckResult("speed_tracking", target, v, 0.05, abs(v - target) / target < 0.05, "m/s, mean forward speed over 6-7 s")


def _fit_circle(x, y):
    a = np.stack([x, y, np.ones_like(x)], 1)
    b = x * x + y * y
    c, *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = c[0] / 2, c[1] / 2
    return math.sqrt(c[2] + cx * cx + cy * cy)


def check_turn_radius(p: VehicleParams, device) -> CheckResult:
    """At low speed a steering angle d gives a rear-axle radius within 10 % of wheelbase / tan(d)."""
    rig = Rig(p, _flat_map(p, 24.0, 241), None, 1, device)
    rig.reset([[0, 0, 0]])
    d = 0.6 * p.max_steer
    rig.command(0.25 * p.max_speed, d)
    R = p.wheelbase / math.tan(d)
    circumference = 2 * math.pi * R
    seconds = 1.2 * circumference / (0.25 * p.max_speed)
    rig.step(_steps(p, 2.0))
    xs, ys = [], []
    rear = -0.5 * p.wheelbase - p.cg_x
    for _ in range(_steps(p, seconds)):
        rig.step()
        pos, rot = rig.get("pos")[0], rig.get("rot")[0]
        x, y, z, w = rot
        fwd = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z)])
        xs.append(pos[0] + rear * fwd[0])
        ys.append(pos[1] + rear * fwd[1])
    r = _fit_circle(np.array(xs), np.array(ys))
    return CheckResult("turn_radius", R, r, 0.10, abs(r - R) / R < 0.10, f"m, rear-axle circle at steer {math.degrees(d):.1f} deg")


def check_braking_distance(p: VehicleParams, device) -> CheckResult:
    """From speed v, a stop on mu = 0.9 takes at least v^2 / (2 mu g) and at most 1.3 times that."""
    fine = p.replace(control_dt=5 * p.substep)
    rig = Rig(fine, _flat_map(p, 60.0, 301), None, 1, device)
    rig.reset([[-25 * p.wheelbase, 0, 0]])
    rig.command(p.max_speed)
    rig.step(_steps(fine, 6.0))
    v0 = float(rig.sim.euler(rig.s0)[1].numpy()[0, 0])
    x0 = rig.get("pos")[0].copy()
    rig.command(0.0)
    dist = 0.0
    for _ in range(_steps(fine, 5.0)):
        rig.step()
        # stopping distance = furthest point reached (the tyres and suspension spring back a little)
        dist = max(dist, float(np.linalg.norm(rig.get("pos")[0, :2] - x0[:2])))
        if float(np.linalg.norm(rig.get("vel")[0])) < 1e-3:
            break
    lower = v0 * v0 / (2 * MU * GRAVITY)
    ratio = dist / lower
    return CheckResult(
        "braking_distance", lower, dist, 0.30, bool(1.0 <= ratio <= 1.3),
        f"m, from {v0:.3f} m/s; ratio to v^2/(2 mu g) = {ratio:.3f} (must lie in [1, 1.3])",
    )


def _slope_rig(p, angles_deg, axis, device, friction):
    """Envs on planes of the given slopes: I_N is the steepest plane, each env's level weight scales it."""
    L = 12 * p.wheelbase
    s_max = math.tan(math.radians(max(angles_deg)))
    slopes = np.tan(np.radians(angles_deg))
    steep = plane(L, L, 121, 121, slope_x=s_max if axis == "x" else 0.0, slope_y=s_max if axis == "y" else 0.0)
    rig = Rig(p, flat(L, L, 121, 121), steep, len(angles_deg), device, weights=slopes / s_max, friction=friction)
    return rig


def check_friction_slope(p: VehicleParams, device) -> CheckResult:
    """Braked on a plane (facing uphill) the car holds below atan(mu) - 2 deg and slides above atan(mu) + 2 deg."""
    crit = math.degrees(math.atan(MU))
    angles = [crit - 2.0, crit + 2.0]
    rig = _slope_rig(p, angles, "x", device, MU)
    rig.reset([[0, 0, 0]] * 2)
    rig.command(0.0)
    rig.step(_steps(p, 1.5))
    start = rig.get("pos").copy()
    rig.step(_steps(p, 2.0))
    moved = np.linalg.norm(rig.get("pos") - start, axis=1)
    hold, slide = float(moved[0]), float(moved[1])
    limit = 0.05 * p.wheelbase
    ok = bool(hold < limit and slide > 4 * limit)
    return CheckResult(
        "friction_slope", crit, crit if ok else float("nan"), 2.0, ok,
        f"deg, atan(mu); moved in 2 s: {hold * 1e3:.1f} mm at {angles[0]:.1f} deg (must be < {limit * 1e3:.0f}), {slide * 1e3:.0f} mm at {angles[1]:.1f} deg (must be > {4 * limit * 1e3:.0f})",
    )


def check_tip_over(p: VehicleParams, device) -> CheckResult:
    """On a side slope with high friction, the car tips within 10 % of atan((track / 2) / h_cg).

    A tilt table: the car rests on a plane whose side slope grows slowly (1 deg/s, quasi-static) from
    well below the expected angle; the tip-over angle is the slope at which the car rolls over.
    """
    expected = math.degrees(math.atan(0.5 * p.track / p.cg_height))
    top = 70.0
    start = expected - 15.0
    rig = _slope_rig(p, [top], "y", device, 3.0)
    s_max = math.tan(math.radians(top))

    def set_angle(a_deg):
        rig.model.level_weight.assign(np.array([math.tan(math.radians(a_deg)) / s_max], dtype=np.float32))

    set_angle(start)
    rig.reset(np.zeros((1, 3)))
    rig.command(0.0)
    rig.step(_steps(p, 2.0))
    rate = 1.0  # deg/s
    angle, measured = start, float("nan")
    while angle < top:
        angle += rate * p.control_dt
        set_angle(angle)
        rig.step()
        roll = math.degrees(abs(rig.rpy()[0, 0]))
        if roll > angle + 25.0:  # the body has rolled far past the slope: it is going over
            measured = angle - 0.5  # minus the time (~0.5 s) it takes to roll 25 deg past the slope
            break
    ok = bool(math.isfinite(measured) and abs(measured - expected) / expected < 0.10)
    return CheckResult("tip_over", expected, measured, 0.10, ok, "deg, side slope at which the car rolls over on a tilt table rising 1 deg/s (mu = 3)")


def _step_map(p: VehicleParams, height: float):
    L = 16 * p.wheelbase
    n = int(L / (0.1 * p.wheel_radius)) + 1
    n = min(n, 1201)
    xs = np.linspace(-L / 2, L / 2, n)
    h = np.where(xs[:, None] >= 0.0, height, 0.0) * np.ones((1, 9))
    return ElevationMap(h.astype(np.float32), L, L)


def check_step_climb(p: VehicleParams, device) -> CheckResult:
    """A step of 0.5 x wheel radius is climbed at low speed; a step of 2 x wheel radius is not: the front
    wheels reach its face and stay before it. The high step is driven at with the body's overhang trimmed to
    the wheels (body length wheelbase + 0.8 r), so that the wheels, not the bumper, meet the face."""
    r = p.wheel_radius
    results = []
    for height, car in ((0.5 * r, p), (2.0 * r, replace(p, body_length=min(p.body_length, p.wheelbase + 0.8 * r)))):
        step = _step_map(car, height)
        rig = Rig(car, flat(step.size_x, step.size_y, *step.shape), step, 1, device, weights=[1.0])
        rig.reset([[-1.5 * p.wheelbase, 0, 0]])
        rig.command(0.3 * p.max_speed)
        rig.step(_steps(p, 12.0))
        x = float(rig.get("pos")[0, 0])
        results.append((x - 0.5 * p.wheelbase - p.cg_x, x + 0.5 * p.wheelbase - p.cg_x))  # rear, front axle x (face at 0)
    rear_low = results[0][0]
    front_high = results[1][1]
    low_ok = bool(rear_low > 0.05 * p.wheelbase)
    high_ok = bool(-1.2 * r < front_high < 0.0)
    return CheckResult(
        "step_climb", 1.0, float(low_ok and high_ok), 0.0, low_ok and high_ok,
        f"rear axle x after 12 s: {rear_low:.3f} m on the 0.5 r step (must be past 0); front axle x {front_high:.3f} m at the 2 r step "
        f"(must lie in [-1.2 r, 0] = [{-1.2 * r:.3f}, 0]: at the face, not over it)",
    )


def check_high_centre(p: VehicleParams, device) -> CheckResult:
    """A ridge higher than the ground clearance, between the axles, leaves the car stuck on its belly: it moves less
    than 0.1 x wheelbase in 5 s at full throttle, and the underside's middle stays within 0.1 x ground clearance of
    the ridge top (the belly rests on it instead of sinking in while the wheels carry the car)."""
    L = 16 * p.wheelbase
    n = min(int(L / (0.1 * p.wheel_radius)) + 1, 1201)
    xs = np.linspace(-L / 2, L / 2, n)
    height = 1.0 * p.ground_clearance + p.susp_travel
    ridge = np.where(np.abs(xs) <= 0.12 * p.wheelbase, height, 0.0)[:, None] * np.ones((1, 9))
    ridge_map = ElevationMap(ridge.astype(np.float32), L, L)
    rig = Rig(p, flat(L, L, n, 9), ridge_map, 1, device, weights=[1.0])
    # lower the car onto the ridge: start level, belly above the ridge top
    rig.sim.reset(rig.s0, [0], np.array([[0.0, 0.0, 0.0]], dtype=np.float32), drop=0.0)
    pos = rig.get("pos")
    pos[0, 2] = height + (p.cg_height - p.ground_clearance) + 0.01 * p.wheel_radius
    rig.s0.pos.assign(pos)
    rig.command(p.max_speed)
    rig.step(_steps(p, 1.0))
    x0 = rig.get("pos")[0].copy()
    rig.step(_steps(p, 5.0))
    moved = float(np.linalg.norm(rig.get("pos")[0, :2] - x0[:2]))
    limit = 0.1 * p.wheelbase
    from .vehicle.hostmath import quat_rotate

    belly = rig.get("pos")[0] + quat_rotate(rig.get("rot")[0], np.array([0.0, 0.0, p.ground_clearance - p.cg_height]))
    sink = float(height - belly[2])
    sink_limit = 0.1 * p.ground_clearance
    ok = moved < limit and sink < sink_limit
    return CheckResult(
        "high_centre", 0.0, moved, limit, ok,
        f"m moved in 5 s at full throttle on a {height:.3f} m ridge (clearance {p.ground_clearance} m); the underside's middle "
        f"{1e3 * sink:.1f} mm below the ridge top (must be < {1e3 * sink_limit:.1f})",
    )


def check_no_nan(p: VehicleParams, device, steps: int = 10000, envs: int = 8, seed: int = 0) -> CheckResult:
    """Random actions on the hardest training level and the test terrain: every state finite, no wheel centre below ground by more than its radius."""
    from .vehicle import kernels as K

    rng = np.random.default_rng(seed)
    worst = np.inf
    bad = 0
    for name in ("train", "test"):
        ts = named_terrain(name, p.name if p.name in ("v4w", "hmmwv") else "v4w", device=device)
        model = Model(p, ts, envs, device=device)
        level = ts.num_levels - 1
        model.set_levels(np.full(envs, level))
        sim = Simulator(model)
        s0, s1, c = model.state(), model.state(), model.control()
        poses = np.stack([rng.uniform(-0.3, 0.3, envs) * ts.size_x, rng.uniform(-0.3, 0.3, envs) * ts.size_y, rng.uniform(-np.pi, np.pi, envs)], 1)
        sim.reset(s0, np.arange(envs), poses)
        min_clear = wp.full(envs, 1e9, dtype=float, device=model.device)
        nonfinite = wp.zeros(envs, dtype=int, device=model.device)
        speeds = rng.uniform(-1, 1, (steps, envs)).astype(np.float32) * p.max_speed
        steers = rng.uniform(-1, 1, (steps, envs)).astype(np.float32) * p.max_steer
        for k in range(steps):
            c.speed.assign(speeds[k])
            c.steer.assign(steers[k])
            sim.step(s0, s1, c)
            s0, s1 = s1, s0
            wp.launch(K.monitor_kernel, envs, inputs=[model.const, ts.data, model.arrays, s0.arrays, min_clear, nonfinite], device=model.device)
        worst = min(worst, float(min_clear.numpy().min()))
        bad += int(nonfinite.numpy().sum())
    # a wheel centre may dip at most one radius below the surface
    ok = bool(bad == 0 and worst >= -p.wheel_radius)
    return CheckResult(
        "no_nan", -p.wheel_radius, worst, 0.0, ok,
        f"m, lowest wheel-centre height above the ground over {steps} random control steps x {envs} envs on train level 99 and the test terrain ({bad} non-finite envs); must be >= -radius",
    )


def check_determinism(p: VehicleParams, device) -> CheckResult:
    """The same inputs give bit-identical states on the CPU device."""
    ts = named_terrain("train", p.name if p.name in ("v4w", "hmmwv") else "v4w", device=device)

    def run():
        model = Model(p, ts, 4, device=device)
        model.set_levels(np.array([20, 50, 80, 99]))
        sim = Simulator(model)
        s0, s1, c = model.state(), model.state(), model.control()
        sim.reset(s0, np.arange(4), np.array([[-0.2 * ts.size_x, 0, 0]] * 4))
        rng = np.random.default_rng(3)
        for _ in range(50):
            c.assign_random(rng, p)
            sim.step(s0, s1, c)
            s0, s1 = s1, s0
        return s0.numpy()

    a, b = run(), run()
    diff = sum(int(np.count_nonzero(a[k].view(np.uint32) != b[k].view(np.uint32))) for k in a)
    return CheckResult("determinism", 0.0, float(diff), 0.0, diff == 0, "number of differing state words (bitwise) after 50 random control steps")


def check_batch_independence(p: VehicleParams, device) -> CheckResult:
    """An env's trajectory does not change with the number of envs beside it."""
    ts = named_terrain("train", p.name if p.name in ("v4w", "hmmwv") else "v4w", device=device)
    rng = np.random.default_rng(5)
    acts = rng.uniform(-1, 1, (40, 64, 2)).astype(np.float32)

    def run(n):
        model = Model(p, ts, n, device=device)
        model.set_levels(np.full(n, 60))
        sim = Simulator(model)
        s0, s1, c = model.state(), model.state(), model.control()
        poses = np.zeros((n, 3))
        poses[:, 0] = np.linspace(-0.3, 0.3, n) * ts.size_x
        poses[0] = [-0.25 * ts.size_x, 0.0, 0.1]
        sim.reset(s0, np.arange(n), poses)
        for k in range(acts.shape[0]):
            c.speed.assign(acts[k, :n, 0] * p.max_speed)
            c.steer.assign(acts[k, :n, 1] * p.max_steer)
            sim.step(s0, s1, c)
            s0, s1 = s1, s0
        return s0.numpy()

    one, many = run(1), run(64)
    diff = max(float(np.max(np.abs(one[k][0].astype(np.float64) - many[k][0]))) for k in one)
    return CheckResult("batch_independence", 0.0, diff, 0.0, diff == 0.0, "largest difference of env 0's state alone vs beside 63 others")


def _ramp_map(p: VehicleParams):
    """A smooth ramp: exactly flat for x < 0, a parabolic transition over half a wheelbase, then slope 0.1."""
    L = 30 * p.wheelbase
    n = 601
    xs = np.linspace(-L / 2, L / 2, n)
    a = 0.5 * p.wheelbase
    h = 0.1 * np.where(xs < 0.0, 0.0, np.where(xs < a, xs * xs / (2 * a), xs - 0.5 * a))
    h = np.repeat(h[:, None], 9, axis=1)
    return ElevationMap(h.astype(np.float32), L, L)


def gradient_case(p: VehicleParams, device, speed_cmd=None, friction=None, weight=None, requires_grad=False):
    """The gradient scenario: 3 envs driving 1 s; returns (model, sim, control, initial state, number of control steps).

    env 0: moderate speed command on flat ground (d x / d speed command); env 1: full-throttle launch on
    slippery ground (friction scale 0.3), wheels spinning (d x / d friction scale); env 2: onto a smooth
    ramp at level weight 1 (d x / d level weight). The start poses do not depend on the perturbed inputs.
    """
    ramp = _ramp_map(p)
    ts = TerrainSet.from_maps(flat(ramp.size_x, ramp.size_y, *ramp.shape), ramp, 2, device=device, friction=MU)
    model = Model(p, ts, 3, device=device, requires_grad=requires_grad)
    sim = Simulator(model, differentiable=requires_grad)
    s0 = model.state()
    model.level_weight.assign(np.array([0.0, 0.0, 1.0], dtype=np.float32))
    # start with the front wheels just before the ramp
    x0 = -(0.5 * p.wheelbase - p.cg_x + 1.5 * p.wheel_radius)
    sim.reset(s0, np.arange(3), np.array([[x0, 0.0, 0.0]] * 3, dtype=np.float32))
    model.level_weight.assign(np.array([0.0, 0.0, 1.0 if weight is None else weight], dtype=np.float32))
    fr = np.array([1.0, 0.3, 1.0], dtype=np.float32)
    if friction is not None:
        fr[1] = friction
    model.friction_scale.assign(fr)
    c = model.control()
    sp = np.array([0.4, 1.0, 0.5], dtype=np.float32) * p.max_speed
    if speed_cmd is not None:
        sp[0] = speed_cmd
    c.speed.assign(sp)
    return model, sim, c, s0, _steps(p, 1.0)


def _x_after(p, device, **kw):
    model, sim, c, s0, n = gradient_case(p, device, **kw)
    s1 = model.state()
    for _ in range(n):
        sim.step(s0, s1, c)
        s0, s1 = s1, s0
    return s0.pos.numpy()[:, 0].astype(np.float64)


def tape_gradients(p: VehicleParams, device):
    """d(x after 1 s) of envs 0, 1, 2 w.r.t. speed command, friction scale and level weight through wp.Tape."""
    model, sim, c, s0, n = gradient_case(p, device, requires_grad=True)
    loss = wp.zeros(1, dtype=float, device=model.device, requires_grad=True)
    tape = wp.Tape()
    with tape:
        states = [s0]
        for _ in range(n):
            nxt = model.state()
            sim.step(states[-1], nxt, c)
            states.append(nxt)
        wp.launch(_sum_x_kernel, model.num_envs, inputs=[states[-1].pos, loss], device=model.device)
    tape.backward(loss)
    g_speed = float(c.speed.grad.numpy()[0])
    g_fric = float(model.friction_scale.grad.numpy()[1])
    g_weight = float(model.level_weight.grad.numpy()[2])
    tape.zero()
    return g_speed, g_fric, g_weight


@wp.kernel
def _sum_x_kernel(pos: wp.array(dtype=wp.vec3), loss: wp.array(dtype=float)):
    e = wp.tid()
    wp.atomic_add(loss, 0, pos[e][0])


def check_gradient(p: VehicleParams, device) -> CheckResult:
    """d(x after 1 s)/d(speed command), d/d(friction), d/d(level weight) agree with central differences within 5 %."""
    g_speed, g_fric, g_weight = tape_gradients(p, device)
    h_s = 0.02 * p.max_speed
    fd_speed = (_x_after(p, device, speed_cmd=0.4 * p.max_speed + h_s)[0] - _x_after(p, device, speed_cmd=0.4 * p.max_speed - h_s)[0]) / (2 * h_s)
    h_f = 0.01
    fd_fric = (_x_after(p, device, friction=0.3 + h_f)[1] - _x_after(p, device, friction=0.3 - h_f)[1]) / (2 * h_f)
    h_w = 0.05
    fd_weight = (_x_after(p, device, weight=1.0 + h_w)[2] - _x_after(p, device, weight=1.0 - h_w)[2]) / (2 * h_w)
    pairs = [(g_speed, fd_speed), (g_fric, fd_fric), (g_weight, fd_weight)]
    rel = [abs(a - b) / max(abs(b), 1e-9) for a, b in pairs]
    worst = int(np.argmax(rel))
    ok = bool(max(rel) < 0.05)
    return CheckResult(
        "gradient", pairs[worst][1], pairs[worst][0], 0.05, ok,
        "tape vs central difference: " + ", ".join(f"{n} {a:.4g} vs {b:.4g}" for n, (a, b) in zip(("d/dspeed [s]", "d/dfriction [m]", "d/dweight [m]"), pairs)),
    )


CHECKS = {
    "rest_sag": check_rest_sag,
    "speed_tracking": check_speed_tracking,
    "turn_radius": check_turn_radius,
    "braking_distance": check_braking_distance,
    "friction_slope": check_friction_slope,
    "tip_over": check_tip_over,
    "step_climb": check_step_climb,
    "high_centre": check_high_centre,
    "no_nan": check_no_nan,
    "determinism": check_determinism,
    "gradient": check_gradient,
    "batch_independence": check_batch_independence,
}


def run_checks(preset: str = "v4w", device="cpu", names=None) -> list[CheckResult]:
    """Run the named checks (all by default) for ``preset`` on ``device``; returns the results."""
    p = vehicle_preset(preset)
    names = list(CHECKS) if names is None else names
    unknown = set(names) - set(CHECKS)
    if unknown:
        raise ValueError(f"unknown check(s) {sorted(unknown)}; valid: {list(CHECKS)}")
    return [CHECKS[n](p, device) for n in names]


def format_table(preset: str, results: list[CheckResult]) -> str:
    """Human-readable table of results."""
    lines = [f"vwarp physics validation — preset {preset}", f"{'check':<20}{'expected':>12}{'measured':>12}{'tolerance':>11}  pass  detail"]
    for r in results:
        lines.append(f"{r.name:<20}{r.expected:>12.4g}{r.measured:>12.4g}{r.tolerance:>11.3g}  {'yes ' if r.passed else 'NO  '}  {r.detail}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vwarp.validate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="all", choices=["v4w", "hmmwv", "all"], help="vehicle preset (default: both)")
    ap.add_argument("--device", default="cpu", help="Warp device (default cpu, where the determinism check is specified; cuda:0 checks the GPU path)")
    ap.add_argument("--json", action="store_true", help="print a JSON list instead of the table")
    ap.add_argument("--checks", default=None, help="comma-separated subset of: " + ",".join(CHECKS))
    args = ap.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    wp.init()
    try:
        wp.get_device(args.device)
    except Exception:
        print(f"error: unknown or unavailable device {args.device!r} (Warp sees: {', '.join(str(d) for d in wp.get_devices())})", file=sys.stderr)
        return 2
    names = None
    if args.checks is not None:
        names = [n.strip() for n in args.checks.split(",") if n.strip()]
        if not names:
            print(f"error: --checks names no check; choose from {','.join(CHECKS)} (or leave it out for all)", file=sys.stderr)
            return 2
    presets = ["v4w", "hmmwv"] if args.preset == "all" else [args.preset]
    out, ok = [], True
    for pr in presets:
        try:
            res = run_checks(pr, args.device, names)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        ok &= all(r.passed for r in res)
        if args.json:
            out += [dict(preset=pr, **r.to_dict()) for r in res]
        else:
            print(format_table(pr, res))
            print()
    if args.json:
        print(json.dumps(out, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
