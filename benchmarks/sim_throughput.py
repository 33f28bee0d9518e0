"""Throughput of the vwarp vehicle simulator, and of native MuJoCo stepping a comparable car on one thread.

Usage::

    python benchmarks/sim_throughput.py [--device cpu|cuda] [--envs 1,64,1024,4096] [--preset v4w|hmmwv]
        [--steps N] [--min-time S] [--json] [--no-mujoco] [--no-graph] [--flops] [--profile] [--threads K]
        [--chassis-groups auto|on|off] [--spatial-order]

What is timed
-------------
*vwarp*: one env-step = one control step of ``params.control_dt`` (0.1 s) = ``params.num_substeps``
substeps in the fused forward kernel (``Simulator.step``, one ``wp.launch``). Every env count runs on the
named ``"train"`` terrain of the preset; each env gets a random level (0..99), a random start pose
(x, y within +-30 % of the map's extent, any heading) and a random constant command (speed and steering
uniform over their ranges; ``--vary-commands`` cycles through 16 preallocated command sets instead, one
per step, with no host-to-device copy). The envs are re-placed at fresh random poses every
``--reset-every`` control steps (default 10 = 1 s of simulated time) so that the cars stay on the rocks;
the re-placement (one ``reset`` launch from a preallocated pose array) and a device synchronisation run
*outside* the clock. Compilation and a warm-up step are excluded; every timed block ends with
``wp.synchronize_device``. Each env count runs at least ``--steps`` control steps and ``--min-time``
seconds. ``graph_env_steps_per_s`` replays the same ``--reset-every`` steps captured with
``wp.ScopedCapture`` (a CUDA graph on a GPU; Warp 1.19 also records and replays CPU graphs in C++).
On the CPU, Warp runs a kernel's threads one after another on the calling thread: vwarp CPU figures are
single-core. ``env_steps_per_cpu_s`` divides by the process's CPU time instead of wall time (the
shared development machine is often loaded by other work).

*MuJoCo*: native ``mujoco`` (PyPI) stepping the car of ``benchmarks/mujoco_car.py`` (box chassis,
four hinge wheels with velocity actuators on sprung slide joints, the preset's masses, inertia, wheel
size and substep, friction 0.9) on the preset's rugged train map at level 50 as an hfield, in a
single-threaded ``mj_step`` loop. The car is re-placed every second of simulated time outside the clock.
``mujoco_env_steps_per_s_per_core`` = physics steps/s / ``num_substeps``. A coarse variant (the same
map resampled to at most ``--mujoco-coarse`` vertices per side, like the 150 x 150 hfield of the
earlier measurement) is timed as well when it differs from the full map.

``ratio_vs_mujoco_per_core`` = vwarp env-steps at 1,024 envs (or the nearest env count run) over MuJoCo
env-steps on one core. On the CPU both run on one thread and the ratio is taken per CPU-second of the
process (``ratio_basis``), which stays right when other work shares the machine;
``wall_ratio_vs_mujoco_per_core`` is the same from wall-clock rates. On a GPU it compares the device's
wall-clock rate with one CPU core.

Output: a short table on stdout, or with ``--json`` one JSON object (all logging goes to stderr).
``--flops`` adds a hand count of FLOPs and bytes per env-step (an estimate, see :func:`flop_estimate`),
evaluated at the contact statistics of the states the benchmark visited; ``--profile`` adds a fit of
step time against env count (launch overhead vs per-env kernel time) and a micro-benchmark of one
terrain lookup.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import threading
import time
from pathlib import Path

import numpy as np
import warp as wp

wp.config.log_level = wp.LOG_WARNING  # keep stdout clean (before wp.init)

_HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(_HERE.parent))
sys.path.insert(0, str(_HERE))

from vwarp.terrain import ElevationMap, TerrainData, named_terrain, terrain_height_grad  # noqa: E402
from vwarp.vehicle import Model, Simulator, vehicle_preset  # noqa: E402
from vwarp.vehicle import kernels as K  # noqa: E402

NB = int(K.NUM_BODY_RAYS)  # chassis rays per vehicle


#: --chassis-groups -> Simulator(chassis_groups=...)
CHASSIS_GROUPS = {"auto": None, "on": True, "off": False}


def log(*a) -> None:
    print(*a, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------- vwarp
class Batch:
    """One Model with double-buffered states, pose pools and command pools."""

    def __init__(self, preset: str, ts, n: int, device, seed: int, vary_commands: bool, pose_sets: int = 4, chassis_groups: bool | None = None, spatial_order: bool = False):
        self.model = Model(preset, ts, n, device=device)
        p = self.model.params
        rng = np.random.default_rng(seed)
        self.model.set_levels(rng.integers(0, ts.num_levels, n))
        self.sim = Simulator(self.model, chassis_groups=chassis_groups, spatial_order=spatial_order)
        self.s0, self.s1 = self.model.state(), self.model.state()
        self.ids = wp.array(np.arange(n, dtype=np.int32), dtype=int, device=device)
        self.poses = []
        for _ in range(pose_sets):
            ps = np.stack([rng.uniform(-0.3, 0.3, n) * ts.size_x, rng.uniform(-0.3, 0.3, n) * ts.size_y, rng.uniform(-np.pi, np.pi, n)], 1)
            self.poses.append(wp.array(ps.astype(np.float32), dtype=wp.vec3, device=device))
        self.controls = []
        for _ in range(16 if vary_commands else 1):
            c = self.model.control()
            c.assign_random(rng, p)
            self.controls.append(c)
        self.k_reset = 0

    def reset(self) -> None:
        self.sim.reset(self.s0, self.ids, self.poses[self.k_reset % len(self.poses)])
        self.k_reset += 1

    def steps(self, count: int) -> None:
        """``count`` control steps starting from ``s0`` (ping-pong; the last state lands in s0 or s1)."""
        a, b = self.s0, self.s1
        for k in range(count):
            self.sim.step(a, b, self.controls[k % len(self.controls)])
            a, b = b, a


def time_vwarp(batches, device, reset_every: int, min_steps: int, min_time: float, graph: bool, stats_cb=None):
    """Env-steps/s of ``batches`` (one per thread) for plain launches and, if ``graph``, a captured graph."""
    dev = wp.get_device(device)
    n_total = sum(b.model.num_envs for b in batches)
    threaded = len(batches) > 1

    def run_all(fn):
        if not threaded:
            fn(batches[0])
            return
        ts = [threading.Thread(target=fn, args=(b,)) for b in batches]
        for t in ts:
            t.start()
        for t in ts:
            t.join()

    # warm-up (compiles the module on first use)
    run_all(lambda b: (b.reset(), b.steps(2)))
    wp.synchronize_device(dev)

    def measure(step_fn):
        steps = 0
        wall = 0.0
        cpu = 0.0
        while steps < min_steps or wall < min_time:
            run_all(lambda b: b.reset())
            wp.synchronize_device(dev)
            c0, t0 = time.process_time(), time.perf_counter()
            run_all(step_fn)
            wp.synchronize_device(dev)
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
            steps += reset_every
            if stats_cb is not None:
                stats_cb(batches)
        return steps, wall, cpu

    steps, wall, cpu = measure(lambda b: b.steps(reset_every))
    out = dict(envs=n_total, env_steps_per_s=n_total * steps / wall, timed_steps=steps, timed_s=round(wall, 4))
    if dev.is_cpu:
        out["env_steps_per_cpu_s"] = n_total * steps / max(cpu, 1e-9)
    if graph:
        graphs = {}
        for b in batches:
            with wp.ScopedCapture(device=dev) as cap:
                b.steps(reset_every)
            graphs[id(b)] = cap.graph
        gsteps, gwall, gcpu = measure(lambda b: wp.capture_launch(graphs[id(b)]))
        out["graph_env_steps_per_s"] = n_total * gsteps / gwall
        if dev.is_cpu:
            out["graph_env_steps_per_cpu_s"] = n_total * gsteps / max(gcpu, 1e-9)
    if threaded:
        out["threads"] = len(batches)
    return out


# --------------------------------------------------------------------------- contact statistics (for --flops)
@wp.func
def _ray_lookups(t: TerrainData, w: float, origin: wp.vec3, direction: wp.vec3, length: float):
    """Mirror of ``kernels.ray_cast_terrain``'s control flow: vec2(hit 0/1, number of height lookups)."""
    end = origin + direction * length
    g_end = end[2] - terrain_height_grad(t, w, end[0], end[1])[0]
    looks = float(1.0)
    hit = float(0.0)
    if g_end < 0.0:
        hit = 1.0
        looks = looks + 1.0
        g_prev = origin[2] - terrain_height_grad(t, w, origin[0], origin[1])[0]
        found = int(0)
        if g_prev <= 0.0:
            found = 1
        for k in range(1, 5):
            if found == 0:
                s = float(k) * 0.25
                p = origin + direction * (s * length)
                g = p[2] - terrain_height_grad(t, w, p[0], p[1])[0]
                looks = looks + 1.0
                if g <= 0.0:
                    found = 1
    return wp.vec2(hit, looks)


@wp.kernel(enable_backward=False)
def contact_stats_kernel(vc: K.VehicleConst, t: TerrainData, model: K.ModelArrays, st: K.StateArrays, out: wp.array2d(dtype=float)):
    """Per env at its current state: wheel rays hit, wheels in contact, body rays hit, height lookups in ray casts."""
    e = wp.tid()
    w = model.level_weight[e]
    pos = st.pos[e]
    rot = st.rot[e]
    ez = wp.quat_rotate(rot, wp.vec3(0.0, 0.0, 1.0))
    wheel_hits = float(0.0)
    wheels = float(0.0)
    looks = float(0.0)
    for i in range(4):
        delta = K.ackermann_angle(st.steer[e], i, vc.wheelbase, vc.track)
        fwd = wp.quat_rotate(rot, wp.vec3(wp.cos(delta), wp.sin(delta), 0.0))
        centre = pos + wp.quat_rotate(rot, vc.mounts[i] + wp.vec3(0.0, 0.0, st.susp[e][i]))
        any_hit = float(0.0)
        for k in range(7):
            cs = vc.wheel_rays[k]
            r = _ray_lookups(t, w, centre, -ez * cs[0] + fwd * cs[1], vc.wheel_radius)
            wheel_hits += r[0]
            any_hit = wp.max(any_hit, r[0])
            looks += r[1]
        wheels += any_hit
    body_hits = float(0.0)
    for k in range(K.NUM_BODY_RAYS):
        a = pos + wp.quat_rotate(rot, vc.body_ray_from[k])
        dl = vc.body_ray_dir[k]
        r = _ray_lookups(t, w, a, wp.quat_rotate(rot, wp.vec3(dl[0], dl[1], dl[2])), dl[3])
        body_hits += r[0]
        looks += r[1]
    out[e, 0] = wheel_hits
    out[e, 1] = wheels
    out[e, 2] = body_hits
    out[e, 3] = looks


class ContactStats:
    def __init__(self):
        self.sums = np.zeros(4)
        self.count = 0

    def __call__(self, batches):
        for b in batches:
            m = b.model
            out = wp.zeros((m.num_envs, 4), dtype=float, device=m.device)
            for s in (b.s0, b.s1):
                wp.launch(contact_stats_kernel, m.num_envs, inputs=[m.const, m.terrain.data, m.arrays, s.arrays, out], device=m.device)
                self.sums += out.numpy().sum(0)
                self.count += m.num_envs

    def mean(self) -> dict:
        s = self.sums / max(self.count, 1)
        return dict(wheel_rays_hit=float(s[0]), wheels_in_contact=float(s[1]), body_rays_hit=float(s[2]), ray_lookups=float(s[3]), samples=self.count)


# ------------------------------------------------------------------------------------------ FLOP estimate
# Hand counts from vwarp/vehicle/kernels.py and vwarp/terrain/device.py (float adds, muls, compares-free;
# a div, sqrt, exp, tan, atan, sin, cos, tanh each counted as one FLOP, listed separately as "special").
FLOP = dict(
    lookup=45,  # terrain_height_grad: 2 grid coords (4), 2 cells (2), 4 level mixes (4 each), bilinear h (13), gradient (12)
    friction=25,  # terrain_friction on its (2 x 2 by default) grid
    quat_rotate=36,  # Warp's quat_rotate / quat_rotate_inv
    ray_setup=7,  # end = origin + dir * len, g_end
    ray_march_iter=9,  # s, point on the ray, g
    ray_hit_extra=15,  # g_prev, interpolation of the crossing, depth and hit point
    normal=10,  # normalize(-hx, -hy, 1) after its lookup
    wheel_ray_dir=9,  # -ez * c + fwd * s
    wheel_hit=37,  # normal depth, rate, clipped spring-damper, sums of n*fn, p*fn, fn
    wheel_fixed=125,  # ackermann (front only, averaged), local mount, centre, r_arm, v_centre (+3 quat_rotate counted apart)
    tyre=236,  # contact frame, slip velocities, 2 relaxation updates, friction circle, forces and torques
    suspension=55,  # spring, preload, damper, anti-roll, stops, unsprung integration, strut force and torque (+1 quat_rotate)
    body_ray_fixed=18,  # segment, length, direction (+2 quat_rotate)
    body_hit=85,  # normal depth, velocity at the point, spring-damper, regularised Coulomb force, torque
    control=25,  # steering servo, PI speed loop, tanh (+2 quat_rotate for ez, ex)
    drivetrain=35,  # motor curve, drag brake, brake clamp, spin integration (+1 quat_rotate for ey)
    rigid_body=90,  # semi-implicit Euler of the 6-DoF body, quaternion update and normalisation (+3 quat_rotate)
)
STATE_BYTES = 4 * (3 + 4 + 3 + 3 + 4 * 4 + 4 + 4)  # VehicleVars: 37 floats = 148 B


def _flops_per_substep(wheel_rays_hit: float, wheels_in_contact: float, body_rays_hit: float, ray_lookups: float) -> float:
    """Hand-counted FLOPs of one substep of one vehicle (see :data:`FLOP`)."""
    F = FLOP
    q = F["quat_rotate"]
    nrays = 4 * 7 + NB
    hits = wheel_rays_hit + body_rays_hit
    return (
        F["control"] + 2 * q
        + F["drivetrain"] + q
        + F["rigid_body"] + 3 * q
        + 4 * (F["wheel_fixed"] + 3 * q + F["suspension"] + q)
        + 4 * 7 * F["wheel_ray_dir"]
        + NB * (F["body_ray_fixed"] + 2 * q)
        + nrays * F["ray_setup"]
        + ray_lookups * F["lookup"]
        + (ray_lookups - nrays - hits) * F["ray_march_iter"]  # lookups beyond each ray's end point and origin
        + hits * (F["ray_hit_extra"] + F["lookup"] + F["normal"])  # + the normal's own lookup
        + wheel_rays_hit * F["wheel_hit"]
        + wheels_in_contact * (F["tyre"] + F["friction"])
        + body_rays_hit * (F["body_hit"] + F["friction"])
    )


def flop_estimate(p, wheel_rays_hit: float, wheels_in_contact: float, body_rays_hit: float, ray_lookups: float) -> dict:
    """FLOPs and bytes per env-step (``p.num_substeps`` substeps) from the hand counts in :data:`FLOP`.

    The data-dependent part comes from the arguments (per substep and env): wheel rays that hit (of
    28), wheels in contact (of 4), body rays that hit (of ``NB``, 33) and height lookups made by the 61 rim and body ray
    casts (61 when nothing touches; a hit ray also looks up its origin and marches up to 4 points, then one more lookup
    for the normal; the 8 sidewall rays are not counted). It is an estimate: it counts source-level operations (no
    common-subexpression elimination by the compiler, no index arithmetic, no branches), good to maybe
    +-30 %.
    """
    flops = _flops_per_substep(wheel_rays_hit, wheels_in_contact, body_rays_hit, ray_lookups)
    hits = wheel_rays_hit + body_rays_hit
    lookups = ray_lookups + hits  # + one normal lookup per hit
    height_bytes = lookups * 8 * 4  # each bilinear lookup of a level reads 4 vertices of both base maps
    # constant arrays read per substep: wheel ray (cos, sin), body ray ends, mounts (twice); friction 2 x 2 grid per use
    const_bytes = 4 * 7 * 8 + NB * 24 + 4 * 12 * 2 + (wheels_in_contact + body_rays_hit) * 16
    n = p.num_substeps
    return dict(
        note="estimate: hand count of source-level float operations (div/sqrt/exp/trig = 1 FLOP each), +-30 %",
        flops_per_substep=round(flops),
        flops_per_env_step=round(flops * n),
        height_lookups_per_env_step=round(lookups * n),
        height_bytes_per_env_step=round(height_bytes * n),
        const_bytes_per_env_step=round(const_bytes * n),
        state_bytes_per_env_step=2 * STATE_BYTES + 4 * 4 + 2 * 4,  # load + store VehicleVars, model scales, command
        contact_stats_per_substep=dict(wheel_rays_hit=round(wheel_rays_hit, 2), wheels_in_contact=round(wheels_in_contact, 2),
                                       body_rays_hit=round(body_rays_hit, 2), ray_lookups=round(ray_lookups, 2)),
        bounds=dict(
            no_contact_flops_per_env_step=round(_flops_per_substep(0, 0, 0, 28 + NB) * n),
            no_contact_height_lookups_per_env_step=(28 + NB) * n,
            all_rays_hit_flops_per_env_step=round(_flops_per_substep(28, 4, NB, (28 + NB) * 6) * n),
            all_rays_hit_height_lookups_per_env_step=(28 + NB) * 7 * n,
        ),
    )


# ------------------------------------------------------------------------------------------ profiling aids
@wp.kernel(enable_backward=False)
def lookup_walk_kernel(t: TerrainData, w: wp.array(dtype=float), x0: wp.array(dtype=wp.vec2), count: int, step: float, out: wp.array(dtype=float)):
    """``count`` independent height+gradient lookups per thread at points a fraction of a cell apart (cache-resident, like a car's rays)."""
    e = wp.tid()
    p = x0[e]
    acc = wp.vec3(0.0, 0.0, 0.0)
    for k in range(count):
        f = float(k % 64)
        acc += terrain_height_grad(t, w[e], p[0] + step * 0.37 * f, p[1] + step * 0.11 * f)
    out[e] = acc[0] + acc[1] + acc[2]


@wp.kernel(enable_backward=False)
def ray_cost_kernel(vc: K.VehicleConst, t: TerrainData, model: K.ModelArrays, st: K.StateArrays, reps: int, out: wp.array(dtype=float)):
    """The 28 + ``NB`` rim and chassis ray casts of one substep (``kernels.ray_cast_terrain`` + ``surface_normal`` on hits, with the ray
    geometry), ``reps`` times per env at its current state: the contact-query part of a substep in isolation. Every
    chassis ray is cast alone (as on CUDA): on the CPU, whose fused kernel skips clear groups of them, this overstates the
    chassis rays' share."""
    e = wp.tid()
    w = model.level_weight[e]
    rot = st.rot[e]
    ez = wp.quat_rotate(rot, wp.vec3(0.0, 0.0, 1.0))
    acc = float(0.0)
    for r in range(reps):
        pos = st.pos[e] + wp.vec3(0.0, 0.0, 1.0e-7 * float(r % 7))
        for i in range(4):
            delta = K.ackermann_angle(st.steer[e], i, vc.wheelbase, vc.track)
            fwd = wp.quat_rotate(rot, wp.vec3(wp.cos(delta), wp.sin(delta), 0.0))
            centre = pos + wp.quat_rotate(rot, vc.mounts[i] + wp.vec3(0.0, 0.0, st.susp[e][i]))
            for k in range(7):
                cs = vc.wheel_rays[k]
                dirv = -ez * cs[0] + fwd * cs[1]
                hit = K.ray_cast_terrain(t, w, centre, dirv, vc.wheel_radius)
                if hit[0] > 0.0:
                    acc += wp.dot(K.surface_normal(t, w, hit[1], hit[2]), dirv) * hit[0]
        for k in range(K.NUM_BODY_RAYS):
            a = pos + wp.quat_rotate(rot, vc.body_ray_from[k])
            dl = vc.body_ray_dir[k]
            dirv = wp.quat_rotate(rot, wp.vec3(dl[0], dl[1], dl[2]))
            hit = K.ray_cast_terrain(t, w, a, dirv, dl[3])
            if hit[0] > 0.0:
                acc += wp.dot(K.surface_normal(t, w, hit[1], hit[2]), dirv) * hit[0]
    out[e] = acc


@wp.kernel(enable_backward=False)
def empty_kernel(out: wp.array(dtype=float)):
    e = wp.tid()
    out[e] = 0.0


def profile(ts, device, results, preset: str, batch=None) -> dict:
    """Launch overhead and per-env kernel time (least squares over env counts), and the cost of one terrain lookup."""
    dev = wp.get_device(device)
    # on the CPU the process's CPU time (robust against other load on a shared machine), on a GPU wall time
    clock = time.process_time if dev.is_cpu else time.perf_counter
    out = {"clock": "process CPU time" if dev.is_cpu else "wall"}
    key = "env_steps_per_cpu_s" if dev.is_cpu else "env_steps_per_s"
    pts = [(r["envs"], r["envs"] / r[key]) for r in results if "threads" not in r]
    if len(pts) >= 2:
        n = np.array([a for a, _ in pts], dtype=float)
        t = np.array([b for _, b in pts])
        A = np.stack([np.ones_like(n), n], 1)
        (a, b), *_ = np.linalg.lstsq(A / t[:, None], np.ones_like(t), rcond=None)  # relative least squares
        out["fit_fixed_s_per_step"] = float(a)
        out["fit_per_env_s_per_step"] = float(b)
        out["fit_env_steps_per_s_limit"] = float(1.0 / b)
    # empty launch
    z = wp.zeros(1, dtype=float, device=dev)
    wp.launch(empty_kernel, 1, inputs=[z], device=dev)
    wp.synchronize_device(dev)
    reps = 2000
    t0 = clock()
    for _ in range(reps):
        wp.launch(empty_kernel, 1, inputs=[z], device=dev)
    wp.synchronize_device(dev)
    out["empty_launch_s"] = (clock() - t0) / reps
    # terrain lookups
    n, count = (1024, 2000) if dev.is_cpu else (65536, 2000)
    rng = np.random.default_rng(1)
    x0 = np.stack([rng.uniform(-0.3, 0.3, n) * ts.size_x, rng.uniform(-0.3, 0.3, n) * ts.size_y], 1).astype(np.float32)
    x0d = wp.array(x0, dtype=wp.vec2, device=dev)
    wd = wp.array(ts.level_weight(rng.integers(0, ts.num_levels, n)).astype(np.float32), dtype=float, device=dev)
    o = wp.zeros(n, dtype=float, device=dev)
    cell = ts.flat_map.cell_x
    args = [ts.data, wd, x0d, count, float(cell), o]
    wp.launch(lookup_walk_kernel, n, inputs=args, device=dev)
    wp.synchronize_device(dev)
    t0 = clock()
    wp.launch(lookup_walk_kernel, n, inputs=args, device=dev)
    wp.synchronize_device(dev)
    out["terrain_lookup_s"] = (clock() - t0) / (n * count)
    if batch is not None:
        m = batch.model
        reps = 50 if dev.is_cpu else 500
        o = wp.zeros(m.num_envs, dtype=float, device=dev)
        tot, cnt = 0.0, 0
        for k in range(4):  # a few visited states: after re-placement and 0, 5, 10 control steps
            batch.reset()
            batch.steps(5 * k)
            wp.synchronize_device(dev)
            s = batch.s0 if (5 * k) % 2 == 0 else batch.s1
            args = [m.const, m.terrain.data, m.arrays, s.arrays, reps, o]
            wp.launch(ray_cost_kernel, m.num_envs, inputs=args, device=dev)
            wp.synchronize_device(dev)
            t0 = clock()
            wp.launch(ray_cost_kernel, m.num_envs, inputs=args, device=dev)
            wp.synchronize_device(dev)
            tot += clock() - t0
            cnt += m.num_envs * reps
        out["ray_casts_s_per_substep"] = tot / cnt
        ref = min((r for r in results if "threads" not in r), key=lambda r: abs(r["envs"] - m.num_envs))
        out["substep_s_at_envs"] = 1.0 / (ref[key] * batch.model.params.num_substeps)
        out["ray_cast_share"] = out["ray_casts_s_per_substep"] / out["substep_s_at_envs"]
    return out


# ------------------------------------------------------------------------------------------------- MuJoCo
def resample(hmap: ElevationMap, max_vertices: int) -> ElevationMap:
    """Bilinear resampling of ``hmap`` to at most ``max_vertices`` per side (same extent)."""
    nx, ny = hmap.shape
    f = max(nx, ny) / max_vertices
    if f <= 1.0:
        return hmap
    mx, my = max(2, int(round(nx / f))), max(2, int(round(ny / f)))
    fi = np.linspace(0, nx - 1, mx)
    fj = np.linspace(0, ny - 1, my)
    i = np.minimum(fi.astype(int), nx - 2)
    j = np.minimum(fj.astype(int), ny - 2)
    a = (fi - i)[:, None]
    b = (fj - j)[None, :]
    h = hmap.heights
    out = (1 - a) * (1 - b) * h[np.ix_(i, j)] + a * (1 - b) * h[np.ix_(i + 1, j)] + (1 - a) * b * h[np.ix_(i, j + 1)] + a * b * h[np.ix_(i + 1, j + 1)]
    return ElevationMap(out.astype(np.float32), hmap.size_x, hmap.size_y)


def time_mujoco(p, hmap: ElevationMap, min_time: float, seed: int = 0, label: str = "", min_placements: int = 10) -> dict:
    """Single-threaded mj_step loop of the car on ``hmap``; returns physics steps/s and a sanity summary.

    The cost of MuJoCo's hfield collision depends strongly on where the car stands (how many hfield
    cells lie under the box and the wheels), so the timing covers at least ``min_placements`` random
    placements of 1 s each (the same sequence for every map, from ``seed``).
    """
    import mujoco

    from mujoco_car import MujocoCar, check_hfield

    car = MujocoCar(p, hmap)
    car.place(10.0 * hmap.size_x, 0.0, 0.0)  # off the map, for the hfield check
    hf_err = check_hfield(car)
    m, d = car.model, car.data
    rng = np.random.default_rng(seed)
    seg = int(round(1.0 / p.substep))  # 1 s of simulated time per placement

    def place():
        # heading along +-x (+-20 deg) so that 1 s of driving stays on the map; speed 0.3..1 x max
        x, y = rng.uniform(-0.25, 0.25) * hmap.size_x, rng.uniform(-0.25, 0.25) * hmap.size_y
        yaw = rng.uniform(-0.35, 0.35) + (math.pi if rng.random() < 0.5 else 0.0)
        car.place(x, y, yaw)
        car.command(rng.uniform(0.3, 1.0) * p.max_speed)
        return car.chassis_pose()

    # warm-up segment
    place()
    for _ in range(seg):
        mujoco.mj_step(m, d)
    steps, wall, cpu = 0, 0.0, 0.0
    moved, ncon, finite, zs, ups = [], 0, True, [], []
    coll_s, coll_n = 0.0, 0
    while wall < min_time or len(moved) < min_placements:
        q0 = place()
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(seg):
            mujoco.mj_step(m, d)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        steps += seg
        q1 = car.chassis_pose()
        finite &= bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))
        moved.append(float(np.hypot(q1[0] - q0[0], q1[1] - q0[1])))
        zs.append(float(q1[2] - q0[2]))
        ups.append(float(1.0 - 2.0 * (q1[4] ** 2 + q1[5] ** 2)))  # z of the chassis' up axis
        ncon += d.ncon
    # collision share, in a separate untimed pass over the first placements again: CPU time of
    # mj_collision (re-run on the state the next mj_step starts from) over that of mj_step
    rng = np.random.default_rng(seed)
    step_s = 0.0
    for _ in range(min(5, len(moved))):
        place()
        for k in range(seg):
            c0 = time.process_time()
            mujoco.mj_step(m, d)
            step_s += time.process_time() - c0
            if k % 10 == 0:
                c0 = time.process_time()
                mujoco.mj_collision(m, d)
                coll_s += time.process_time() - c0
                coll_n += 1
    coll_steps = min(5, len(moved)) * seg
    sps = steps / wall
    sanity = dict(
        hfield_max_err_m=hf_err,
        placements=len(moved),
        mean_displacement_m_per_s=float(np.mean(moved)),
        min_displacement_m=float(np.min(moved)),
        mean_dz_m=float(np.mean(zs)),
        min_up_z=float(np.min(ups)),
        mean_contacts=ncon / len(moved),
        finite=finite,
    )
    ok = finite and hf_err < 1e-3 and sanity["mean_displacement_m_per_s"] > 0.1 * p.max_speed and abs(sanity["mean_dz_m"]) < 5 * p.body_height
    sanity["ok"] = bool(ok)
    log(
        f"mujoco sanity [{p.name}{label}, hfield {hmap.shape[0]}x{hmap.shape[1]}]: {'OK' if ok else 'FAILED'} - "
        f"moves {sanity['mean_displacement_m_per_s']:.2f} m per 1 s (cmd 0.3-1.0 x {p.max_speed} m/s, min {sanity['min_displacement_m']:.2f}), "
        f"mean dz {sanity['mean_dz_m']:+.3f} m, min up-z {sanity['min_up_z']:.2f}, {sanity['mean_contacts']:.1f} contacts, finite={finite}, "
        f"hfield err {hf_err:.1e} m, {sps:,.0f} steps/s"
    )
    return dict(
        physics_steps_per_s=sps,
        physics_steps_per_cpu_s=steps / max(cpu, 1e-9),
        env_steps_per_s_per_core=sps / p.num_substeps,
        env_steps_per_cpu_s_per_core=steps / max(cpu, 1e-9) / p.num_substeps,
        collision_share=float((coll_s / coll_n) / (step_s / coll_steps)),
        hfield=list(hmap.shape),
        nv=int(m.nv),
        sanity=sanity,
    )


# --------------------------------------------------------------------------------------------------- main
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N")
    ap.add_argument("--envs", default="1,64,1024,4096", help="comma-separated env counts")
    ap.add_argument("--preset", default="v4w", choices=["v4w", "hmmwv"])
    ap.add_argument("--steps", type=int, default=10, help="minimum timed control steps per env count")
    ap.add_argument("--min-time", type=float, default=1.0, help="minimum timed seconds per env count")
    ap.add_argument("--reset-every", type=int, default=10, help="re-place the envs every N control steps (outside the clock)")
    ap.add_argument("--vary-commands", action="store_true", help="cycle 16 preallocated command sets, one per step")
    ap.add_argument("--threads", type=int, default=1, help="also time the largest env count split over K Python threads (one Model each)")
    ap.add_argument("--no-graph", action="store_true", help="skip the captured-graph timing")
    ap.add_argument("--no-mujoco", action="store_true")
    ap.add_argument("--mujoco-level", type=int, default=50)
    ap.add_argument("--mujoco-time", type=float, default=2.0, help="minimum timed seconds of MuJoCo stepping")
    ap.add_argument("--mujoco-placements", type=int, default=10, help="minimum number of 1 s MuJoCo placements timed")
    ap.add_argument("--mujoco-coarse", type=int, default=150, help="also time MuJoCo on the map resampled to <= this many vertices per side (0: skip)")
    ap.add_argument("--flops", action="store_true", help="FLOP/byte estimate per env-step")
    ap.add_argument("--profile", action="store_true", help="launch overhead vs kernel time, terrain lookup cost")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chassis-groups", choices=sorted(CHASSIS_GROUPS), default="auto", help="cull the chassis rays in groups: auto (the Simulator's default: on the CPU, not on CUDA), on, off")
    ap.add_argument("--spatial-order", action="store_true", help="Simulator(spatial_order=True): sort the envs by level and position before each step")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    wp.init()
    dev = wp.get_device(args.device)
    p = vehicle_preset(args.preset)
    envs = [int(x) for x in args.envs.split(",") if x.strip()]
    log(f"vwarp throughput: preset {p.name}, device {dev}, {p.num_substeps} substeps of {p.substep} s per env-step, envs {envs}")
    ts = named_terrain("train", args.preset, device=dev)
    stats = ContactStats() if args.flops else None
    results = []
    profile_batch = None
    load0 = os.getloadavg()
    for n in envs:
        b = Batch(args.preset, ts, n, dev, args.seed + n, args.vary_commands, chassis_groups=CHASSIS_GROUPS[args.chassis_groups], spatial_order=args.spatial_order)
        r = time_vwarp([b], dev, args.reset_every, args.steps, args.min_time, graph=not args.no_graph, stats_cb=stats)
        log(f"  envs {n:6d}: {r['env_steps_per_s']:12,.0f} env-steps/s" + (f", graph {r['graph_env_steps_per_s']:12,.0f}" if "graph_env_steps_per_s" in r else ""))
        results.append(r)
        if profile_batch is None or abs(math.log(n / 1024)) < abs(math.log(profile_batch.model.num_envs / 1024)):
            profile_batch = b
    if args.threads > 1:
        n = max(envs)
        bs = [Batch(args.preset, ts, n // args.threads, dev, args.seed + 7 * k, args.vary_commands, chassis_groups=CHASSIS_GROUPS[args.chassis_groups], spatial_order=args.spatial_order) for k in range(args.threads)]
        r = time_vwarp(bs, dev, args.reset_every, args.steps, args.min_time, graph=not args.no_graph)
        log(f"  envs {r['envs']:6d} over {args.threads} threads: {r['env_steps_per_s']:12,.0f} env-steps/s")
        results.append(r)

    report = dict(
        device=str(dev),
        preset=p.name,
        num_substeps=p.num_substeps,
        substep_s=p.substep,
        terrain="train",
        commands="16 preallocated sets, cycled per step" if args.vary_commands else "constant random per env",
        results=results,
    )
    ref = None
    report.update(mujoco_env_steps_per_s_per_core=None, ratio_vs_mujoco_per_core=None, mujoco_version=None)  # filled below unless --no-mujoco
    if not args.no_mujoco:
        import mujoco

        hmap = ts.level_map(args.mujoco_level)
        mj = time_mujoco(p, hmap, args.mujoco_time, seed=args.seed, min_placements=args.mujoco_placements)
        report["mujoco_env_steps_per_s_per_core"] = mj["env_steps_per_s_per_core"]
        report["mujoco"] = dict(level=args.mujoco_level, **mj)
        if args.mujoco_coarse and max(hmap.shape) > args.mujoco_coarse:
            mjc = time_mujoco(p, resample(hmap, args.mujoco_coarse), args.mujoco_time, seed=args.seed, label=", coarse", min_placements=args.mujoco_placements)
            report["mujoco_coarse"] = dict(level=args.mujoco_level, **mjc)
        single = [r for r in results if "threads" not in r]
        ref = min(single, key=lambda r: abs(math.log(r["envs"] / 1024)))
        report["ratio_envs"] = ref["envs"]
        # On the CPU both sides run on one thread; "per core" = per CPU-second of the process, which stays
        # right when other work shares the machine (wall-clock rates then include descheduled time).
        # On a GPU: device wall time over one CPU core's MuJoCo rate.
        if dev.is_cpu:
            report["mujoco_env_steps_per_cpu_s_per_core"] = mj["env_steps_per_cpu_s_per_core"]
            report["ratio_basis"] = "process CPU time (vwarp env_steps_per_cpu_s / MuJoCo env-steps per CPU-s)"
            report["ratio_vs_mujoco_per_core"] = ref["env_steps_per_cpu_s"] / mj["env_steps_per_cpu_s_per_core"]
            if "graph_env_steps_per_cpu_s" in ref:
                report["graph_ratio_vs_mujoco_per_core"] = ref["graph_env_steps_per_cpu_s"] / mj["env_steps_per_cpu_s_per_core"]
            if "mujoco_coarse" in report:
                report["ratio_vs_mujoco_coarse_per_core"] = ref["env_steps_per_cpu_s"] / report["mujoco_coarse"]["env_steps_per_cpu_s_per_core"]
        else:
            report["ratio_basis"] = "wall time"
            if "graph_env_steps_per_s" in ref:
                report["graph_ratio_vs_mujoco_per_core"] = ref["graph_env_steps_per_s"] / mj["env_steps_per_s_per_core"]
            report["ratio_vs_mujoco_per_core"] = ref["env_steps_per_s"] / mj["env_steps_per_s_per_core"]
            if "mujoco_coarse" in report:
                report["ratio_vs_mujoco_coarse_per_core"] = ref["env_steps_per_s"] / report["mujoco_coarse"]["env_steps_per_s_per_core"]
        report["wall_ratio_vs_mujoco_per_core"] = ref["env_steps_per_s"] / mj["env_steps_per_s_per_core"]
        report["mujoco_version"] = mujoco.__version__
    report["cpu_cores_used"] = max(1, args.threads) if dev.is_cpu else 1  # Warp CPU kernels and mj_step: one thread each
    report["warp_version"] = wp.config.version
    report["spatial_order"] = b.sim.spatial_order
    report["chassis_groups"] = b.sim.chassis_groups  # culled in groups (the CPU's default) or one bound test per ray
    report["host"] = dict(cpu=platform.processor() or platform.machine(), logical_cpus=os.cpu_count(), loadavg_start=[round(x, 2) for x in load0],
                          loadavg_end=[round(x, 2) for x in os.getloadavg()])
    if args.flops:
        cs = stats.mean()
        # per substep the stats are per env at control-step boundaries
        fe = flop_estimate(p, cs["wheel_rays_hit"], cs["wheels_in_contact"], cs["body_rays_hit"], cs["ray_lookups"])
        fe["contact_stats_samples"] = cs["samples"]
        if ref is None:
            single = [r for r in results if "threads" not in r]
            ref = min(single, key=lambda r: abs(math.log(r["envs"] / 1024)))
        fe["at_envs"] = ref["envs"]
        rate = ref["env_steps_per_cpu_s"] if dev.is_cpu else ref["env_steps_per_s"]
        fe["achieved_basis"] = "per CPU-second" if dev.is_cpu else "wall time"
        fe["achieved_gflop_per_s"] = fe["flops_per_env_step"] * rate / 1e9
        fe["achieved_height_gb_per_s"] = fe["height_bytes_per_env_step"] * rate / 1e9
        report["flops"] = fe
    if args.profile:
        pr = profile(ts, dev, results, args.preset, batch=profile_batch)
        if args.flops:
            pr["lookup_time_share_at_ratio_envs"] = report["flops"]["height_lookups_per_env_step"] * pr["terrain_lookup_s"] * ref["env_steps_per_cpu_s" if dev.is_cpu else "env_steps_per_s"]
        report["profile"] = pr

    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_table(report)
    return report


def print_table(r: dict) -> None:
    print(f"vwarp {r['warp_version']} on {r['device']}, preset {r['preset']} ({r['num_substeps']} substeps of {r['substep_s']} s per env-step)")
    print(f"{'envs':>8} {'env-steps/s':>14} {'graph':>14} {'per CPU-s':>14}")
    for x in r["results"]:
        env = f"{x['envs']}" + (f"/{x['threads']}t" if "threads" in x else "")
        print(f"{env:>8} {x['env_steps_per_s']:14,.0f} {x.get('graph_env_steps_per_s', float('nan')):14,.0f} {x.get('env_steps_per_cpu_s', float('nan')):14,.0f}")
    if r.get("mujoco"):
        mj = r["mujoco"]
        print(f"MuJoCo {r['mujoco_version']} (1 thread, hfield {mj['hfield'][0]}x{mj['hfield'][1]}): {mj['physics_steps_per_s']:,.0f} steps/s = "
              f"{r['mujoco_env_steps_per_s_per_core']:,.1f} env-steps/s per core, sanity {'OK' if mj['sanity']['ok'] else 'FAILED'}")
        if "mujoco_coarse" in r:
            c = r["mujoco_coarse"]
            print(f"MuJoCo coarse hfield {c['hfield'][0]}x{c['hfield'][1]}: {c['env_steps_per_s_per_core']:,.1f} env-steps/s per core")
        print(f"ratio vs MuJoCo per core at {r['ratio_envs']} envs ({r['ratio_basis']}): {r['ratio_vs_mujoco_per_core']:.1f}, wall-clock {r['wall_ratio_vs_mujoco_per_core']:.1f}"
              + (f" (coarse hfield: {r['ratio_vs_mujoco_coarse_per_core']:.1f})" if "ratio_vs_mujoco_coarse_per_core" in r else ""))
    if "flops" in r:
        f = r["flops"]
        print(f"FLOP estimate ({f['note']}): {f['flops_per_env_step']:,} FLOP/env-step, {f['height_lookups_per_env_step']:,} height lookups "
              f"({f['height_bytes_per_env_step']:,} B), state {f['state_bytes_per_env_step']} B; bounds {f['bounds']}; "
              f"achieved {f['achieved_gflop_per_s']:.2f} GFLOP/s at {f['at_envs']} envs")
    if "profile" in r:
        print("profile:", json.dumps(r["profile"]))


if __name__ == "__main__":
    main()
