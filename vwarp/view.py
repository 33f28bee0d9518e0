"""Web viewer: ``python -m vwarp.view [--run RUN_DIR | --rollout FILE | --checkpoint CKPT | --demo]``.

Examples::

    python -m vwarp.view --demo                               # straight-to-goal on a generated terrain
    python -m vwarp.view --run runs/v4w_vs                    # a run: its policy, its curriculum heatmap
    python -m vwarp.view --checkpoint runs/v4w_vs/checkpoints/model_59.pt --level 40
    python -m vwarp.view --rollout rollout.npz                # a recorded rollout (no simulator needed to view)
    python -m vwarp.view --demo --save-rollout demo.npz       # also write the demo's recording
    python -m vwarp.view --demo --terrain site_dem.tif        # straight-to-goal on your own elevation map
    python -m vwarp.view --run runs/v4w_vs --terrain map.png --extent 3.1,1.3 --z-range 0,0.3   # the policy on it

It serves on 127.0.0.1:8080 (``--host 0.0.0.0`` to expose it on every interface; viser's own default)
and prints the URL to open. The page shows the terrain of any level (slider), the recorded vehicles
(episode picker, side-by-side layout), trajectories coloured by speed or reward, playback controls,
plots of roll / pitch / speed / reward, a live mode that runs the straight-to-goal planner (and the
policy, when one is loaded) on the chosen level, the curriculum heatmap of a run, and buttons that save
the rollout (.npz) or the animated scene (.viser for viser's player, .html standalone) for sharing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def parse_args(argv=None):
    from .cli import HelpFormatter, add_map_file_args

    ap = argparse.ArgumentParser(prog="python -m vwarp.view", description="Web viewer (viser) for vwarp terrains, rollouts, policies and training runs.", formatter_class=HelpFormatter)
    src = ap.add_argument_group("what to show (at least one)")
    src.add_argument("--run", metavar="RUN_DIR", help="a training run directory (config.json, metrics.csv, checkpoints/)")
    src.add_argument("--rollout", metavar="FILE", help="a rollout .npz written by vwarp.rollout.record_rollout")
    src.add_argument("--checkpoint", metavar="CKPT", help="a policy checkpoint (model_<it>.pt); default with --run: its latest")
    src.add_argument("--demo", action="store_true", help="the straight-to-goal planner on a generated terrain (nothing trained needed)")
    ap.add_argument("--host", default="127.0.0.1", help="interface to bind (0.0.0.0 exposes the viewer on every interface)")
    ap.add_argument("--port", type=int, default=8080, help="port (the next free one is taken if busy)")
    ap.add_argument("--preset", default=None, help="v4w or hmmwv (default: the run's / checkpoint's / rollout's, else v4w)")
    ap.add_argument("--terrain", default="train", help="terrain of --run/--checkpoint: train (a run's own training map if it trained on one, its tiled field if it trained with --train-tiles), test, val, or an elevation-map file (also with --demo: levels from flat ground to the map)")
    add_map_file_args(ap, "--terrain")
    ap.add_argument("--level", type=int, default=None, help="level to record and show first (default: the demo's 60 %% level, the terrain's evaluation level, the map itself for a map file)")
    ap.add_argument("--episodes", type=int, default=4, help="vehicles side by side in the initial recording and the live mode")
    ap.add_argument("--steps", type=int, default=None, help="record at most this many steps (default: until every episode ends)")
    ap.add_argument("--no-record", action="store_true", help="do not record an initial rollout for --run/--checkpoint")
    ap.add_argument("--save-rollout", metavar="FILE", help="also write the initial recording to this .npz")
    ap.add_argument("--out-dir", default=".", help="where the viewer's save buttons write files")
    ap.add_argument("--device", default="cpu", help="Warp/torch device of the simulator")
    ap.add_argument("--seed", type=int, default=0, help="seed of start/goal sampling")
    ap.add_argument("--lighting", default="fast", choices=("fast", "studio"), help="fast: hemisphere light (quick in software WebGL); studio: viser's HDRI environment map")
    return ap.parse_args(argv)


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def build_app(args):
    """Everything the arguments ask for, as a started :class:`~vwarp.viewer.app.ViewerApp`."""
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    wp.init()

    from .rollout import load_rollout, record_rollout
    from .terrain import NAMED_TERRAINS, named_terrain
    from .train import straight_to_goal
    from .viewer import sources as S
    from .viewer.app import Controller, ViewerApp

    rollouts = []
    rollout = None
    if args.rollout:
        rollout = load_rollout(args.rollout)
        rollouts.append((Path(args.rollout).name, rollout))

    cfg = None
    metrics = None
    ckpt = args.checkpoint
    if args.run:
        run = Path(args.run)
        cfg = S.run_config(run)
        if (run / "metrics.csv").is_file():
            metrics = run / "metrics.csv"
        else:
            print(f"note: {run} has no metrics.csv yet (no curriculum heatmap)")
        if ckpt is None:
            ck = S.latest_checkpoint(run)
            ckpt = str(ck) if ck is not None else None
            if ckpt is None:
                print(f"note: {run} has no checkpoint yet (live mode offers the planner only)")
    if ckpt and cfg is None:  # a checkpoint alone: its run's config.json (as evaluate finds it), which names its training terrain
        from .evaluate import resolve_policy

        cfg = resolve_policy(ckpt)[1]
    own = None  # the preset of what is shown: the run's, the checkpoint's, else the rollout's
    if cfg is not None:
        own = cfg.get("settings", {}).get("preset")
    if own is None and ckpt:
        own = S.checkpoint_preset(ckpt)
    if own is None and rollout is not None:
        own = rollout.preset or None
    if args.preset is not None and own is not None and args.preset != own:
        what = "--run" if args.run else "--checkpoint" if ckpt else "--rollout"
        raise ValueError(f"--preset {args.preset} differs from the {own} preset of {what} (leave --preset out to take its own)")
    preset = args.preset or own or "v4w"

    terrain, terrain_name, level = None, "", args.level
    if args.terrain not in NAMED_TERRAINS and (args.demo or args.run or ckpt):  # an elevation-map file
        from .cli import map_file_options
        from .evaluate import check_task_fits
        from .env.task import task_config
        from .terrain import load_map, map_terrain

        m = load_map(args.terrain, **map_file_options(args))
        check_task_fits(task_config(preset), m)
        from .env.patch import coarse_map_warning

        warning = coarse_map_warning(m, preset)
        if warning:
            print(f"warning: --terrain: {warning}")
        terrain = map_terrain(m, device=args.device)
        terrain_name = Path(args.terrain).name
        if level is None:
            level = terrain.num_levels - 1  # the map itself
    elif args.demo:
        terrain = S.demo_terrain(preset, seed=args.seed, device=args.device)
        terrain_name = "demo"
        if level is None:
            level = int(round(0.6 * (terrain.num_levels - 1)))
    elif args.run or ckpt:
        if args.terrain == "train":  # the run's own levels: a map file (train --train-map) or a tiled field (--train-tiles)
            from .terrain import training_terrain

            st = (cfg or {}).get("settings", {})
            terrain = training_terrain(preset, args.device, st.get("train_map"), int(st.get("train_tiles", 1) or 1))
        else:
            terrain = named_terrain(args.terrain, preset, device=args.device)
        terrain_name = args.terrain
        if level is None and rollout is None:
            level = NAMED_TERRAINS[args.terrain].eval_level
    elif rollout is not None and level is None:
        level = int(rollout.level[0])
    elif rollout is not None:
        # only the file is shown: --level cannot choose another level for it
        recorded = sorted({int(v) for v in list(rollout.level)})
        if level not in recorded:
            raise ValueError(
                f"--level {level}: {args.rollout} was recorded on level {', '.join(map(str, recorded))} (of {rollout.num_levels}); "
                "--level chooses the level to record with --run, --checkpoint or --demo"
            )
    if terrain is not None and level is not None and not 0 <= level < terrain.num_levels:
        raise ValueError(f"--level {level} outside [0, {terrain.num_levels - 1}]")

    controllers = {"straight-to-goal": Controller(straight_to_goal, False)}
    envs = {}
    # the encoder a policy sees the terrain through: the run's own file (train --encoder) or the shipped one
    policy_enc = True

    def policy_env(num_envs, lvl, needs_encoder):
        """An env of ``num_envs`` on level ``lvl``, with the policy's encoder if ``needs_encoder`` (else none)."""
        return S.make_env(preset, terrain, num_envs, lvl, encoder=policy_enc if needs_encoder else False, seed=args.seed, device=args.device)

    if ckpt:
        try:
            encoder_file = ((cfg or {}).get("settings") or {}).get("encoder")
            if encoder_file:
                from .encoders.swae import policy_encoder

                policy_enc = policy_encoder(preset, encoder_file, device=wp.device_to_torch(wp.get_device(args.device)))
            env = policy_env(args.episodes, level or 0, True)
            policy = S.load_policy(ckpt, env, cfg)
        except (ValueError, FileNotFoundError) as e:
            if args.checkpoint:  # asked for explicitly: an error
                raise
            print(f"warning: cannot load the run's policy from {ckpt} ({e}); the live mode offers the planner only")
        else:
            controllers = {"policy": Controller(policy, True), **controllers}
            envs[(args.episodes, True)] = env
    record_policy = "policy" in controllers
    if terrain is not None and (args.demo or (record_policy and not args.no_record and rollout is None)):
        name = "policy" if record_policy and not args.demo else "straight-to-goal"
        key = (args.episodes, controllers[name].needs_encoder)
        env = envs.get(key) or policy_env(args.episodes, level, key[1])
        envs[key] = env
        env.fixed_level = int(level)
        t0 = time.time()
        rec = record_rollout(env, controllers[name].act, steps=args.steps, method=name, terrain_name=terrain_name)
        print(f"recorded {name} on {terrain_name} level {level}: {rec.num_episodes} episode(s), {rec.num_steps} steps in {time.time() - t0:.1f} s")
        if args.save_rollout:
            print(f"rollout written to {rec.save(args.save_rollout)}")
        rollouts.append((f"{name}, level {level}", rec))

    app = ViewerApp(
        args.host,
        args.port,
        terrain=terrain,
        preset=preset,
        rollouts=rollouts,
        controllers=controllers,
        metrics=metrics,
        level=level if not rollouts else None,
        live_envs=args.episodes,
        out_dir=args.out_dir,
        terrain_name=terrain_name,
        lighting=args.lighting,
        env_factory=None if policy_enc is True or terrain is None else policy_env,
    )
    for (n, enc), env in envs.items():
        app.add_live_env(env, enc)
    return app


def host_error(host: str) -> str | None:
    """Why the viewer cannot listen on ``host`` (a name that does not resolve, or an address of no interface of this
    machine), found by binding a socket to one of its addresses on a free port; None if it can. (viser takes any bind
    error for a busy port and tries the next one for ever.)"""
    import socket

    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as e:
        return f"--host {host}: not an address or a name this machine resolves ({e})"
    err = None
    for family, kind, proto, _, addr in infos:
        try:
            with socket.socket(family, kind, proto) as s:
                s.bind(addr)
            return None
        except OSError as e:
            err = e
    return f"--host {host}: cannot listen there ({err.strerror or err}); give an address of this machine, e.g. 127.0.0.1 or 0.0.0.0"


def main(argv=None) -> int:
    args = parse_args(argv)
    if not (args.run or args.rollout or args.checkpoint or args.demo):
        return _fail("nothing to show: pass --demo, --run RUN_DIR, --rollout FILE or --checkpoint CKPT")
    for name in ("episodes", "steps"):
        v = getattr(args, name)
        if v is not None and v < 1:
            return _fail(f"--{name} must be a positive integer, got {v}")
    if not 0 <= args.port <= 65535:
        return _fail(f"--port must lie in [0, 65535], got {args.port}")
    for flag in ("run", "rollout", "checkpoint"):
        p = getattr(args, flag)
        if p and not Path(p).exists():
            return _fail(f"--{flag} {p}: no such file or directory")
    from .cli import output_dir_error, output_file_error
    from .train import PRESET_CHOICES

    if args.preset is not None and args.preset not in PRESET_CHOICES:
        return _fail(f"unknown preset {args.preset!r}; choose one of {', '.join(PRESET_CHOICES)}")
    from .terrain import NAMED_TERRAINS

    if args.terrain not in NAMED_TERRAINS and not Path(args.terrain).is_file():
        return _fail(f"--terrain {args.terrain}: neither a named terrain ({', '.join(sorted(NAMED_TERRAINS))}) nor an elevation-map file")
    if args.terrain not in NAMED_TERRAINS and not (args.demo or args.run or args.checkpoint):
        return _fail("--terrain FILE is driven on by --demo (straight-to-goal) or the policy of --run/--checkpoint; a --rollout brings its own terrain")
    map_flags = [f"--{k.replace('_', '-')}" for k in ("extent", "z_range", "map_layout", "nodata_fill") if getattr(args, k) is not None]
    if map_flags and args.terrain in NAMED_TERRAINS:
        return _fail(f"{', '.join(map_flags)} describe an elevation-map file given as --terrain; {args.terrain!r} is a named terrain")
    if args.demo and args.terrain in NAMED_TERRAINS and args.terrain != "train":
        return _fail(f"--terrain {args.terrain} chooses the named terrain of --run/--checkpoint; --demo generates its own (or drives on a map file given as --terrain)")
    err = ((args.save_rollout and output_file_error(args.save_rollout, "--save-rollout", replace=True))
           or (args.out_dir != "." and output_dir_error(args.out_dir, "--out-dir")) or host_error(args.host))  # (the default ".": only if a save button is pressed)
    if err:
        return _fail(err)
    try:
        app = build_app(args)
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        return _fail(str(e))
    print()
    print(f"vwarp viewer: open {app.url}   (Ctrl-C to stop)")
    if args.host in ("0.0.0.0", "::"):
        print("warning: listening on every interface; anyone who can reach this machine can open the viewer")
    sys.stdout.flush()
    import signal

    def _terminate(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("\nstopping")
    finally:
        app.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
