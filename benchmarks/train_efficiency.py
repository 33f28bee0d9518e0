"""Sample efficiency of the curricula: success on the test terrain against env-steps and wall time.

    python benchmarks/train_efficiency.py [--samplers vs,uniform,manual] [--seeds 0,1,2] [--preset hmmwv]
        [--num-envs 4096] [--iterations 300] [--eval-every 10] [--device cuda:0] [--out benchmarks/results/train_efficiency]
        [--quick]

Trains every (sampler, seed) with ``python -m vwarp.train`` (one run directory each, under ``--out``),
then reads the runs' ``metrics.csv`` and writes ``curves.csv`` (sampler -- the run's label, see below --, seed, iteration, env_steps,
wall_time_s, test_successes, test_trials), ``curves.png`` (test success vs env-steps and vs wall time:
mean over seeds and the min-max spread) and ``summary.json`` (per sampler or label: env-steps and minutes until
the first evaluation with at least ``--target`` successes out of 50 — the paper's VS figure is 32/50 —
and training throughput in env-steps/s including PPO updates). ``--quick`` shrinks everything for a
smoke run on a CPU. Existing run directories are reused (``--resume`` semantics are not used: delete
them to retrain).

    python benchmarks/train_efficiency.py --from-runs DIR [DIR ...] [--out OUT]

trains nothing: it summarises every run directory under each ``DIR`` (any names, e.g. the
``<preset>_<vs|mc|vr>_s<seed>`` runs of ``benchmarks/paper_table.py``), taking sampler, seed and device
from each run's ``config.json`` / ``summary.json``, so one set of GPU runs gives both Table I and these curves. Runs
whose learning settings differ from ``vwarp.train``'s defaults are curves of their own, labelled by the sampler and
those settings (``run_label``: e.g. ``vs vs_beta=1``, ``vs privileged_critic``), so a sweep (``gpu_sweep.sh``) compares
with the default runs beside it. A run
stopped before its summary (a wall-time cap) counts with the evaluations in its ``metrics.csv``. Runs trained side by
side on one card (``gpu_table1.sh``: nine) report per-run throughput and minutes on the shared card: say so with
``--concurrent-runs 9`` (recorded in ``summary.json``).
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def train_runs(samplers, seeds, out: Path, preset: str, num_envs: int, iterations: int, eval_every: int, device: str, eval_trials: int = 50, extra_args=()) -> dict:
    """Train (or reuse) one run per (sampler, seed); returns {(label, seed): run_dir} (``label``: :func:`run_label` of
    the run's settings, the sampler unless ``extra_args`` change what is learnt).

    ``extra_args``: further ``python -m vwarp.train`` arguments (e.g. ``["--max-minutes", "5"]``).
    """
    from vwarp import train

    runs = {}
    wanted = dict(preset=preset, num_envs=num_envs, iterations=iterations, eval_every=eval_every, eval_trials=eval_trials)
    for sampler in samplers:
        for seed in seeds:
            run = out / f"{preset}_{sampler}_s{seed}"
            if (run / "summary.json").is_file():  # a finished run is reused only where it is the run asked for
                st = _run_settings(run)
                differ = [f"{k} {st.get(k)} (asked: {v})" for k, v in wanted.items() if st.get(k) != v]
                if differ:
                    raise SystemExit(f"error: {run} holds a finished run of other settings: {'; '.join(differ)}; use another --out (or move the run away)")
            else:
                argv = ["--sampler", sampler, "--preset", preset, "--seed", str(seed), "--num-envs", str(num_envs), "--iterations", str(iterations),
                        "--eval-every", str(eval_every), "--eval-trials", str(eval_trials), "--device", device, "--run-dir", str(run), "--quiet", *extra_args]
                if run.exists():
                    argv.append("--overwrite")
                rc = train.main(argv)
                if rc != 0:
                    raise SystemExit(f"error: training {sampler} seed {seed} failed (exit code {rc}; vwarp.train's message is above)")
            runs[(run_label(_run_settings(run)), seed)] = run
    return runs


def _run_settings(run: Path) -> dict:
    """The ``settings`` of the run in ``run`` (its ``config.json``); ``SystemExit`` with a clear message if unreadable."""
    try:
        st = json.loads((run / "config.json").read_text())["settings"]
        if not isinstance(st, dict):
            raise TypeError("settings is not an object")
        return st
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"error: {run / 'config.json'} is not a readable vwarp run configuration ({type(e).__name__}: {e})") from None


#: run settings that do not change what a run learns (budget, device, bookkeeping, evaluation): not part of its label.
#: (The sampler leads the label; preset and env count must agree among the runs; the seed is the curve's spread.)
UNLABELLED_SETTINGS = frozenset({"sampler", "preset", "num_envs", "iterations", "seed", "device", "eval_every", "eval_trials", "eval_terrain",
                                 "easy_level", "easy_trials", "save_interval", "encoder_precision", "check_for_nan", "world_size", "max_minutes",
                                 "select_on", "select_trials"})


def run_label(settings: dict) -> str:
    """The curve a run belongs to: its sampler, followed by every learning setting of ``settings`` (a run's
    ``config.json`` "settings") that differs from :class:`vwarp.train.TrainSettings`' default (PPO's update: the default
    on the run's device), as ``key=value`` (``key`` alone for a switched-on flag; an encoder file by its name), sorted;
    e.g. ``"vs"``, ``"vs vs_beta=1"``, ``"uniform privileged_critic"``. A setting an older config lacks has the value
    runs before it had (:data:`vwarp.train.LEGACY_SETTINGS`; PPO's update then 4 minibatches x 5 epochs)."""
    import dataclasses

    from vwarp.train import LEGACY_SETTINGS, TrainSettings, default_ppo_update

    # PPO's update defaults depend on the device (vwarp.train.default_ppo_update): the run's own device decides them
    mini_batches, epochs = default_ppo_update(str(settings.get("device", "cpu")))
    default = TrainSettings(num_mini_batches=mini_batches, num_learning_epochs=epochs)
    settings = {**LEGACY_SETTINGS, "num_mini_batches": 4, "num_learning_epochs": 5, **settings}
    parts = []
    for f in dataclasses.fields(TrainSettings):
        if f.name in UNLABELLED_SETTINGS or f.name not in settings or settings[f.name] == getattr(default, f.name):
            continue
        v = settings[f.name]
        if f.name == "encoder" and isinstance(v, str):
            v = Path(v).name
        parts.append(f.name if v is True else f"{f.name}={v:.12g}" if isinstance(v, float) else f"{f.name}={v}")
    return " ".join([settings["sampler"], *sorted(parts)])


def find_runs(root) -> tuple[dict, dict]:
    """Runs under ``root`` (a directory, or a list of them; run directories hold ``config.json`` and a ``metrics.csv``,
    ``summary.json`` where the run finished): ``({(label, seed): run_dir}, info)`` (``label``: :func:`run_label`, the
    sampler for a run of default settings) where ``info`` has the runs' preset, num_envs, iterations
    (a stopped run's from its last metrics row), device names and which runs were ``stopped`` before their summary
    (e.g. killed by a wall-time cap: they count with the evaluations they made). Raises ``SystemExit`` with a clear
    message when there are none, when two runs share a (label, seed), or when the runs differ in preset or env count
    (their curves would not compare)."""
    from vwarp.train import metrics_rows

    roots = [Path(r) for r in ([root] if isinstance(root, (str, Path)) else root)]
    runs, presets, envs, devices, its, stopped = {}, set(), set(), set(), set(), []
    dirs = [p for r in roots if r.is_dir() for p in sorted(r.iterdir()) if p.is_dir() and not p.name.startswith(".")]  # (not a run set aside by --overwrite)
    for d in dirs:
        if not ((d / "config.json").is_file() and ((d / "summary.json").is_file() or (d / "metrics.csv").is_file())):
            continue
        st = _run_settings(d)
        if st.get("train_map"):
            raise SystemExit(f"error: {d} trained on the map file {st['train_map'].get('path')}, not the paper's training set: its curve does not "
                             "compare with the paper's")
        if (st.get("eval_terrain") or "test") not in ("test", "test:4"):
            raise SystemExit(f"error: {d} evaluated on {st['eval_terrain']!r}, not the paper's test terrain (level 4): its curve does not compare "
                             "with the paper's 32/50")
        key = (run_label(st), int(st["seed"]))
        if key in runs:
            raise SystemExit(f"error: {runs[key]} and {d} are both {key[0]!r} seed {key[1]}; keep one")
        if (d / "summary.json").is_file():
            summary = json.loads((d / "summary.json").read_text())
            its.add(int(summary["iterations"]))
            devices.add(summary.get("device_name") or st["device"])
        else:
            rows = metrics_rows(d)
            if not rows:
                continue  # stopped before its first evaluation: nothing to plot
            its.add(int(rows[-1]["iteration"]))  # iterations completed by its last evaluation
            devices.add(st["device"])
            stopped.append(d.name)
        runs[key] = d
        presets.add(st["preset"])
        envs.add(int(st["num_envs"]))
    if not runs:
        raise SystemExit(f"error: no run with config.json and evaluations (metrics.csv or summary.json) under {', '.join(map(str, roots))}")
    for what, vals in (("presets", presets), ("env counts", envs)):
        if len(vals) > 1:
            raise SystemExit(f"error: the runs under {', '.join(map(str, roots))} mix {what} {sorted(vals)}; their curves do not compare")
    if stopped:
        print(f"note: {len(stopped)} run(s) stopped before their summary, counted with the evaluations they made: {', '.join(stopped)}")
    return runs, dict(preset=presets.pop(), num_envs=envs.pop(), iterations=sorted(its), devices=sorted(devices), stopped=stopped)


def read_curves(runs: dict) -> list[dict]:
    """Rows of all runs' metrics.csv with sampler (the key's label: :func:`run_label`) and seed added."""
    from vwarp.train import metrics_rows

    rows = []
    for (sampler, seed), run in runs.items():
        for r in metrics_rows(run):
            rows.append(dict(sampler=sampler, seed=seed, iteration=int(r["iteration"]), env_steps=int(r["env_steps"]), wall_time_s=float(r["wall_time_s"]),
                             test_successes=int(r["test_successes"]), test_trials=int(r["test_trials"])))
    return rows


def summarise(rows: list[dict], target: int) -> dict:
    """Per sampler (a run's label, :func:`run_label`): env-steps / minutes to reach ``target`` successes (per seed and mean), final successes, throughput."""
    out = {}
    for sampler in sorted({r["sampler"] for r in rows}):
        per_seed = {}
        for seed in sorted({r["seed"] for r in rows if r["sampler"] == sampler}):
            rs = sorted((r for r in rows if r["sampler"] == sampler and r["seed"] == seed), key=lambda r: r["iteration"])
            hit = next((r for r in rs if r["test_successes"] * 50 >= target * r["test_trials"]), None)
            thr = (rs[-1]["env_steps"] - rs[0]["env_steps"]) / max(rs[-1]["wall_time_s"] - rs[0]["wall_time_s"], 1e-9) if len(rs) > 1 else None
            per_seed[seed] = dict(env_steps_to_target=hit["env_steps"] if hit else None, minutes_to_target=hit["wall_time_s"] / 60 if hit else None,
                                  final_successes=rs[-1]["test_successes"], final_trials=rs[-1]["test_trials"], train_env_steps_per_s=thr)
        reached = [v["env_steps_to_target"] for v in per_seed.values() if v["env_steps_to_target"] is not None]
        mins = [v["minutes_to_target"] for v in per_seed.values() if v["minutes_to_target"] is not None]
        out[sampler] = dict(seeds=per_seed, seeds_reaching_target=len(reached), mean_env_steps_to_target=float(np.mean(reached)) if reached else None,
                            mean_minutes_to_target=float(np.mean(mins)) if mins else None)
    return out


def seed_table(rows: list[dict], sampler: str) -> dict:
    """One sampler's evaluations as arrays over (seed, evaluation): ``iterations`` (each column's first), ``env_steps``
    (the mean over the seeds evaluated there), ``successes`` (of 50, NaN where a seed has no evaluation in the column),
    ``wall_min`` and ``complete`` (every seed evaluated there).

    A column gathers at most one evaluation per seed, those within three quarters of the usual spacing of evaluations
    (the median gap between a seed's consecutive ones) after the column's first: runs stopped by a wall-time budget a
    few iterations apart and then resumed evaluate at 42, 52, ..., 44, 54, ... and 48, 58, ...; those are one column
    each, not columns that every seed but one misses."""
    mine = [r for r in rows if r["sampler"] == sampler]
    seeds = sorted({r["seed"] for r in mine})
    gaps = [g for s in seeds for g in np.diff(sorted(r["iteration"] for r in mine if r["seed"] == s))]
    tol = 0.75 * float(np.median(gaps)) if gaps else 0.0
    columns: list[list[dict]] = []  # each: the rows of one evaluation column, in iteration order
    for r in sorted(mine, key=lambda r: (r["iteration"], r["seed"])):
        col = columns[-1] if columns else None
        if col is None or r["iteration"] - col[0]["iteration"] > tol or any(c["seed"] == r["seed"] for c in col):
            columns.append([r])
        else:
            col.append(r)
    table = np.full((len(seeds), len(columns)), np.nan)
    wall = np.full((len(seeds), len(columns)), np.nan)
    for j, col in enumerate(columns):
        for r in col:
            i = seeds.index(r["seed"])
            table[i, j] = 50.0 * r["test_successes"] / r["test_trials"]
            wall[i, j] = r["wall_time_s"] / 60
    steps = np.array([np.mean([r["env_steps"] for r in col]) for col in columns])
    return dict(iterations=[col[0]["iteration"] for col in columns], env_steps=steps, successes=table, wall_min=wall, complete=~np.isnan(table).any(0))


def draw_seed_curve(ax, table: dict, x: np.ndarray, label: str, scale: float = 1.0) -> None:
    """Draw one :func:`seed_table` on ``ax`` against ``x`` (one value per iteration): the mean over seeds with the min-max
    band where every seed was evaluated, the seeds' own points (x) where only some were; successes times ``scale``
    (e.g. 1 / 50 for a success rate)."""
    ok, y = table["complete"], table["successes"] * scale
    line = ax.plot(x[ok], y[:, ok].mean(0), label=label)[0]
    if y.shape[0] > 1:
        ax.fill_between(x[ok], y[:, ok].min(0), y[:, ok].max(0), color=line.get_color(), alpha=0.2)
    if (~ok).any():
        xs = np.broadcast_to(x, y.shape)[:, ~ok]
        ax.plot(xs.ravel(), y[:, ~ok].ravel(), "x", color=line.get_color(), label=f"{label}: not every seed")


def straight_to_goal_reference(runs: dict) -> dict | None:
    """Straight-to-goal's successes (of 50) on the runs' own evaluation trials, from their ``summary.json`` (each run
    scores it at its end on its device): ``{"successes": mean over the runs, "per_run": {run directory: successes of
    50}}``; None when no run has a summary."""
    per_run = {}
    for run in runs.values():
        try:
            stg = json.loads((Path(run) / "summary.json").read_text())["test"]["straight_to_goal"]
            per_run[str(run)] = 50.0 * stg["successes"] / stg["trials"]
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
            continue
    return dict(successes=float(np.mean(list(per_run.values()))), per_run=per_run) if per_run else None


def plot(rows: list[dict], path: Path, target: int, straight_to_goal: float | None = None) -> None:
    """Test success vs env-steps and vs wall time: the mean over seeds with the min-max band where every seed was
    evaluated; an evaluation that only some seeds reached (a run stopped a little later than the others) as its seeds'
    own points, so that the mean does not jump to fewer seeds' values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for sampler in sorted({r["sampler"] for r in rows}):
        t = seed_table(rows, sampler)
        draw_seed_curve(axes[0], t, t["env_steps"], sampler)
        draw_seed_curve(axes[1], t, np.nanmean(t["wall_min"], 0), sampler)
    for ax, xl in ((axes[0], "env-steps"), (axes[1], "wall time (min)")):
        ax.axhline(target, color="k", ls="--", lw=0.8, label=f"paper VS ({target}/50)")
        if straight_to_goal is not None:
            ax.axhline(straight_to_goal, color="0.45", ls=":", lw=1.0, label=f"straight-to-goal, same trials ({straight_to_goal:.3g}/50)")
        ax.set_xlabel(xl)
        ax.set_ylabel("successes out of 50 (test terrain)")
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samplers", default="vs,uniform,manual")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--preset", default=None, choices=("hmmwv", "v4w"), help="vehicle preset (default hmmwv; --quick: v4w)")
    ap.add_argument("--num-envs", type=int, default=None, help="envs per run (default 4096; --quick: 16)")
    ap.add_argument("--iterations", type=int, default=None, help="PPO iterations per run (default 300; --quick: 4)")
    ap.add_argument("--eval-every", type=int, default=None, help="iterations between evaluations (default 10; --quick: 2)")
    ap.add_argument("--eval-trials", type=int, default=None, help="trials per evaluation (default 50; --quick: 8)")
    ap.add_argument("--target", type=int, default=32, help="successes out of 50 (the paper's VS: 32)")
    ap.add_argument("--device", default=None)
    ap.add_argument("--out", default="benchmarks/results/train_efficiency")
    ap.add_argument("--max-minutes", type=float, default=None, help="wall-time budget per run (passed to vwarp.train)")
    ap.add_argument("--encoder-precision", default=None, choices=("fp32", "bf16"))
    ap.add_argument("--no-nan-check", action="store_true")
    ap.add_argument("--goal-bonus", type=float, default=None, help="passed to vwarp.train (default: its own)")
    ap.add_argument("--train-args", default="", help="further vwarp.train arguments, e.g. \"--relief-obs --privileged-critic\" (use a separate --out per setting)")
    ap.add_argument("--quick", action="store_true", help="tiny budgets for a CPU smoke run")
    ap.add_argument("--from-runs", default=None, nargs="+", metavar="DIR", help="train nothing: summarise the runs under each DIR (e.g. paper_table.py's "
                    "--runs-dir, gpu_sweep.sh's work folder); runs of other learning settings than the defaults are curves of their own")
    ap.add_argument("--concurrent-runs", type=int, default=1, metavar="K",
                    help="with --from-runs: the runs trained K at a time on one device (gpu_table1.sh: 9); recorded beside the "
                         "throughput and minutes, which are then per run on a shared device, not what one run alone gets")
    args = ap.parse_args(argv)
    if args.concurrent_runs < 1:
        ap.error(f"--concurrent-runs must be at least 1, got {args.concurrent_runs}")
    if args.from_runs:
        runs, info = find_runs(args.from_runs)
        source = args.from_runs[0] if len(args.from_runs) == 1 else args.from_runs
        return write_results(runs, Path(args.out), args.target, dict(source=source, concurrent_runs=args.concurrent_runs, **info))
    budget = dict(num_envs=(4096, 16), iterations=(300, 4), eval_every=(10, 2), eval_trials=(50, 8), preset=("hmmwv", "v4w"))
    for name, (full, quick) in budget.items():  # --quick shrinks what was not given
        if getattr(args, name) is None:
            setattr(args, name, quick if args.quick else full)
    for name in ("num_envs", "iterations", "eval_every", "eval_trials"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be a positive integer, got {getattr(args, name)}")
    from vwarp.train import SAMPLER_CHOICES, default_device, device_name

    samplers = [x.strip() for x in args.samplers.split(",") if x.strip()]
    bad = [x for x in samplers if x not in SAMPLER_CHOICES]
    if bad or not samplers:
        ap.error(f"--samplers: unknown {', '.join(map(repr, bad)) or 'none given'}; choose from {', '.join(SAMPLER_CHOICES)} (comma-separated)")
    try:
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--seeds takes comma-separated integers (e.g. 0,1,2), got {args.seeds!r}")
    if not seeds or len(set(seeds)) < len(seeds) or len(set(samplers)) < len(samplers):
        ap.error(f"--samplers and --seeds must name each one once, got {args.samplers!r} and {args.seeds!r}")
    from vwarp.cli import output_dir_error

    err = output_dir_error(args.out, "--out")
    if err:
        ap.error(err)

    device = args.device or default_device()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    extra = (["--max-minutes", str(args.max_minutes)] if args.max_minutes else []) + (["--encoder-precision", args.encoder_precision] if args.encoder_precision else [])
    extra += ["--no-nan-check"] if args.no_nan_check else []
    extra += ["--goal-bonus", str(args.goal_bonus)] if args.goal_bonus is not None else []
    extra += shlex.split(args.train_args)
    runs = train_runs(samplers, seeds, out, args.preset, args.num_envs, args.iterations, args.eval_every, device, args.eval_trials, extra)
    return write_results(runs, out, args.target, dict(device=device, device_name=device_name(device), preset=args.preset, extra_train_args=extra, num_envs=args.num_envs, iterations=args.iterations))


def write_results(runs: dict, out: Path, target: int, info: dict) -> int:
    """Write ``curves.csv``, ``summary.json`` (``info``, the per-sampler summary and straight-to-goal's successes on the
    same trials: :func:`straight_to_goal_reference`) and ``curves.png`` to ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    rows = read_curves(runs)
    if not rows:
        raise SystemExit("error: the runs have no metrics.csv rows (no periodic evaluation ran)")
    with (out / "curves.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    stg = straight_to_goal_reference(runs)
    summary = dict(**info, target=target, samplers=summarise(rows, target), straight_to_goal=stg)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot(rows, out / "curves.png", target, stg["successes"] if stg else None)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
