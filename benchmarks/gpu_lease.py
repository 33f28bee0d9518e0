"""All measurements of one GPU lease in one script (DEVELOPERS.md: "Put all measurements of a lease into
one script"). Each section is timed after warm-up with device synchronisation and written to one JSON.

    python benchmarks/gpu_lease.py --out results.json [--sections sim,env,encoder,train,validate] [--quick]

Sections:
    sim      fused vehicle step (env-steps/s, one env-step = one 0.1 s control step), plain launches and a
             CUDA graph of the step, v4w and hmmwv, 1k..256k envs
    encoder  the SWAE encoder alone: patches/s fp32 and bf16, as loaded and with BatchNorm folded (the env's
             inference copy; also channels-last), and each variant's latent error against fp32 as loaded
    env      the whole TerrainNavEnv step (simulator + reward + resets + patch + SWAE), env-steps/s
    train    short VertiSelector training runs: env-steps/s including PPO updates
    validate the physics validation checks on CUDA (do they pass on the GPU too?)
    sim_substep  the fused hmmwv step at 65,536 envs with substeps of 2 / 4 / 5 ms (``VWARP_SIM_DEVICE=cpu``:
             1,024 envs on the CPU)
    sim_flat_zero  the fused step (v4w, hmmwv; 65,536 envs, ``VWARP_SIM_DEVICE=cpu``: 1,024) reading both base
             maps against reading only the rugged one where the flat map is zero (``TerrainData.flat_zero``,
             the default since session 7), alternated three times in one run, and whether the states agree
    sim_order  the fused step (hmmwv, v4w; 16,384 / 65,536 / 262,144 envs, --quick 65,536, ``VWARP_SIM_DEVICE=cpu``
             1,024) plain, with ``Simulator(spatial_order=True)``, with the order and ``chassis_groups=True``, and
             with ``ray_cast="culled_first"``, each timed three times in turn, and whether the states agree bit for bit
    sim_variants  the fused step per register cap and terrain ray cast (``Simulator(register_cap=...,
             ray_cast="march"|"batched"|"culled_first")``, each chassis ray tested alone as CUDA runs it) and, at cap 128 with the march,
             with the chassis rays culled in groups (``chassis_groups=True``, the CPU's default), 65,536 envs (and 262,144 without --quick), and whether every
             variant's states equal the default's bit for bit
    train_throughput   benchmarks/train_throughput.py: rollout and training env-steps/s, phases, variants
    paper_table  benchmarks/paper_table.py with the arguments in ``VWARP_PT_ARGS`` (its ``--out`` defaults to
             ``$OUT/paper_table``); every run's config, metrics, summary and last checkpoint go to ``$OUT/pt_runs/``
    ttr_vs, ttr_uniform  time-to-result: one training run (seed 0) with a wall-time budget of
             ``VWARP_TTR_MINUTES`` (default 4.5) min, test-terrain success against wall time
             (benchmarks/train_efficiency.py; ``VWARP_TTR_ENVS`` envs, default 16,384; ``VWARP_TTR_ARGS`` adds its arguments,
             split as a shell would: quote one that holds a space, e.g. ``"'--train-args=--num-mini-batches 32'"``
             or ``--train-args=--relief-obs``; ``VWARP_TTR_TAG`` suffixes the output names)
If no shipped SWAE weights exist, a randomly initialised encoder of the same architecture is timed (same cost).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import sys
import time
import traceback
from pathlib import Path


def _sync():
    import warp as wp

    wp.synchronize_device()


def _timeit(fn, min_time=1.0, min_iters=3, max_iters=1000):
    """Mean seconds per call of ``fn``. The iteration count comes from one synchronised call, so the
    host never queues more than about ``min_time`` of device work: an unthrottled loop of asynchronous
    launches queued minutes of work in lease 2 (65,536 hmmwv envs) and looked like a hang."""
    fn()
    _sync()
    t0 = time.perf_counter()
    fn()
    _sync()
    one = max(time.perf_counter() - t0, 1e-6)
    n = int(min(max_iters, max(min_iters, min_time / one)))
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    _sync()
    return (time.perf_counter() - t0) / n


def _encoder(preset, device):
    import vwarp.encoders.swae as S

    try:
        return S.load_pretrained(preset, device=device), "shipped"
    except FileNotFoundError:
        e = S.SWAEEncoder().to(device).eval()
        e.requires_grad_(False)
        e.meta = {"normalisation": "minmax", "id": "random"}
        return e, "random-init (no shipped weights)"


def _sim_scene(preset, n, device="cuda:0", **overrides):
    """A model of ``n`` envs on random training levels, random poses (rows x, y, yaw) and constant random
    commands (seed 0), for the simulator sections; ``overrides`` change the vehicle preset (e.g. ``substep``).
    Returns ``(model, poses, control)``."""
    import numpy as np

    from vwarp.terrain import named_terrain
    from vwarp.vehicle import Model, vehicle_preset

    ts = named_terrain("train", preset, device=device)
    p = vehicle_preset(preset, **overrides)
    rng = np.random.default_rng(0)
    model = Model(p, ts, n, device=device)
    model.set_levels(rng.integers(0, 100, n))
    poses = np.stack([rng.uniform(-0.3, 0.3, n) * ts.size_x, rng.uniform(-0.3, 0.3, n) * ts.size_y, rng.uniform(-3, 3, n)], 1)
    c = model.control()
    c.speed.assign((rng.uniform(-1, 1, n) * p.max_speed).astype(np.float32))
    c.steer.assign((rng.uniform(-1, 1, n) * p.max_steer).astype(np.float32))
    return model, poses, c


def _two_steps(sim, s0, s1, c):
    """A callable advancing ``s0`` by two control steps through ``s1`` (double buffering)."""

    def step():
        sim.step(s0, s1, c)
        sim.step(s1, s0, c)

    return step


def _fused_rate(preset, n, graph=False, device="cuda:0", **overrides):
    """Env-steps/s of the fused step for ``n`` envs of :func:`_sim_scene` (plain launches, or a CUDA graph of
    two steps, released and synchronised before returning), and the substeps per control step."""
    import numpy as np
    import warp as wp

    from vwarp.vehicle import Simulator

    model, poses, c = _sim_scene(preset, n, device=device, **overrides)
    sim = Simulator(model)
    s0, s1 = model.state(), model.state()
    sim.reset(s0, np.arange(n), poses)
    step = _two_steps(sim, s0, s1, c)
    if graph:
        with wp.ScopedCapture() as cap:
            step()
        g = cap.graph
        dt = _timeit(lambda: wp.capture_launch(g)) / 2
        del g, cap
    else:
        dt = _timeit(step) / 2
    wp.synchronize_device()
    return n / dt, model.params.num_substeps


def section_sim(quick):
    """Plain launches for every (preset, envs) first; then, per point, a CUDA graph of two steps on a
    fresh model, released (and synchronised) before the next point. In lease 1 a measurement that
    followed a graph capture never returned; the order keeps the plain figures safe from that."""
    counts = [1024, 16384, 65536] if quick else [1024, 4096, 16384, 65536, 131072, 262144]
    out = []
    for graph in (False, True):
        for preset in ("v4w", "hmmwv"):
            for n in counts:
                rate, substeps = _fused_rate(preset, n, graph=graph)
                out.append(dict(preset=preset, envs=n, graph=graph, env_steps_per_s=rate, substeps=substeps))
                print(f"sim {preset} {n} {'graph' if graph else 'plain'}: {rate:,.0f} env-steps/s", file=sys.stderr, flush=True)
    return out


def section_sim_substep(quick, device="cuda:0"):
    """The fused step of hmmwv at 65,536 envs (plain launches) with substeps of 2, 4 and 5 ms: every one
    passes ``python -m vwarp.validate`` (RESULTS.md, session 6), but task outcomes change with it, so the
    default stays 2 ms. ``device``: also usable on the CPU (``VWARP_SIM_DEVICE=cpu``, fewer envs)."""
    device = os.environ.get("VWARP_SIM_DEVICE", device)
    n = 1024 if device == "cpu" else (16384 if quick else 65536)
    out = []
    for substep in (0.002, 0.004, 0.005):
        rate, substeps = _fused_rate("hmmwv", n, device=device, substep=substep)
        out.append(dict(preset="hmmwv", envs=n, device=device, substep=substep, substeps=substeps, env_steps_per_s=rate))
        print(f"sim hmmwv {n} substep {substep * 1e3:g} ms: {rate:,.0f} env-steps/s", file=sys.stderr, flush=True)
    return out


def section_sim_flat_zero(quick, device="cuda:0"):
    """The fused step with ``TerrainData.flat_zero`` off (both base maps read) and on (the zero flat map not
    read), alternated three times on the same model; final states after 10 steps compared bit for bit. The rugged
    map's per-cell quad (``quad_ready``, which needs ``flat_zero``) is off with it and back as built when it is on."""
    import numpy as np

    from vwarp.vehicle import Simulator

    device = os.environ.get("VWARP_SIM_DEVICE", device)
    n = 1024 if device == "cpu" else (16384 if quick else 65536)
    out = []
    for preset in ("hmmwv", "v4w"):
        model, poses, c = _sim_scene(preset, n, device=device)
        data = model.terrain.data
        assert data.flat_zero == 1, "the named training terrain's flat map should be zero"
        sim = Simulator(model)
        finals = {}
        quad_built = data.quad_ready
        for flag in (0, 1, 0, 1, 0, 1):
            data.flat_zero = flag
            data.quad_ready = quad_built if flag else 0
            s0, s1 = model.state(), model.state()
            sim.reset(s0, np.arange(n), poses)
            step = _two_steps(sim, s0, s1, c)
            if flag not in finals:  # the same 10 steps from the same start for both settings
                for _ in range(5):
                    step()
                finals[flag] = s0.pos.numpy().copy()
                sim.reset(s0, np.arange(n), poses)
            rate = n / (_timeit(step) / 2)
            out.append(dict(preset=preset, envs=n, device=device, flat_zero=flag, env_steps_per_s=rate))
            print(f"sim {preset} {n} flat_zero={flag}: {rate:,.0f} env-steps/s", file=sys.stderr, flush=True)
        data.flat_zero = 1
        same = bool(np.array_equal(finals[0], finals[1]))
        out.append(dict(preset=preset, envs=n, identical=same))
        print(f"sim {preset} {n}: states identical with and without the flat map: {same}", file=sys.stderr, flush=True)
        del model
    return out


def section_encoder(quick):
    import torch

    import vwarp.encoders.swae as S

    enc, kind = _encoder("hmmwv", "cuda")
    torch.backends.cudnn.benchmark = True
    res = dict(weights=kind, results=[])
    for n in ([16384, 65536] if quick else [4096, 16384, 65536]):
        x = torch.rand(n, 1, 64, 64, device="cuda") * 2 - 1
        ref = S.encode(enc, x)
        row = dict(patches=n)
        fused = S.fused_for_inference(enc)  # BatchNorm folded (what the env runs)
        fused_cl = S.fused_for_inference(enc).to(memory_format=torch.channels_last)
        variants = (("fp32", enc, {}), ("bf16", enc, dict(bf16=True)), ("fused_fp32", fused, {}), ("fused_bf16", fused, dict(bf16=True)),
                    ("fused_bf16_channels_last", fused_cl, dict(bf16=True, channels_last=True)))
        for name, model, kw in variants:
            f = lambda: S.encode(model, x, **kw)  # noqa: E731
            t = _timeit(f)
            row[f"{name}_patches_per_s"] = n / t
            if name != "fp32":
                z = f()
                row[f"{name}_latent_max_abs_err"] = float((z - ref).abs().max())
                row[f"{name}_latent_rel_rms_err"] = float(((z - ref).pow(2).mean() / ref.pow(2).mean()).sqrt())
        res["results"].append(row)
        print(f"encoder {row}", file=sys.stderr, flush=True)
    return res


def section_env(quick):
    import torch

    from vwarp.env.nav_env import TerrainNavEnv

    out = []
    for n in ([4096, 16384] if quick else [1024, 4096, 16384, 65536]):
        enc, kind = _encoder("hmmwv", "cuda")
        env = TerrainNavEnv(n, preset="hmmwv", device="cuda:0", encoder=enc, validate_actions=False)
        a = torch.rand(n, 2, device="cuda") * 2 - 1

        def step():
            env.step(a)

        t = _timeit(step, min_time=2.0)
        env_noenc = TerrainNavEnv(n, preset="hmmwv", device="cuda:0", encoder=False, validate_actions=False)
        t2 = _timeit(lambda: env_noenc.step(a), min_time=2.0)
        out.append(dict(envs=n, env_steps_per_s=n / t, env_steps_per_s_without_encoder=n / t2, encoder=kind))
        print(f"env {n}: {n / t:,.0f} env-steps/s (without encoder {n / t2:,.0f})", file=sys.stderr, flush=True)
        del env, env_noenc
    return out


def section_train(quick):
    import tempfile

    from vwarp import train

    out = []
    for n in ([4096] if quick else [4096, 16384]):
        d = tempfile.mkdtemp()
        t0 = time.perf_counter()
        rc = train.main(["--preset", "hmmwv", "--sampler", "vs", "--num-envs", str(n), "--iterations", "20", "--eval-every", "10", "--device", "cuda:0", "--run-dir", d + "/run", "--quiet"])
        wall = time.perf_counter() - t0
        rows = train.metrics_rows(d + "/run")
        steps = int(rows[-1]["env_steps"])
        # throughput between the two evaluations (excludes start-up and kernel compilation)
        dt = float(rows[-1]["wall_time_s"]) - float(rows[0]["wall_time_s"])
        dsteps = steps - int(rows[0]["env_steps"])
        out.append(dict(envs=n, rc=rc, wall_s=wall, env_steps=steps, train_env_steps_per_s=dsteps / dt if dt > 0 else None, test_successes=[int(r["test_successes"]) for r in rows]))
        print(f"train {out[-1]}", file=sys.stderr, flush=True)
    return out


def section_validate(quick):
    from vwarp import validate

    out = []
    for preset in ("v4w", "hmmwv"):
        for r in validate.run_checks(preset, "cuda:0", [c for c in validate.CHECKS if c not in ("determinism",)]):
            out.append(dict(preset=preset, **r.to_dict()))
            print(f"validate {preset} {r.name}: {'pass' if r.passed else 'FAIL'} {r.detail}", file=sys.stderr, flush=True)
    return out


def section_train_throughput(quick):
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import train_throughput as T

    envs = [1024, 16384] if quick else [1024, 4096, 16384, 65536]
    variants = ["baseline", "tuned"] if quick else list(T.VARIANTS)
    res = dict(work_per_env_step=T.work_per_env_step("hmmwv", 32), results=[], phases={})
    for n in envs:
        for v in variants:
            try:
                row, phases = T.measure(v, n, "hmmwv", "cuda:0", 3, 32)
            except Exception as e:
                res["results"].append(dict(variant=v, envs=n, error=f"{type(e).__name__}: {e}"[:400]))
                print(f"train_throughput {v} {n}: {e}", file=sys.stderr, flush=True)
                import torch

                torch.cuda.empty_cache()
                continue
            res["results"].append(row)
            res["phases"][f"{v}/{n}"] = phases
            print(f"train_throughput {v} {n}: rollout {row['rollout_env_steps_per_s']:,.0f} train {row['train_env_steps_per_s']:,.0f} "
                  f"phases {json.dumps({k: round(x, 4) for k, x in phases.items()})}", file=sys.stderr, flush=True)
    return res


def _time_to_result(sampler):
    from vwarp.train import metrics_rows

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import train_efficiency as E

    minutes = os.environ.get("VWARP_TTR_MINUTES", "4.5")
    tag = f"ttr_{sampler}{os.environ.get('VWARP_TTR_TAG', '')}"
    lease_out = os.environ.get("OUT", "/tmp")
    # the run lives outside $OUT: its tensorboard files (one per learn() chunk before session 30) would use up the lease's
    # file count and crowd out the summary (lease 4); the files that matter are copied to $OUT below
    out = os.path.join("/tmp/vwarp_ttr", tag)
    argv = ["--samplers", sampler, "--seeds", "0", "--preset", "hmmwv", "--iterations", "100000", "--eval-every", os.environ.get("VWARP_TTR_EVAL_EVERY", "5"),
            "--num-envs", os.environ.get("VWARP_TTR_ENVS", "16384"),  # lease 5's 4,096 (train_efficiency's default) used a third of the card
            "--device", "cuda:0", "--out", out, "--max-minutes", minutes] + shlex.split(os.environ.get("VWARP_TTR_ARGS", ""))
    E.main(argv)
    os.makedirs(os.path.join(lease_out, tag), exist_ok=True)
    for name in ("summary.json", "curves.csv", "curves.png"):
        if os.path.exists(os.path.join(out, name)):
            shutil.copy(os.path.join(out, name), os.path.join(lease_out, tag))
    summary = json.loads(Path(out, "summary.json").read_text())
    run = str(next(Path(out).glob(f"*_{sampler}_s0")))  # <preset>_<sampler>_s0 (VWARP_TTR_ARGS may name the preset)
    rows = [{k: r[k] for k in ("iteration", "env_steps", "wall_time_s", "train_success_rate", "test_successes", "test_trials")} for r in metrics_rows(run)]
    final = json.loads(Path(run, "summary.json").read_text())
    _bring_back(run, os.path.join(lease_out, f"{tag}_run"))
    return dict(argv=argv, summary=summary, curve=rows, final={k: final[k] for k in ("iterations", "env_steps", "wall_time_s", "test", "easy")})


def _bring_back(run, dest):
    """Copy the files that matter of a run directory into ``dest``: config, metrics, summary and the latest
    checkpoint (in ``dest/checkpoints``), so that the trained policy can be evaluated afterwards (e.g.
    ``cross_check.py --policy``). A device call returns at most 8 files of $OUT, 2 folders down: give
    ``dest`` outside $OUT and pack it into one archive there (as ``gpu_table1.sh`` does)."""
    from vwarp.train import latest_checkpoint

    os.makedirs(dest, exist_ok=True)
    for name in ("config.json", "metrics.csv", "summary.json", "selection.csv"):
        if os.path.exists(os.path.join(run, name)):
            shutil.copy(os.path.join(run, name), dest)
    ck = latest_checkpoint(Path(run))
    if ck is not None:
        shutil.rmtree(os.path.join(dest, "checkpoints"), ignore_errors=True)  # only the latest (an earlier call's would pile up)
        os.makedirs(os.path.join(dest, "checkpoints"))
        shutil.copy(ck, os.path.join(dest, "checkpoints", ck.name))
        best = Path(run, "checkpoints", "model_best.pt")  # --select-on's choice
        if best.is_file():
            shutil.copy(best, os.path.join(dest, "checkpoints", best.name))


def section_paper_table(quick):
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import paper_table as P

    lease_out = os.environ.get("OUT", "/tmp")
    argv = shlex.split(os.environ.get("VWARP_PT_ARGS", ""))
    if "--out" not in argv:
        argv += ["--out", os.path.join(lease_out, "paper_table")]
    if quick:
        argv.append("--quick")
    t0 = time.perf_counter()
    rc = P.main(argv)
    args = P.resolve_defaults(P.parse_args(argv))
    # only this call's runs: several calls may train side by side into the same runs directory
    copied = []
    for run in sorted({P.run_dir(args, m, seed) for m in args.methods for seed in args.seeds}):
        if not run.is_dir():
            continue
        _bring_back(str(run), os.path.join(lease_out, "pt_runs", run.name))
        copied.append(run.name)
    return dict(argv=argv, rc=rc, wall_s=time.perf_counter() - t0, runs=copied)


def section_ttr_vs(quick):
    return _time_to_result("vs")


def section_ttr_uniform(quick):
    return _time_to_result("uniform")


def section_sim_variants(quick, device="cuda:0", counts=None):
    """The fused kernel per register cap and terrain ray cast (plain launches, 256 threads a block: 64-256
    measured the same in GPU lease 3), and whether the final states agree bit for bit with the default build.
    ``device`` and ``counts`` (env counts) for a smoke run on the CPU."""
    import numpy as np

    from vwarp.vehicle import Simulator
    from vwarp.vehicle.fused import RAY_CASTS, REGISTER_CAPS

    counts = counts or ([65536] if quick else [65536, 262144])
    out = []
    for preset in ("hmmwv", "v4w"):
        for n in counts:
            model, poses, c = _sim_scene(preset, n, device=device)
            ref = None
            print(f"sim_variants {preset} {n}: model built", file=sys.stderr, flush=True)
            # the chassis rays per ray (CUDA's default) at every cap and ray cast, and in groups (the CPU's) at cap 128
            variants = [(rc, cap, False) for rc in RAY_CASTS for cap in REGISTER_CAPS] + [("march", 128, True)]
            for rc, cap, groups in variants:
                sim = Simulator(model, register_cap=cap, ray_cast=rc, chassis_groups=groups)
                s0, s1 = model.state(), model.state()
                sim.reset(s0, np.arange(n), poses)
                step = _two_steps(sim, s0, s1, c)
                for _ in range(3):  # the same 6 steps for every variant, then compare
                    step()
                pos = s0.pos.numpy().copy()  # on the CPU numpy() is a view of the state the timing steps on
                print(f"sim_variants {preset} {n} cap={cap} ray_cast={rc} groups={groups}: 6 steps done", file=sys.stderr, flush=True)
                if ref is None:
                    ref = pos
                same = bool(np.array_equal(pos, ref))
                dt = _timeit(step) / 2
                out.append(dict(preset=preset, envs=n, register_cap=cap, ray_cast=rc, chassis_groups=groups, block_dim=sim.block_dim, env_steps_per_s=n / dt, identical_to_default=same))
                print(f"sim_variants {preset} {n} cap={cap} ray_cast={rc} groups={groups}: {n / dt:,.0f} env-steps/s identical={same}", file=sys.stderr, flush=True)
            del model
    return out


def section_sim_order(quick, device="cuda:0"):
    """The fused step plain, with ``Simulator(spatial_order=True)`` (the envs sorted by level, then by the Morton code
    of their position, before each step; the sort is inside the clock) and with the order and the chassis rays culled
    in groups (``chassis_groups=True``: slower on a GPU without the order, lease 6, as a warp's cars diverge), and without
    the order with ``ray_cast="culled_first"`` (the march's inner lookups in one batch), each timed three times in turn on the same model (CUDA's default register cap), and whether their states after the same
    10 steps from the same start agree bit for bit. ``VWARP_SIM_DEVICE=cpu`` for a smoke run (1,024 envs);
    ``VWARP_SIM_PRESETS`` names the presets (default ``hmmwv,v4w``)."""
    import numpy as np

    from vwarp.vehicle import Simulator

    device = os.environ.get("VWARP_SIM_DEVICE", device)
    counts = [1024] if device == "cpu" else ([65536] if quick else [16384, 65536, 262144])
    variants = {
        "plain": dict(chassis_groups=False),
        "ordered": dict(chassis_groups=False, spatial_order=True),
        "ordered_groups": dict(chassis_groups=True, spatial_order=True),
        "culled_first": dict(chassis_groups=False, ray_cast="culled_first"),
    }
    out = []
    for preset in os.environ.get("VWARP_SIM_PRESETS", "hmmwv,v4w").split(","):
        for n in counts:
            model, poses, c = _sim_scene(preset, n, device=device)
            sims = {name: Simulator(model, **kw) for name, kw in variants.items()}
            finals = {}
            for name in list(variants) * 3:
                sim = sims[name]
                s0, s1 = model.state(), model.state()
                sim.reset(s0, np.arange(n), poses)
                step = _two_steps(sim, s0, s1, c)
                if name not in finals:
                    for _ in range(5):
                        step()
                    finals[name] = {k: v.copy() for k, v in s0.numpy().items()}
                    sim.reset(s0, np.arange(n), poses)
                rate = n / (_timeit(step) / 2)
                out.append(dict(preset=preset, envs=n, device=device, variant=name, env_steps_per_s=rate))
                print(f"sim_order {preset} {n} {name}: {rate:,.0f} env-steps/s", file=sys.stderr, flush=True)
            for name in variants:
                same = all(np.array_equal(finals["plain"][k], finals[name][k]) for k in finals["plain"])
                out.append(dict(preset=preset, envs=n, variant=name, identical_to_plain=bool(same)))
                print(f"sim_order {preset} {n} {name}: states identical to plain: {same}", file=sys.stderr, flush=True)
            del model, sims
    return out


SECTIONS = {"sim_order": section_sim_order, "sim_flat_zero": section_sim_flat_zero, "sim_substep": section_sim_substep, "paper_table": section_paper_table, "sim_variants": section_sim_variants, "train_throughput": section_train_throughput, "ttr_vs": section_ttr_vs, "ttr_uniform": section_ttr_uniform, "sim": section_sim, "encoder": section_encoder, "env": section_env, "train": section_train, "validate": section_validate}


def main():
    ap = argparse.ArgumentParser()
    # into $OUT on the device machine: stdout comes back only as its last 12,000 characters, which torch.compile's
    # autotuning log can fill (lease 6 lost all but the last train_throughput row that way)
    ap.add_argument("--out", default=os.path.join(os.environ.get("OUT", "."), "gpu_lease.json"))
    ap.add_argument("--sections", default="sim,encoder,env,train,validate")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--watchdog", type=float, default=0, help="dump all stacks and exit after this many seconds (0: off)")
    ap.add_argument("--verbose", action="store_true", help="Warp's module load/compile messages")
    args = ap.parse_args()
    if args.watchdog > 0:
        import faulthandler

        faulthandler.dump_traceback_later(args.watchdog, exit=True)
    import torch
    import warp as wp

    if not args.verbose:
        wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = not args.verbose
    wp.init()
    from vwarp.train import device_name

    card = device_name("cuda:0" if torch.cuda.is_available() else "cpu")
    res = dict(device=card, warp=wp.__version__, torch=torch.__version__, date=time.strftime("%Y-%m-%d"))
    for name in args.sections.split(","):
        t0 = time.perf_counter()
        try:
            res[name] = SECTIONS[name](args.quick)
        except Exception:
            res[name] = {"error": traceback.format_exc()}
            print(traceback.format_exc(), file=sys.stderr)
        res[f"{name}_seconds"] = time.perf_counter() - t0
        with open(args.out, "w") as f:
            json.dump(res, f, indent=2)
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
