"""Cross-check of vwarp's vehicle simulator against the Newton multibody reference (vwarp.newton_ref).

``python benchmarks/cross_check.py [--json] [--preset v4w|hmmwv] [--device cpu] [--envs 1,16,64] [--level 30]
[--policy RUN_DIR_OR_CHECKPOINT [--trials 50] [--terrain test] [--seed 12345]] [--skip-maneuvers] [--skip-throughput]``

Scripted manoeuvres run on both backends from the same start pose with the same commands (one env each):

* ``straight``: flat ground, 0.6 x top speed, 5 s.
* ``turn``: flat ground, 0.25 x top speed, steering 0.6 x max, 8 s.
* ``rock_climb``: a single smooth rock (cos^2 bump, 0.8 wheel radii high, 1.2 wheelbases across) in the
  path, 0.4 x top speed, 6 s.
* ``side_slope``: traverse of a 15 deg side slope along its contour, 0.4 x top speed, 5 s.
* ``rugged``: the rugged training terrain (``named_terrain("train")`` at ``--level``), 0.5 x top speed, 4 s.

For each: position error (3-D distance between the two CG positions) over time, its final value,
the path length (vwarp's), and the largest roll and pitch differences. ``--json`` prints
``{"preset", "device", "maneuvers": [{name, final_position_error_m, path_length_m, max_roll_error_deg,
max_pitch_error_deg, ...}], "throughput": [{backend, envs, env_steps_per_s}]}``; the table form prints
the same. ``newton_hfield_overflow``: mujoco-warp met more than 50 heightfield prisms under one geom
in some substep (it then drops the rest; see vwarp.newton_ref). Throughput: env-steps/s (one env-step = one 0.1 s control step) of both backends at equal
world counts on the rugged terrain, constant commands.

Sim-to-sim transfer (``--policy RUN_DIR_OR_CHECKPOINT``): the trained policy is evaluated as
``python -m vwarp.evaluate --policy ...`` does, ``--trials`` trials (default 50) on ``--terrain``
(default ``test``, the policy's preset at the set's evaluation level), once with the env on vwarp's
simulator and once on the Newton model (``TerrainNavEnv(backend="newton")``), from the same start/goal
draws (``--seed``). ``--json`` then also holds ``"transfer": {fast_successes, newton_successes, trials,
preset, terrain, seed, outcomes: {vwarp: {...}, newton: {...}}, wall_s: {vwarp, newton}}``
(``fast_successes``: on vwarp). Newton on the CPU is slow: 50 trials of a 20 s episode take minutes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from vwarp.terrain import ElevationMap, TerrainSet, flat, flat_like, named_terrain, plane  # noqa: E402
from vwarp.vehicle import Model, Simulator, VehicleParams, vehicle_preset  # noqa: E402


def _rpy(q):
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], -1)


def _grid(p: VehicleParams, lx: float, ly: float):
    cell = 0.25 * p.wheel_radius
    return int(round(lx / cell)) + 1, int(round(ly / cell)) + 1


def rock_map(p: VehicleParams) -> ElevationMap:
    """A single smooth rock (cos^2 profile) 1.5 wheelbases ahead of the origin on flat ground."""
    lx, ly = 16 * p.wheelbase, 8 * p.wheelbase
    nx, ny = _grid(p, lx, ly)
    xs = np.linspace(-lx / 2, lx / 2, nx)
    ys = np.linspace(-ly / 2, ly / 2, ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cx, R, H = 1.5 * p.wheelbase, 0.6 * p.wheelbase, 0.8 * p.wheel_radius
    d = np.hypot(gx - cx, gy)
    h = np.where(d < R, H * np.cos(0.5 * np.pi * d / R) ** 2, 0.0)
    return ElevationMap(h.astype(np.float32), lx, ly)


def maneuvers(p: VehicleParams, level: int, device):
    """The scripted manoeuvres: (name, map, start (x, y, yaw), speed m/s, steer rad, seconds)."""
    L = p.wheelbase
    v = p.max_speed
    flat_big = flat(30 * L, 30 * L, *_grid(p, 30 * L, 30 * L)) if p.wheel_radius > 0.2 else flat(30 * L, 30 * L, 301, 301)
    slope = math.tan(math.radians(15.0))
    lx, ly = 16 * L, 8 * L
    slope_map = plane(lx, ly, *_grid(p, lx, ly), slope_y=slope)
    ts = named_terrain("train", p.name if p.name in ("v4w", "hmmwv") else "v4w")
    rugged = ts.level_map(level)
    return [
        ("straight", flat_big, (-12 * L, 0.0, 0.0), 0.6 * v, 0.0, 5.0),
        ("turn", flat_big, (0.0, 0.0, 0.0), 0.25 * v, 0.6 * p.max_steer, 8.0),
        ("rock_climb", rock_map(p), (-2.0 * L, 0.0, 0.0), 0.4 * v, 0.0, 6.0),
        ("side_slope", slope_map, (-6.0 * L, 0.0, 0.0), 0.4 * v, 0.0, 5.0),
        (f"rugged_level{level}", rugged, (-0.35 * rugged.size_x, 0.0, 0.0), 0.5 * v, 0.0, 4.0),
    ]


def run_vwarp(p, m: ElevationMap, start, speed, steer, steps, device):
    ts = TerrainSet.from_maps(flat_like(m), m, num_levels=2, device=device)
    model = Model(p, ts, 1, device=device)
    model.level_weight.assign(np.ones(1, dtype=np.float32))
    sim = Simulator(model)
    s0, s1, c = model.state(), model.state(), model.control()
    sim.reset(s0, np.arange(1), np.array([start], dtype=np.float32))
    c.speed.assign(np.full(1, speed, dtype=np.float32))
    c.steer.assign(np.full(1, steer, dtype=np.float32))
    pos, rot = [s0.pos.numpy()[0].copy()], [s0.rot.numpy()[0].copy()]
    for _ in range(steps):
        sim.step(s0, s1, c)
        s0, s1 = s1, s0
        pos.append(s0.pos.numpy()[0].copy())
        rot.append(s0.rot.numpy()[0].copy())
    return np.array(pos, dtype=np.float64), np.array(rot, dtype=np.float64)


def run_newton(p, m: ElevationMap, start, speed, steer, steps, device):
    from vwarp.newton_ref import NewtonVehicleSim

    sim = NewtonVehicleSim(p, m, 1, device)
    sim.reset([0], [start])
    sim.clear_overflow()
    pos, rot = [sim.position()[0]], [sim.quaternion()[0]]
    for _ in range(steps):
        sim.step(speed, steer)
        pos.append(sim.position()[0])
        rot.append(sim.quaternion()[0])
    flags = sim.overflow_flags()
    overflow = bool(flags is not None and int(flags[0]) & 32)  # mujoco_warp.OverflowType.HFIELD
    return np.array(pos, dtype=np.float64), np.array(rot, dtype=np.float64), overflow


def compare(name, p, m, start, speed, steer, seconds, device) -> dict:
    steps = int(round(seconds / p.control_dt))
    t0 = time.perf_counter()
    pa, qa = run_vwarp(p, m, start, speed, steer, steps, device)
    t1 = time.perf_counter()
    pb, qb, overflow = run_newton(p, m, start, speed, steer, steps, device)
    t2 = time.perf_counter()
    err = np.linalg.norm(pa - pb, axis=1)
    ra, rb = _rpy(qa), _rpy(qb)
    d_rpy = np.degrees(np.abs((ra - rb + np.pi) % (2 * np.pi) - np.pi))
    path = float(np.sum(np.linalg.norm(np.diff(pa[:, :2], axis=0), axis=1)))
    every = max(1, int(round(0.5 / p.control_dt)))
    return dict(
        name=name,
        final_position_error_m=float(err[-1]),
        path_length_m=path,
        max_roll_error_deg=float(d_rpy[:, 0].max()),
        max_pitch_error_deg=float(d_rpy[:, 1].max()),
        final_yaw_error_deg=float(d_rpy[-1, 2]),
        relative_final_error=float(err[-1] / max(path, 1e-9)),
        newton_hfield_overflow=overflow,
        final_position_vwarp=pa[-1].tolist(),
        final_position_newton=pb[-1].tolist(),
        time_s=[round(k * p.control_dt, 3) for k in range(0, steps + 1, every)],
        position_error_m=[float(e) for e in err[::every]],
        roll_error_deg=[float(e) for e in d_rpy[::every, 0]],
        pitch_error_deg=[float(e) for e in d_rpy[::every, 1]],
        wall_s=dict(vwarp=t1 - t0, newton=t2 - t1),
    )


def throughput(p, level, counts, device, steps_newton=5, steps_vwarp=50) -> list[dict]:
    from vwarp.newton_ref import NewtonVehicleSim

    ts = named_terrain("train", p.name if p.name in ("v4w", "hmmwv") else "v4w", device=device)
    out = []
    rng = np.random.default_rng(0)
    for n in counts:
        poses = np.stack([rng.uniform(-0.3, 0.3, n) * ts.size_x, rng.uniform(-0.2, 0.2, n) * ts.size_y, rng.uniform(-0.3, 0.3, n)], 1)
        # vwarp
        model = Model(p, ts, n, device=device)
        model.set_levels(np.full(n, level))
        sim = Simulator(model)
        s0, s1, c = model.state(), model.state(), model.control()
        sim.reset(s0, np.arange(n), poses)
        c.speed.fill_(0.5 * p.max_speed)
        for _ in range(3):
            sim.step(s0, s1, c)
            s0, s1 = s1, s0
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        for _ in range(steps_vwarp):
            sim.step(s0, s1, c)
            s0, s1 = s1, s0
        wp.synchronize_device(device)
        out.append(dict(backend="vwarp", envs=n, env_steps_per_s=n * steps_vwarp / (time.perf_counter() - t0)))
        # Newton
        t0 = time.perf_counter()
        ns = NewtonVehicleSim(p, ts, n, device, level=level)
        build = time.perf_counter() - t0
        ns.reset(np.arange(n), poses)
        ns.step(0.5 * p.max_speed, 0.0)
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        for _ in range(steps_newton):
            ns.step(0.5 * p.max_speed, 0.0)
        wp.synchronize_device(device)
        out.append(dict(backend="newton", envs=n, env_steps_per_s=n * steps_newton / (time.perf_counter() - t0), build_s=build))
    return out


def transfer(policy: str, trials: int, terrain: str, seed: int, device) -> dict:
    """Successes of ``policy`` (run directory or checkpoint) out of ``trials`` on both backends (see the module docstring).

    Raises :class:`vwarp.evaluate.EvaluateError` for bad input (no such policy, no newton, ...).
    """
    from collections import Counter

    from vwarp.evaluate import run_evaluation

    out = dict(fast_successes=None, newton_successes=None, trials=int(trials), outcomes={}, wall_s={})
    for backend, key in (("vwarp", "fast_successes"), ("newton", "newton_successes")):
        info = run_evaluation(policy=policy, terrain=terrain, trials=trials, seed=seed, device=device, backend=backend)
        res = info["result"]
        out[key] = int(res.successes)
        out["outcomes"][backend] = dict(Counter(res.outcomes or []))
        out["wall_s"][backend] = float(info["wall_s"])
        out.update(preset=info["preset"], terrain=info["terrain"], seed=info["seed"], checkpoint=info["checkpoint"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ap.add_argument("--preset", default=None, choices=["v4w", "hmmwv"], help="vehicle of the manoeuvres (default: the --policy's preset, else v4w)")
    ap.add_argument("--device", default="cpu", help="Warp device (default cpu)")
    ap.add_argument("--level", type=int, default=30, help="training level of the rugged manoeuvre and the throughput runs (default 30)")
    ap.add_argument("--envs", default="1,16,64", help="world counts of the throughput runs (default 1,16,64)")
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--skip-maneuvers", action="store_true", help="no scripted manoeuvres (e.g. only the policy transfer)")
    ap.add_argument("--policy", default=None, metavar="RUN_DIR_OR_CHECKPOINT", help="sim-to-sim transfer: evaluate this trained policy on both backends")
    ap.add_argument("--trials", type=int, default=50, help="trials per backend of the policy transfer (default 50)")
    ap.add_argument("--terrain", default="test", help="terrain of the policy transfer, as python -m vwarp.evaluate --terrain (default test)")
    ap.add_argument("--seed", type=int, default=None, help="start/goal seed of the policy transfer (default: vwarp.evaluate's, 12345)")
    args = ap.parse_args(argv)
    if args.trials < 1:
        ap.error(f"--trials must be a positive integer, got {args.trials}")
    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    import warnings

    warnings.filterwarnings("ignore")
    tr = None
    if args.policy is not None:
        from vwarp.evaluate import DEFAULT_SEED, EvaluateError

        try:
            tr = transfer(args.policy, args.trials, args.terrain, DEFAULT_SEED if args.seed is None else args.seed, args.device)
        except EvaluateError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    args.preset = args.preset or (tr["preset"] if tr is not None else "v4w")
    p = vehicle_preset(args.preset)
    res = [] if args.skip_maneuvers else [compare(*m[:1], p, *m[1:], args.device) for m in maneuvers(p, args.level, args.device)]
    thr = [] if args.skip_throughput else throughput(p, args.level, [int(x) for x in args.envs.split(",")], args.device)
    if args.json:
        out = dict(preset=args.preset, device=args.device, maneuvers=res, throughput=thr)
        if tr is not None:
            out["transfer"] = tr
        print(json.dumps(out, indent=2))
        return 0
    print(f"vwarp vs Newton (SolverMuJoCo) cross-check, preset {args.preset}, device {args.device}")
    print(f"{'manoeuvre':<18}{'final err m':>12}{'path m':>9}{'err/path':>9}{'max droll':>11}{'max dpitch':>11}{'dyaw end':>10}")
    for r in res:
        print(
            f"{r['name']:<18}{r['final_position_error_m']:>12.3f}{r['path_length_m']:>9.2f}{r['relative_final_error']:>9.3f}"
            f"{r['max_roll_error_deg']:>10.2f}d{r['max_pitch_error_deg']:>10.2f}d{r['final_yaw_error_deg']:>9.2f}d"
            + ("  (hfield overflow)" if r["newton_hfield_overflow"] else "")
        )
    for r in res:
        print(f"  {r['name']}: position error over time (every 0.5 s): " + " ".join(f"{e:.3f}" for e in r["position_error_m"]))
    if thr:
        print("throughput (env-steps/s, one env-step = 0.1 s):")
        for t in thr:
            print(f"  {t['backend']:<7} {t['envs']:>5} envs  {t['env_steps_per_s']:>12.1f}")
    if tr is not None:
        print(f"sim-to-sim transfer of {tr['checkpoint']} ({tr['preset']} on {tr['terrain']}, seed {tr['seed']}):")
        print(f"  vwarp  {tr['fast_successes']:>3}/{tr['trials']}  {tr['outcomes']['vwarp']}  ({tr['wall_s']['vwarp']:.1f} s)")
        print(f"  newton {tr['newton_successes']:>3}/{tr['trials']}  {tr['outcomes']['newton']}  ({tr['wall_s']['newton']:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
