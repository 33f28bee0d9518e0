"""Evaluate a trained policy or a planner on a terrain level, as the paper's Table I: ``python -m vwarp.evaluate``.

Examples::

    python -m vwarp.evaluate --planner op                         # OP on the test terrain (hmmwv), 50 trials
    python -m vwarp.evaluate --planner mppi --trials 10 --planner-opt samples=64
    python -m vwarp.evaluate --policy runs/hmmwv_vs_s0 --json vs.json --save-rollouts vs.npz
    python -m vwarp.evaluate --planner np --terrain train:40 --preset v4w
    python -m vwarp.evaluate --planner wmvct --terrain mymap.png --extent 31.5,31.5 --z-range 0,7
    python -m vwarp.evaluate --planner lookahead --terrain dem.tif --nodata-fill 0
    python -m vwarp.evaluate --policy runs/hmmwv_vs_s0 --backend newton --trials 10 --device cpu

``--terrain``: ``test`` (the named test set at its evaluation level, as the paper; the default, except that a
policy evaluates on its run's own evaluation terrain, ``python -m vwarp.train --eval-terrain``), ``test:<level>``,
``train`` / ``train:<level>`` (default level: the set's ``eval_level``; for a policy trained with ``--train-map``, the
levels of its map; with ``--train-tiles``, the levels of its tiled rock field, starts and goals around its centre), or an elevation-map file
(``.npy`` or (Geo)TIFF heights in m, or a grayscale ``.png``/``.bmp``; :func:`vwarp.terrain.load_map`) with
``--extent SX,SY`` (m; a GeoTIFF in a metric CRS gives its own) and, for images, ``--z-range ZMIN,ZMAX`` (m);
``--map-layout xy|north-up`` says how the file's rows lie (default: north-up for TIFF, rows along +x for the
others) and ``--nodata-fill Z`` fills cells without data with the height Z m. A file is played as the level
``I_N`` of weight 1 (a two-level set with a flat ``I_0``; heights relative to the map's lowest point,
:func:`vwarp.terrain.map_terrain`).

One trial = the first episode of one of ``--trials`` envs that start together (start/goal from ``--seed``;
the default 12345 is the seed of the periodic test evaluation of ``python -m vwarp.train``). Prints the
Table I row: successes/trials, traversal time of the successful trials (mean +- std, s), |roll| and
|pitch| (mean +- variance, deg, over every step of every trial). ``--json`` writes those numbers (keys
``method, trials, successes, time_mean, time_std, roll_mean, roll_var, pitch_mean, pitch_var``, NaN as
null, plus ``outcomes``, ``time_var`` (s^2: the paper's Table I most likely prints its time spread as a variance)
and the set-up); ``--save-rollouts`` writes the trajectories
in the viewer's format (:mod:`vwarp.rollout`; ``python -m vwarp.view --rollout PATH`` plays it).

``--backend newton`` runs the trials on the Newton multibody reference of the same vehicle
(:mod:`vwarp.newton_ref`; needs newton and mujoco-warp) instead of vwarp's simulator: the same env,
observations, reward and start/goal draws (sim-to-sim transfer). It is slow: 50 hmmwv trials of a trained
policy on the test terrain took 141 s on a shared 2-core CPU (about 0.7 s per 0.1 s control step of all 50;
vwarp: 6 s).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import zipfile
from collections import Counter
from dataclasses import fields
from pathlib import Path

PRESETS = ("hmmwv", "v4w")
BACKENDS = ("vwarp", "newton")  # as vwarp.env.nav_env.BACKENDS (not imported here: that pulls in torch and warp)
DEFAULT_SEED = 12345


class EvaluateError(ValueError):
    """Bad input to the evaluation (reported without a traceback by :func:`main`)."""


# ---------------------------------------------------------------------------------------------- inputs
def _parse_value(v: str):
    low = v.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return v


def parse_planner_options(items) -> dict:
    """``["samples=64", "lam=0.1"]`` -> ``{"samples": 64, "lam": 0.1}`` (ints, floats, true/false, none)."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise EvaluateError(f"--planner-opt takes KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip()] = _parse_value(v.strip())
    return out


def build_terrain(spec: str, preset: str, device, extent=None, z_range=None, layout=None, nodata_fill=None, train_map: dict | None = None, train_tiles: int = 1):
    """Parse a ``--terrain`` spec; returns ``(TerrainSet, level, description)``.

    ``extent``, ``z_range``, ``layout`` and ``nodata_fill`` describe a map file (:func:`vwarp.terrain.load_map`).
    ``train_map``: the :class:`vwarp.terrain.MapFile` record of a policy trained on a map file
    (``python -m vwarp.train --train-map``): ``train`` / ``train:<level>`` then name the levels of that map.
    ``train_tiles`` > 1: a policy trained on a tiled rock field (``python -m vwarp.train --train-tiles``): ``train`` /
    ``train:<level>`` then name the levels of that field (the starts and goals around its centre).
    """
    from .terrain import NAMED_TERRAINS, load_map, map_terrain, named_terrain

    spec = str(spec)
    name, _, lv = spec.partition(":")
    if name in NAMED_TERRAINS:
        if extent is not None or z_range is not None or layout is not None or nodata_fill is not None:
            raise EvaluateError(
                f"--extent, --z-range, --map-layout and --nodata-fill describe an elevation-map file; the named terrain {name!r} has its own"
            )
        if name == "train":
            from .terrain import training_terrain, training_terrain_name

            try:
                terrain = training_terrain(preset, device, train_map, train_tiles)
            except ValueError as e:
                raise EvaluateError(f"the policy's training map: {e}") from None
            label = training_terrain_name(train_map, train_tiles)
        else:
            terrain, label = named_terrain(name, preset, device=device), name
        if lv == "":
            level = NAMED_TERRAINS[name].eval_level
        else:
            try:
                level = int(lv)
            except ValueError:
                raise EvaluateError(f"bad terrain spec {spec!r}: the level after ':' must be an integer") from None
        if not 0 <= level < terrain.num_levels:
            raise EvaluateError(f"bad terrain spec {spec!r}: level {level} outside [0, {terrain.num_levels - 1}] of the {name!r} set")
        return terrain, level, f"{label}:{level}"
    path = Path(spec)
    if not path.is_file():
        if path.exists():
            raise EvaluateError(f"--terrain {spec!r} is not a file")
        raise EvaluateError(f"unknown terrain {spec!r}: expected test, val, train (each optionally :<level>) or an elevation-map file (no such file)")
    if extent is None and path.suffix.lower() not in (".tif", ".tiff"):
        raise EvaluateError(f"--terrain {spec} is a map file: give its size in metres with --extent SX,SY")
    try:
        m = load_map(path, extent=extent, z_range=z_range, layout=layout, nodata_fill=nodata_fill)
    except ValueError as e:
        raise EvaluateError(f"cannot load terrain {spec}: {e}") from None
    from .env.patch import coarse_map_warning

    warning = coarse_map_warning(m, preset)
    if warning:
        print(f"warning: --terrain: {warning}", file=sys.stderr)
    return map_terrain(m, num_levels=2, device=device), 1, str(path)


def check_task_fits(task, terrain) -> None:
    """Refuse a map too small for the preset's start/goal geometry."""
    hx, hy = 0.5 * terrain.size_x, 0.5 * terrain.size_y
    if task.layout == "circle":
        need = task.circle_radius
        if need >= min(hx, hy):
            raise EvaluateError(
                f"the map ({terrain.size_x:g} x {terrain.size_y:g} m) is too small for the {task.preset} task: starts and goals lie on a "
                f"circle of radius {need:g} m around the centre, so both sides must exceed {2 * need:g} m"
            )
    else:
        if task.course_half_length >= hx or task.course_half_width >= hy:
            raise EvaluateError(
                f"the map ({terrain.size_x:g} x {terrain.size_y:g} m) is too small for the {task.preset} course: starts and goals at "
                f"x = +-{task.course_half_length:g} m, y within +-{task.course_half_width:g} m"
            )


def resolve_device(device: str | None) -> str:
    import warp as wp

    from .train import default_device

    dev = device or default_device()
    if dev == "cuda":
        dev = "cuda:0"
    try:
        wp.get_device(dev)
    except Exception:
        raise EvaluateError(f"unknown or unavailable device {dev!r} (Warp sees: {', '.join(str(d) for d in wp.get_devices())})") from None
    return dev


# ---------------------------------------------------------------------------------------------- policies
def resolve_policy(path) -> tuple[Path, dict | None]:
    """``RUN_DIR_OR_CHECKPOINT`` -> (checkpoint file, the run's config.json as a dict or None)."""
    from .train import latest_checkpoint

    p = Path(path)
    if p.is_dir():
        ck = latest_checkpoint(p)
        if ck is None:
            raise EvaluateError(f"{p} holds no checkpoints (expected {p / 'checkpoints' / 'model_<it>.pt'})")
        cfg_path = p / "config.json"
    elif p.is_file():
        ck = p
        cfg_path = next((c for c in (p.parent.parent / "config.json", p.parent / "config.json") if c.is_file()), None)
    else:
        raise EvaluateError(f"--policy {path}: no such run directory or checkpoint file")
    cfg = None
    if cfg_path is not None and cfg_path.is_file():
        try:
            cfg = json.loads(cfg_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise EvaluateError(f"cannot read the run's configuration {cfg_path}: {e}") from None
    return ck, cfg


def policy_settings(blob: dict, cfg: dict | None):
    """The :class:`~vwarp.train.TrainSettings` of a checkpoint (from config.json, else its metadata).

    Raises :class:`EvaluateError` when the checkpoint's metadata contradicts ``cfg`` (a checkpoint copied beside another
    run's config.json): preset, sampler, action repeat or the run-shape hash its run recorded."""
    from .train import LEGACY_SETTINGS, TrainSettings

    names = {f.name for f in fields(TrainSettings)}
    meta = blob.get("meta") or {}
    if cfg is not None and isinstance(cfg.get("settings"), dict):
        s = TrainSettings(**{**LEGACY_SETTINGS, **{k: v for k, v in cfg["settings"].items() if k in names}})
        have = dict(preset=s.preset, sampler=s.sampler, action_repeat=int(s.action_repeat), config_id=s.config_id())
        recorded = {k: meta[k] for k in ("preset", "sampler", "config_id") if k in meta}
        if meta:  # (a run records its action repeat in its checkpoints only when it is not 1)
            recorded["action_repeat"] = int(meta.get("action_repeat", 1))
        differ = [f"{k} {recorded[k]} (config.json: {have[k]})" for k in recorded if recorded[k] != have[k]]
        if differ:
            raise EvaluateError(f"the checkpoint is not of the run whose config.json lies beside it: it records {'; '.join(differ)}; "
                                "keep each checkpoint in its own run directory")
    else:
        s = TrainSettings(preset=meta.get("preset", "hmmwv"), sampler=meta.get("sampler", "vs"), action_repeat=int(meta.get("action_repeat", 1)))
    return s


def load_policy(policy, device: str | None = None):
    """A policy to evaluate or export: ``(checkpoint file, config.json dict or None, checkpoint contents, TrainSettings,
    frozen SWAE encoder on the torch side of ``device``)`` from ``RUN_DIR_OR_CHECKPOINT``; :class:`EvaluateError` for a
    missing, corrupt or foreign checkpoint, a config.json of another run, or an encoder other than the policy's."""
    import warp as wp

    from .learn.checkpoint import CheckpointError, load_checkpoint

    ckpt, cfg = resolve_policy(policy)
    if not zipfile.is_zipfile(ckpt):  # torch.save writes zip archives; anything else is damaged or foreign
        raise EvaluateError(f"cannot read checkpoint {ckpt}: the file is corrupt or truncated, or not a PyTorch checkpoint")
    try:
        blob = load_checkpoint(ckpt)
    except CheckpointError as e:
        raise EvaluateError(str(e)) from None
    if "actor_state_dict" not in blob:
        raise EvaluateError(f"{ckpt} holds no policy (no 'actor_state_dict'); is it a vwarp training checkpoint?")
    settings = policy_settings(blob, cfg)
    from .encoders.swae import other_encoder, policy_encoder

    preset = settings.preset
    dev_t = wp.device_to_torch(resolve_device(device))
    try:
        encoder = policy_encoder(preset, getattr(settings, "encoder", None), device=dev_t)
    except (FileNotFoundError, ValueError) as e:
        raise EvaluateError(f"the policy needs its SWAE encoder ({getattr(settings, 'encoder', None) or 'the shipped one of preset ' + repr(preset)}): {e}") from None
    ids = other_encoder(blob, encoder)
    if ids:
        which = f"the encoder file {settings.encoder}" if getattr(settings, "encoder", None) else f"the shipped {preset} encoder"
        raise EvaluateError(f"{ckpt} was trained with SWAE encoder {ids[0]}, but {which} is {ids[1]}; its observations would differ")
    return ckpt, cfg, blob, settings, encoder


def load_policy_actor(env, ckpt: Path, settings, blob: dict, from_config: bool = True):
    """Rebuild the actor with rsl-rl from ``settings`` on ``env`` and load the checkpoint's actor weights.
    ``from_config``: whether ``settings`` come from the run's config.json (else from the checkpoint's metadata, which
    does not record the observation options: the error message then says so).

    Only ``actor_state_dict`` is loaded (``VwarpRunner.load`` would also restore the training sampler and
    score accumulator, whose shapes follow the training run's env count). Returns ``act(obs, env)``.
    """
    from .eval.trials import policy_actor

    runner = policy_runner(env, ckpt, settings, blob, from_config)
    act = policy_actor(runner.get_inference_policy(device=str(env.device)), settings.action_repeat)
    if not settings.height_scan_obs:
        return act

    def act_with_scan(obs, env):
        if not env.height_scan_obs:  # another env than the one loaded on (e.g. the viewer's live env of another size)
            env.height_scan_obs = True
            obs = env.get_observations()
        return act(obs, env)

    return act_with_scan


def policy_runner(env, ckpt: Path, settings, blob: dict, from_config: bool = True):
    """An rsl-rl runner on ``env`` rebuilt from ``settings`` with the checkpoint's actor weights (see
    :func:`load_policy_actor`); its critic is untrained."""
    import contextlib
    import io

    from .learn.runner import VwarpRunner
    from .train import rsl_rl_config

    cfg = rsl_rl_config(settings)
    if "height_scan" in cfg["obs_groups"]["actor"]:
        env.height_scan_obs = True  # the env computes the group only for a policy that reads it
    with contextlib.redirect_stdout(io.StringIO()):
        runner = VwarpRunner(env, cfg, log_dir=None, device=str(env.device), meta={})
    try:
        runner.alg.load({"actor_state_dict": blob["actor_state_dict"]}, {"actor": True}, True)
    except (RuntimeError, KeyError, TypeError) as e:
        lines = [ln.strip() if len(ln.strip()) <= 160 else ln.strip()[:157] + "..." for ln in str(e).splitlines() if ln.strip()]
        detail = "; ".join(lines[1:3] if len(lines) > 1 else lines) + (f" (and {len(lines) - 3} more)" if len(lines) > 3 else "")
        hint = "" if from_config else (" (no config.json was found beside it, so the network was rebuilt from the checkpoint's metadata, which does not "
                                       "record observation options such as --relief-obs or --height-scan-obs: keep the checkpoint in its run directory)")
        raise EvaluateError(f"{ckpt} does not match the policy network of its configuration: {detail}{hint}") from None
    return runner


# ---------------------------------------------------------------------------------------------- evaluation
def planner_key(name: str) -> str:
    """The registry key of planner ``name`` (case-insensitive); :class:`EvaluateError` for an unknown one."""
    from .planners import planner_key as registry_key

    try:
        return registry_key(name)
    except ValueError as e:
        raise EvaluateError(str(e)) from None


def _outcome_line(res) -> str:
    """``outcomes: success 28, timeout 13, ...`` of a :class:`~vwarp.eval.trials.TrialResult`, most common first."""
    return "outcomes: " + ", ".join(f"{k} {v}" for k, v in Counter(res.outcomes or []).most_common())


def run_evaluation(
    planner: str | None = None,
    policy: str | None = None,
    terrain: str | None = None,
    trials: int = 50,
    seed: int = DEFAULT_SEED,
    device: str | None = None,
    preset: str | None = None,
    extent=None,
    z_range=None,
    map_layout=None,
    nodata_fill=None,
    save_rollouts=None,
    planner_options: dict | None = None,
    method: str | None = None,
    backend: str = "vwarp",
    train_map: dict | None = None,
    train_tiles: int = 1,
) -> dict:
    """Evaluate one planner (by name) or one policy (run directory or checkpoint); the Python side of the CLI.

    Returns a dict: ``result`` (:class:`~vwarp.eval.trials.TrialResult`), ``preset``, ``terrain``
    (resolved spec), ``level``, ``seed``, ``device``, ``backend``, ``wall_s``, ``terrain_spec``, ``train_map`` and ``train_tiles`` (what
    to pass on to evaluate another controller on the same ground), and ``planner`` (the planner object) or
    ``checkpoint``. ``terrain`` None: the policy's own evaluation terrain (``python -m vwarp.train --eval-terrain``; a
    run on a map file evaluates on its map), else ``"test"``. ``train_map``: a :class:`vwarp.terrain.MapFile` record that
    ``train`` / ``train:<level>`` name for a planner (a policy trained on a map file brings its own); ``train_tiles``
    likewise the tiles of a tiled training field (``vwarp.train --train-tiles``; a policy brings its own). ``extent`` (m), ``z_range`` (m), ``map_layout`` and ``nodata_fill`` (m) describe a map
    file given as ``terrain`` (:func:`vwarp.terrain.load_map`). ``backend``: ``"vwarp"`` or ``"newton"`` (the vehicle physics of the env, see
    :class:`~vwarp.env.nav_env.TerrainNavEnv`). Raises :class:`EvaluateError` for bad input.
    """
    if (planner is None) == (policy is None):
        raise EvaluateError("give exactly one of --policy and --planner")
    if int(trials) != trials or trials < 1:
        raise EvaluateError(f"--trials must be a positive integer, got {trials}")
    if preset is not None and preset not in PRESETS:
        raise EvaluateError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if backend not in BACKENDS:
        raise EvaluateError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    from .env.nav_env import TerrainNavEnv
    from .eval.rollouts import RolloutRecorder
    from .eval.trials import run_trials
    from .learn.checkpoint import CheckpointError, load_checkpoint

    info: dict = {}
    encoder = False
    if planner is not None:
        from .planners import make_planner, planner_options as valid_options

        key = planner_key(planner)
        opts = dict(planner_options or {})
        if "seed" in valid_options(key) and "seed" not in opts:
            opts["seed"] = int(seed)
        try:
            plan = make_planner(key, **opts)
        except (ValueError, TypeError) as e:
            raise EvaluateError(str(e)) from None
        preset = preset or "hmmwv"
        name = method or key
        info["planner"] = plan
    else:
        ckpt, cfg, blob, settings, encoder = load_policy(policy, device)
        if preset is not None and preset != settings.preset:
            raise EvaluateError(f"--preset {preset} differs from the policy's preset {settings.preset}")
        preset = settings.preset
        name = method or f"policy ({settings.sampler})"
        info["checkpoint"] = str(ckpt)
    dev = resolve_device(device)
    train_tiles = int(train_tiles or 1)
    if train_map is not None and train_tiles > 1:
        raise EvaluateError("train_map and train_tiles exclude each other: a training map file is one map, the tiles tile the rock testbed")
    if policy is not None:
        if train_map is not None or train_tiles != 1:
            raise EvaluateError("train_map and train_tiles name a planner's training terrain; a policy brings its own")
        train_map = getattr(settings, "train_map", None)
        train_tiles = int(getattr(settings, "train_tiles", 1) or 1)
    if terrain is None:
        terrain = (getattr(settings, "eval_terrain", None) if policy is not None else None) or "test"
    terrain_set, level, desc = build_terrain(terrain, preset, dev, extent=extent, z_range=z_range, layout=map_layout, nodata_fill=nodata_fill, train_map=train_map, train_tiles=train_tiles)
    from .env.task import task_config

    check_task_fits(task_config(preset), terrain_set)
    try:
        env = TerrainNavEnv(int(trials), preset=preset, terrain=terrain_set, device=dev, encoder=encoder, fixed_level=level, seed=int(seed), backend=backend)
    except ImportError as e:
        raise EvaluateError(str(e)) from None
    if planner is not None:
        act = info["planner"]
        try:
            act.reset(env)  # loads what the planner needs (e.g. WMVCT's roll/pitch model) before the trials
        except (FileNotFoundError, ValueError) as e:
            raise EvaluateError(f"planner {act.name}: {e}") from None
    else:
        act = load_policy_actor(env, ckpt, settings, blob, from_config=cfg is not None)
    rec = RolloutRecorder(env) if save_rollouts else None
    t0 = time.time()
    try:
        res = run_trials(env, rec.wrap(act) if rec else act, name, record=rec.record if rec else None)
    finally:
        if rec is not None:
            rec.detach()
    wall = time.time() - t0
    if rec is not None:
        try:
            info["rollouts"] = str(rec.save(save_rollouts, res, method=name, terrain=desc))
        except OSError as e:  # checked before the trials; the disk filled or the folder went since: keep the results
            info["rollouts_error"] = f"cannot write --save-rollouts {save_rollouts} ({e.strerror or e})"
    info.update(result=res, preset=preset, terrain=desc, level=level, seed=int(seed), device=dev, backend=backend, wall_s=wall, terrain_spec=str(terrain), train_map=train_map, train_tiles=train_tiles)
    return info


def result_json(info: dict) -> dict:
    """The ``--json`` content: the Table I numbers (NaN as null) plus the set-up."""
    d = info["result"].to_dict()
    d = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}
    d.update(preset=info["preset"], terrain=info["terrain"], level=info["level"], seed=info["seed"], device=info["device"], backend=info.get("backend", "vwarp"))
    if "planner" in info:
        d["planner_options"] = info["planner"].options()
    if "checkpoint" in info:
        d["checkpoint"] = info["checkpoint"]
    return d


def parse_args(argv=None):
    from .cli import HelpFormatter, add_map_file_args

    ap = argparse.ArgumentParser(prog="python -m vwarp.evaluate", description="Evaluate a policy or planner: the paper's Table I row.", formatter_class=HelpFormatter)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--policy", metavar="RUN_DIR_OR_CHECKPOINT", help="a run directory of python -m vwarp.train (its latest checkpoint) or a checkpoint file")
    g.add_argument("--planner", help="op, np, wmvct, mppi or lookahead")
    ap.add_argument("--terrain", default=None, help="test | val | train (each optionally :<level>; val: the test recipe on another rock layout) | an elevation-map file (default: test; for --policy the run's evaluation terrain, e.g. the map of a run trained with --train-map; train for a run trained with --train-tiles: its tiled field)")
    ap.add_argument("--trials", type=int, default=50, help="episodes (start/goal pairs), all run at once")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the start/goal sampling (and of MPPI's noise)")
    ap.add_argument("--device", default=None, help="cpu, cuda, cuda:0 (default: CUDA if available)")
    ap.add_argument("--preset", default=None, help="hmmwv or v4w (default: the policy's, or hmmwv for planners)")
    add_map_file_args(ap, "--terrain")
    ap.add_argument("--planner-opt", action="append", default=[], metavar="KEY=VALUE", help="planner option (repeatable), e.g. samples=64")
    ap.add_argument("--json", default=None, metavar="PATH", help="write the metrics as JSON")
    ap.add_argument("--save-rollouts", default=None, metavar="PATH", help="write the trajectories for python -m vwarp.view (.npz, appended if missing)")
    ap.add_argument("--torch-threads", type=int, default=None, help="torch intra-op threads (1 is fastest for small batches on a busy CPU)")
    ap.add_argument("--method", default=None, help="name of the row (default: the planner's name, or 'policy (<sampler>)')")
    ap.add_argument("--backend", default="vwarp", choices=BACKENDS, help="vehicle physics: vwarp's simulator or the Newton multibody reference (needs newton, mujoco-warp)")
    ap.add_argument("--compare", default=None, metavar="PLANNER", help="also run this planner (its default options; e.g. op: straight-to-goal) on the same trials and print the paired comparison: the trials only one of the two reached and the exact sign test (JSON: compare)")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from .eval.trials import TABLE_HEADER
    from .learn.checkpoint import CheckpointError

    if args.torch_threads is not None:
        if args.torch_threads < 1:
            print(f"error: --torch-threads must be a positive integer, got {args.torch_threads}", file=sys.stderr)
            return 2
        import torch

        torch.set_num_threads(args.torch_threads)
    from .cli import map_file_options, output_file_error

    if args.policy is not None and args.planner_opt:
        print("error: --planner-opt sets a planner's options; it does not apply to --policy", file=sys.stderr)
        return 2

    rollouts = args.save_rollouts
    if rollouts is not None and not str(rollouts).endswith(".npz") and not Path(rollouts).is_dir():
        rollouts = str(rollouts) + ".npz"  # what the recorder writes
    for option, path in (("--json", args.json), ("--save-rollouts", rollouts)):
        err = path is not None and output_file_error(path, option, replace=option == "--save-rollouts")
        if err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    try:
        if args.compare is not None:
            try:
                planner_key(args.compare)  # before the main evaluation, not after it
            except EvaluateError as e:
                raise EvaluateError(f"--compare: {e}") from None
        try:
            map_opts = map_file_options(args)
        except ValueError as e:
            raise EvaluateError(str(e)) from None
        extent, z_range = map_opts.get("extent"), map_opts.get("z_range")
        info = run_evaluation(
            planner=args.planner, policy=args.policy, terrain=args.terrain, trials=args.trials, seed=args.seed, device=args.device,
            preset=args.preset, extent=extent, z_range=z_range, map_layout=args.map_layout, nodata_fill=args.nodata_fill, save_rollouts=rollouts,
            planner_options=parse_planner_options(args.planner_opt), method=args.method, backend=args.backend,
        )
        base = None
        if args.compare:
            # the same terrain, level, trials and start/goal seed: trial i of both starts from the same pose
            base = run_evaluation(
                planner=args.compare, terrain=info["terrain_spec"], train_map=info["train_map"], train_tiles=info["train_tiles"], trials=args.trials, seed=args.seed, device=args.device, preset=info["preset"],
                extent=extent, z_range=z_range, map_layout=args.map_layout, nodata_fill=args.nodata_fill, backend=args.backend,
            )
    except (EvaluateError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    res = info["result"]
    on = "" if info["backend"] == "vwarp" else f", {info['backend']} backend"
    print(f"{info['preset']} on {info['terrain']}, {res.trials} trials, seed {info['seed']}, {info['device']}{on} ({info['wall_s']:.1f} s)")
    print(TABLE_HEADER)
    print(res.row())
    print(_outcome_line(res))
    out = result_json(info)
    if base is not None:
        from .eval.trials import describe_paired, paired_comparison

        b = base["result"]
        paired = paired_comparison(res, b)
        print(b.row())
        print(_outcome_line(b))
        print("paired: " + describe_paired(paired, res.method, b.method))
        out["compare"] = dict(result_json(base), paired=paired)
    code = 0
    if args.json:
        p = Path(args.json)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(out, indent=2))
            print(f"metrics  : {p}")
        except OSError as e:  # checked before the trials; the disk filled or the folder went since: print what it would hold
            print(json.dumps(out, indent=2))
            print(f"error: cannot write --json {p} ({e.strerror or e}); its content is printed above", file=sys.stderr)
            code = 1
    if info.get("rollouts"):
        print(f"rollouts : {info['rollouts']}  (python -m vwarp.view --rollout {info['rollouts']})")
    if info.get("rollouts_error"):
        print(f"error: {info['rollouts_error']}", file=sys.stderr)
        code = 1
    return code


if __name__ == "__main__":
    sys.exit(main())
