"""Re-create the paper's Table I: train VS, MC and VR (three seeds each), evaluate them and the planners.

    python benchmarks/paper_table.py                      # the full thing (meant for a GPU)
    python benchmarks/paper_table.py --quick              # a tiny CPU smoke run of the whole pipeline
    python benchmarks/paper_table.py --skip-training      # re-evaluate the runs already in --runs-dir

Steps:

1. Training: for each method (VS = ``--sampler vs``, MC = ``manual``, VR = ``uniform``) and seed,
   ``vwarp.train.main`` into ``<runs-dir>/<method>_s<seed>`` (a finished run -- one with ``summary.json``
   -- is reused unless ``--retrain``; an unfinished one is replaced; with ``--resume`` every run with a checkpoint
   is continued instead). Budget: ``--iterations`` /
   ``--env-steps`` / ``--num-envs`` (defaults: vwarp.train's).
2. Evaluation on the test terrain (``--terrain``, default ``test`` = its evaluation level), ``--trials``
   trials, start/goal seed ``--eval-seed`` (12345, the seed of the periodic evaluation during training):
   every run's final checkpoint (``vwarp.evaluate.run_evaluation``) and the planners OP, NP, WMVCT, MPPI.
3. Output in ``--out`` (default ``benchmarks/results``): ``paper_table.md`` (our rows beside the paper's
   Table I), ``paper_table.json`` (every number), ``training_curves.png`` (test success rate vs env-steps
   from each run's ``metrics.csv``: mean over seeds, band = min..max).

For the RL methods the table gives each seed's successes, their mean, and the mean over seeds of the
per-seed time / angle statistics (time: mean +- std of the successful trials; angles: mean +- variance
of |roll| / |pitch| over all steps, deg), as the paper reports one model per method.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for _p in (ROOT, ROOT / "benchmarks"):  # the package, and train_efficiency beside this script (for an import from elsewhere)
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

#: The paper's Table I (success, time mean+-"std", roll mean+-var, pitch mean+-var).
PAPER = {
    "VS": ("32/50", "8.82+-4.27", "6.46+-26.21", "3.06+-3.13"),
    "MC": ("26/50", "8.46+-5.19", "6.55+-17.56", "2.8+-1.08"),
    "VR": ("23/50", "8.74+-10.25", "8.33+-45.78", "4.47+-14.46"),
    "WMVCT": ("20/50", "7.79+-0.32", "8.09+-22.05", "3.75+-14.27"),
    "OP": ("14/50", "7.56+-0.37", "10.09+-50.1", "4.59+-13.13"),
    "NP": ("13/50", "8.65+-0.84", "8.68+-28.62", "4.81+-13.43"),
    "MPPI": ("-", "-", "-", "-"),
    "Lookahead": ("-", "-", "-", "-"),
}
#: Success rates that the authors' public code logged for its own three training runs (original-code-facts.md), as
#: successes of 50: VS 0.26 / 0.44 / 0.30. The code's logs hold no such figures for the other methods.
ORIGINAL_CODE_LOGS = {"VS": (13, 22, 15)}
#: Method name -> vwarp.train sampler.
RL_METHODS = {"VS": "vs", "MC": "manual", "VR": "uniform"}
PLANNER_NAMES = {"op": "OP", "np": "NP", "wmvct": "WMVCT", "mppi": "MPPI", "lookahead": "Lookahead"}


def parse_args(argv=None):
    from vwarp.cli import HelpFormatter

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0], formatter_class=HelpFormatter)
    ap.add_argument("--preset", default="hmmwv", choices=["hmmwv", "v4w"])
    ap.add_argument("--methods", nargs="*", default=list(RL_METHODS), help="RL methods to train and evaluate (VS MC VR)")
    ap.add_argument("--planners", nargs="*", default=list(PLANNER_NAMES), help="planners to evaluate (op np wmvct mppi lookahead)")
    ap.add_argument("--seeds", type=int, nargs="*", default=None, help="training seeds (default 0 1 2; --quick: 0)")
    ap.add_argument("--iterations", type=int, default=None, help="PPO iterations per run (default: vwarp.train's)")
    ap.add_argument("--env-steps", type=int, default=None, help="env-steps per run instead of --iterations")
    ap.add_argument("--num-envs", type=int, default=None, help="parallel envs per run (default: vwarp.train's)")
    ap.add_argument("--eval-every", type=int, default=None, help="iterations between test evaluations during training")
    ap.add_argument("--device", default=None, help="cpu, cuda:0 (default: CUDA if available)")
    ap.add_argument("--trials", type=int, default=None, help="evaluation trials per method (default 50; --quick: 4)")
    ap.add_argument("--terrain", default="test", help="evaluation terrain spec (see python -m vwarp.evaluate)")
    ap.add_argument("--eval-seed", type=int, default=12345)
    ap.add_argument("--mppi-opt", action="append", default=[], metavar="KEY=VALUE", help="MPPI option (repeatable), e.g. samples=256")
    ap.add_argument("--train-args", default="", help="extra arguments for every vwarp.train run, e.g. \"--no-nan-check --privileged-critic\" (use a separate --runs-dir per setting)")
    ap.add_argument("--checkpoint", default="latest", choices=("latest", "best"),
                    help="which checkpoint of each run the table evaluates: latest, or best = model_best.pt of a run trained with "
                         "--select-on (e.g. --train-args \"--select-on val\"; a run without one is an error)")
    ap.add_argument("--runs-dir", default="runs/paper_table")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--skip-training", action="store_true", help="only evaluate runs that already exist")
    again = ap.add_mutually_exclusive_group()
    again.add_argument("--retrain", action="store_true", help="train again even where a finished run exists")
    again.add_argument("--resume", action="store_true",
                    help="continue every run that has a checkpoint (finished or stopped) by --iterations / --env-steps more "
                         "(vwarp.train --resume): a table's budget spread over several sessions or device calls")
    ap.add_argument("--quick", action="store_true", help="tiny budgets (CPU smoke test): 2 iterations x 8 envs, 4 trials, MPPI K=4 H=3")
    return ap.parse_args(argv)


def run_dir(args, method: str, seed: int) -> Path:
    """The run directory of ``method`` (VS, MC, VR) and ``seed`` under ``--runs-dir``."""
    return Path(args.runs_dir) / f"{args.preset}_{method.lower()}_s{seed}"


def train_runs(args, log=print) -> dict:
    """Train (or reuse) every run; returns ``{method: [run_dir, ...]}``."""
    from vwarp import train as vtrain

    runs: dict[str, list[Path]] = {}
    for m in args.methods:
        key = m.upper()
        if key not in RL_METHODS:
            raise SystemExit(f"error: unknown method {m!r}; choose from {', '.join(RL_METHODS)}")
        for seed in args.seeds:
            d = run_dir(args, key, seed)
            done = (d / "summary.json").is_file()
            resume = args.resume and vtrain.latest_checkpoint(d) is not None
            if args.skip_training or (done and not args.retrain and not resume):
                if done or vtrain.latest_checkpoint(d) is not None:
                    runs.setdefault(key, []).append(d)
                    log(f"[{key} seed {seed}] using {d}")
                else:
                    log(f"[{key} seed {seed}] no run in {d}; skipped")
                continue
            argv = ["--sampler", RL_METHODS[key], "--preset", args.preset, "--seed", str(seed), "--run-dir", str(d), "--quiet"]
            if resume:  # the budget flags then count what is trained on top of the run's checkpoint
                argv.append("--resume")
            elif d.exists():
                argv.append("--overwrite")
            for flag, v in (("--iterations", args.iterations), ("--env-steps", args.env_steps), ("--num-envs", args.num_envs), ("--device", args.device), ("--eval-every", args.eval_every), ("--eval-trials", args.trials)):
                if v is not None:
                    argv += [flag, str(v)]
            argv += shlex.split(args.train_args)
            log(f"[{key} seed {seed}] training: python -m vwarp.train {' '.join(argv)}")
            t0 = time.time()
            rc = vtrain.main(argv)
            if rc != 0:
                raise SystemExit(f"error: training {key} seed {seed} failed (exit code {rc})")
            log(f"[{key} seed {seed}] trained in {time.time() - t0:.0f} s")
            runs.setdefault(key, []).append(d)
    return runs


def evaluate_all(args, runs: dict, log=print) -> dict:
    """Evaluate the runs and planners; returns ``{method: [result dict, ...]}`` (one per seed for RL)."""
    from vwarp.evaluate import result_json, run_evaluation

    results: dict[str, list[dict]] = {}
    common = dict(terrain=args.terrain, trials=args.trials, seed=args.eval_seed, device=args.device)
    for key, dirs in runs.items():
        for d in dirs:
            policy = d
            if getattr(args, "checkpoint", "latest") == "best":
                policy = d / "checkpoints" / "model_best.pt"
                if not policy.is_file():
                    raise SystemExit(f"error: --checkpoint best: {d} has no checkpoints/model_best.pt (train it with --select-on, e.g. --train-args \"--select-on val\")")
            info = run_evaluation(policy=str(policy), method=key, **common)
            r = result_json(info)
            r["run_dir"] = str(d)
            r["checkpoint"] = str(info.get("checkpoint", policy))
            results.setdefault(key, []).append(r)
            log(f"[{key}] {d.name}: {info['result'].row()}")
    mppi_opts = mppi_options(args)
    for p in args.planners:
        name = PLANNER_NAMES.get(p.lower())
        if name is None:
            raise SystemExit(f"error: unknown planner {p!r}; choose from {', '.join(PLANNER_NAMES)}")
        info = run_evaluation(planner=p.lower(), preset=args.preset, method=name, planner_options=mppi_opts if p.lower() == "mppi" else None, **common)
        results[name] = [result_json(info)]
        log(f"[{name}] {info['result'].row()}  ({info['wall_s']:.0f} s)")
    return results


def _mean(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else float("nan")


def _pm(a, b, digits=2):
    return "n/a" if not math.isfinite(a) else f"{a:.{digits}f}+-{b:.{digits}f}"


def table_markdown(args, results: dict) -> str:
    lines = [
        f"# Table I re-created ({args.preset}, terrain `{args.terrain}`, {args.trials} trials, start/goal seed {args.eval_seed})",
        "",
        "Ours: successes per training seed (RL methods) and their mean; time = traversal time of the successful trials",
        "(mean +- std, s; in brackets the variance, s^2, the paper's likely spread: its VR 8.74 +- 10.25 s cannot be a std",
        "when every success takes 4-20 s); angles = |roll| / |pitch| over every step of every trial (mean +- variance, deg);",
        "for the RL methods these are means over seeds. Paper: Table I of the VertiSelector paper (hmmwv in Chrono).",
        "Authors' code: the success of each of the three runs that the authors' public code logged (of 50; VS only).",
        *(["The RL rows evaluate each run's best checkpoint on its --select-on terrain (model_best.pt), not its latest.", ""]
          if getattr(args, "checkpoint", "latest") == "best" else [""]),
        "| Method | Paper success | Authors' code, logged | Ours success | Ours success (mean) | Paper time (s) | Ours time (s) | Paper roll / pitch (deg) | Ours roll / pitch (deg) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    order = ["VS", "MC", "VR", "WMVCT", "OP", "NP", "MPPI"]
    for key in order + [k for k in results if k not in order]:
        if key not in results:
            continue
        rs = results[key]
        succ = ", ".join(f"{r['successes']}/{r['trials']}" for r in rs)
        mean_s = _mean([r["successes"] for r in rs])
        trials = rs[0]["trials"]
        sd = math.sqrt(_mean([(r["successes"] - mean_s) ** 2 for r in rs])) if len(rs) > 1 else 0.0
        mean_txt = f"{mean_s:.1f}/{trials}" + (f" (+-{sd:.1f})" if len(rs) > 1 else "")
        t = _pm(_mean([r["time_mean"] for r in rs]), _mean([r["time_std"] for r in rs]))
        t_var = _mean([r.get("time_var", float("nan")) for r in rs])
        if t != "n/a" and math.isfinite(t_var):
            t += f" [{t_var:.2f}]"
        ang = f"{_pm(_mean([r['roll_mean'] for r in rs]), _mean([r['roll_var'] for r in rs]))} / {_pm(_mean([r['pitch_mean'] for r in rs]), _mean([r['pitch_var'] for r in rs]))}"
        ps, pt, pr, pp = PAPER.get(key, ("-",) * 4)
        logged = ORIGINAL_CODE_LOGS.get(key)
        logged_txt = f"{', '.join(map(str, logged))} ({_mean(logged):.1f})" if logged else "-"
        lines.append(f"| {key} | {ps} | {logged_txt} | {succ} | {mean_txt} | {pt} | {t} | {pr} / {pp} | {ang} |")
    lines += ["", f"Training curves: `training_curves.png`. All numbers: `paper_table.json`. Generated by `benchmarks/paper_table.py` on {time.strftime('%Y-%m-%d %H:%M')}.", ""]
    return "\n".join(lines)


def plot_curves(runs: dict, path: Path, title: str) -> Path | None:
    """Test success rate against env-steps per method (``runs``: method -> run directories), the mean over seeds where
    every seed was evaluated (``train_efficiency.draw_seed_curve``); None where no run has an evaluation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from train_efficiency import draw_seed_curve, read_curves, seed_table

    fig, ax = plt.subplots(figsize=(7, 4.2))
    any_curve = False
    for key, dirs in runs.items():
        rows = []
        for i, d in enumerate(dirs):
            try:
                rows += read_curves({(key, i): d})
            except (OSError, KeyError, ValueError):  # no metrics file, or one without evaluations (or damaged): no curve from it
                continue
        if not rows:
            continue
        t = seed_table(rows, key)
        n = len(t["successes"])
        draw_seed_curve(ax, t, t["env_steps"], f"{key} ({n} seed{'s' if n > 1 else ''})", scale=1 / 50)
        any_curve = True
    if not any_curve:
        plt.close(fig)
        return None
    ax.set_xlabel("env-steps")
    ax.set_ylabel("test success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def resolve_defaults(args):
    """Fill in the defaults that depend on ``--quick`` (seeds, budgets, trials, runs directory); returns ``args``."""
    if args.seeds is None:
        args.seeds = [0] if args.quick else [0, 1, 2]
    if args.trials is None and not args.quick:
        args.trials = 50
    if args.quick:
        args.iterations = args.iterations or 2
        args.num_envs = args.num_envs or 8
        args.eval_every = args.eval_every or 1
        args.trials = args.trials or 4
        if args.runs_dir == "runs/paper_table":
            args.runs_dir = "runs/paper_table_quick"
    return args


def mppi_options(args) -> dict:
    """The MPPI planner's options: ``--mppi-opt`` over ``--quick``'s small budget."""
    from vwarp.evaluate import parse_planner_options

    opts = parse_planner_options(args.mppi_opt)
    return {"samples": 4, "horizon": 3, **opts} if args.quick else opts


def check_args(args) -> str | None:
    """What is wrong with the arguments, found before any training or evaluation (so that no result is lost to a typo
    at the end); None if nothing is."""
    from vwarp.cli import output_dir_error
    from vwarp.evaluate import EvaluateError, build_terrain
    from vwarp.planners import make_planner

    if args.trials < 1:
        return f"--trials must be a positive integer, got {args.trials}"
    for option, names, valid in (("--methods", [m.upper() for m in args.methods], RL_METHODS), ("--planners", [p.lower() for p in args.planners], PLANNER_NAMES)):
        bad = [n for n in names if n not in valid]
        if bad:
            return f"{option}: unknown {', '.join(map(repr, bad))}; choose from {', '.join(valid)}"
        if len(set(names)) < len(names):
            return f"{option} names one more than once: {' '.join(names)}"
    if len(set(args.seeds)) < len(args.seeds):
        return f"--seeds names one more than once: {' '.join(map(str, args.seeds))} (a run would count several times)"
    err = output_dir_error(args.out, "--out")
    if err:
        return err
    try:
        make_planner("mppi", **mppi_options(args))
    except ValueError as e:  # EvaluateError is one too
        return f"--mppi-opt: {e}"
    try:
        build_terrain(args.terrain, args.preset, "cpu")
    except EvaluateError as e:
        return f"--terrain: {e}"
    return None


def main(argv=None) -> int:
    args = resolve_defaults(parse_args(argv))
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    from vwarp.evaluate import EvaluateError

    err = check_args(args)
    if err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    t0 = time.time()
    try:
        runs = train_runs(args)
        results = evaluate_all(args, runs)
    except EvaluateError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = table_markdown(args, results)
    (out / "paper_table.md").write_text(md)
    (out / "paper_table.json").write_text(json.dumps({"settings": vars(args), "results": results, "paper": PAPER}, indent=2, default=str))
    png = plot_curves(runs, out / "training_curves.png", f"Test success during training ({args.preset}, {args.terrain})")
    print()
    print(md)
    print(f"wrote {out / 'paper_table.md'}, {out / 'paper_table.json'}" + (f", {png}" if png else "") + f" ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
