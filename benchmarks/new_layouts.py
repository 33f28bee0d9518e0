"""Does a trained policy beat straight-to-goal only on the rocks it trained on? Its training terrain against new rock
layouts of the same recipe, at the same level weights.

    python benchmarks/new_layouts.py RUN_OR_CHECKPOINT [...] [--levels 20,30] [--layouts 7,8] [--trials 50] [--json PATH]

For every policy and level ``L`` the policy and straight-to-goal (the ``op`` planner) drive the same ``--trials``
start/goal pairs (seed 12345, the periodic evaluation's) on

* the policy's own training terrain at level ``L`` (``train:L``: the single training map, or the centre of its
  ``--train-tiles`` field), and
* each new layout ``S`` of ``--layouts``: the training recipe's rock map of seed ``S`` (``named_rugged_map("train",
  preset, seed=S)``) at the level's weight ``w = L / (levels - 1)`` of Eq. 1 (flat ground is 0 m), evaluated as a map file.

The exact paired sign test (:func:`vwarp.eval.trials.paired_comparison`) is given per terrain and, per level, pooled
over the new layouts (other rocks under the same start/goal pairs: taken as independent trials). The ``level == "all"``
rows sum a policy's successes over the levels without a test: the levels scale one map under the same start/goal
pairs, so their trials are not independent. Prints a table; ``--json`` writes every number (with the per-trial
outcomes). A policy trained on a map file (``--train-map``) has no rock recipe to draw new layouts of: refused.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TRAINING = "training terrain"


def layout_map_file(preset: str, seed: int, level: int, folder: Path) -> tuple[Path, tuple[float, float]]:
    """Write the training recipe's rock map of ``seed`` scaled to ``level``'s weight as a ``.npy`` in ``folder``;
    returns the path and the map's extent (m)."""
    from vwarp.terrain import NAMED_TERRAINS, named_rugged_map

    m = named_rugged_map("train", preset, seed=seed)
    w = level / (NAMED_TERRAINS["train"].num_levels - 1)
    path = folder / f"{preset}_rocks_seed{seed}_level{level}.npy"
    np.save(path, (m.heights * w).astype(np.float32))
    return path, (m.size_x, m.size_y)


def _pooled(results: list[tuple]) -> dict:
    """Paired comparison of the policy and straight-to-goal pooled over several terrains' trials."""
    from vwarp.eval.trials import TrialResult, paired_comparison

    def cat(rs):
        return TrialResult(method="", trials=0, successes=0, time_mean=0, time_std=0, roll_mean=0, roll_var=0, pitch_mean=0, pitch_var=0,
                           outcomes=[o for r in rs for o in r.outcomes])

    return paired_comparison(cat([p for p, _ in results]), cat([o for _, o in results]))


def _row(pol, level, terrain: str, results: list[tuple], outcomes: bool = False, test: bool = True) -> dict:
    """One row over ``results`` (``(policy result, op result)`` pairs of the same trials): counts, and the paired test
    over all their trials (``test=False``: the counts only, ``a_only``/``b_only``/``p_value`` None)."""
    row = dict(policy=str(pol), level=level, terrain=terrain, trials=sum(p.trials for p, _ in results),
               policy_successes=sum(p.successes for p, _ in results), op_successes=sum(o.successes for _, o in results))
    row.update(_pooled(results) if test else dict(a_only=None, b_only=None, p_value=None))
    if outcomes:
        row.update(policy_outcomes=results[0][0].outcomes, op_outcomes=results[0][1].outcomes)
    return row


def compare(policies, levels, layouts, trials: int = 50, device: str = "cpu", log=print, rows: list | None = None) -> list[dict]:
    """Rows of ``{policy, level, terrain, trials, policy_successes, op_successes, a_only, b_only, p_value, policy_outcomes,
    op_outcomes}`` per policy, level and terrain; per level a ``"new layouts"`` row pooling the layouts (paired test over
    their trials) and, per policy, ``level == "all"`` rows summing the training terrain's and the new layouts' counts
    over the levels (``p_value`` None: see the module docstring). ``rows``: a list the rows are appended to as they are
    made (so that the ones done survive an error, e.g. a checkpoint that vanished or is damaged)."""
    from vwarp import evaluate as E
    from vwarp.eval.trials import paired_comparison

    rows = [] if rows is None else rows
    op_cache = {}
    with tempfile.TemporaryDirectory() as tmp:
        for pol in policies:
            pooled = {TRAINING: [], "new layouts": []}
            for level in levels:
                specs = [(TRAINING, dict(terrain=f"train:{level}"))]
                first = E.run_evaluation(policy=pol, trials=trials, device=device, **specs[0][1])
                if first["train_map"] is not None:
                    raise E.EvaluateError(f"{pol} trained on a map file ({first['train_map'].get('path')}): it has no rock recipe to draw new layouts of")
                preset = first["preset"]
                level_layouts = []
                for seed in layouts:
                    path, extent = layout_map_file(preset, seed, level, Path(tmp))
                    specs.append((f"layout {seed}", dict(terrain=str(path), extent=extent)))
                for name, kw in specs:
                    pr = first if name == TRAINING else E.run_evaluation(policy=pol, trials=trials, device=device, **kw)
                    # straight-to-goal on the same ground: a tiled run's training field is its own
                    key = (preset, name, level, first["train_tiles"], json.dumps(first["train_map"], sort_keys=True) if name == TRAINING else None)
                    if key not in op_cache:
                        op_kw = dict(kw, train_map=pr["train_map"], train_tiles=pr["train_tiles"]) if name == TRAINING else kw
                        op_cache[key] = E.run_evaluation(planner="op", trials=trials, device=device, preset=preset, **op_kw)["result"]
                    p, o = pr["result"], op_cache[key]
                    pooled[TRAINING if name == TRAINING else "new layouts"].append((p, o))
                    if name != TRAINING:
                        level_layouts.append((p, o))
                    rows.append(_row(pol, level, name, [(p, o)], outcomes=True))
                    log(f"{pol} level {level} {name}: policy {p.successes} op {o.successes} of {trials}")
                if len(level_layouts) > 1:
                    rows.append(_row(pol, level, "new layouts", level_layouts))
            for name, res in pooled.items():
                if res:
                    rows.append(_row(pol, "all", name, res, test=False))
    return rows


def table(rows) -> str:
    """A plain-text table of :func:`compare`'s rows."""
    head = f"{'policy':<40} {'level':>5} {'terrain':<18} {'policy':>7} {'op':>5} {'of':>5} {'only pol':>8} {'only op':>7} {'p':>7}"
    lines = [head, "-" * len(head)]
    for r in rows:
        p = Path(r["policy"])
        name = (f"{p.parent.name}/{p.name}" if p.suffix == ".pt" else p.name)[-40:]
        paired = "" if r["p_value"] is None else f" {r['a_only']:>8} {r['b_only']:>7} {r['p_value']:>7.3f}"
        lines.append(f"{name:<40} {r['level']!s:>5} {r['terrain']:<18} {r['policy_successes']:>7} {r['op_successes']:>5} {r['trials']:>5}{paired}")
    return "\n".join(lines)


def _ints(s: str) -> list[int]:
    try:
        return [int(v) for v in s.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policies", nargs="+", help="run directories or checkpoints")
    ap.add_argument("--levels", type=_ints, default=[20, 30], help="training levels (default 20,30)")
    ap.add_argument("--layouts", type=_ints, default=[7, 8], help="rock-layout seeds of the new maps (default 7,8; the training map is seed 0)")
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", default=None, help="write the rows (with per-trial outcomes) here")
    args = ap.parse_args(argv)
    from vwarp.cli import output_file_error
    from vwarp.evaluate import EvaluateError

    if any(s < 0 for s in args.layouts):
        ap.error(f"--layouts takes non-negative rock-layout seeds, got {','.join(map(str, args.layouts))}")
    if not args.layouts or not args.levels:
        ap.error("--levels and --layouts must each name at least one")
    err = args.json and output_file_error(args.json, "--json")
    if err:
        ap.error(err)
    rows: list[dict] = []
    error = None
    try:
        compare(args.policies, args.levels, args.layouts, args.trials, args.device, rows=rows)
    except EvaluateError as e:
        error = str(e)
    if rows:
        print(table(rows))
    if args.json and (rows or error is None):
        text = json.dumps(rows if error is None else {"rows": rows, "error": error}, indent=1)
        try:
            Path(args.json).write_text(text)
        except OSError as e:  # checked before the trials; the disk filled or the folder went since: print what it would hold
            print(text)
            print(f"new_layouts: cannot write --json {args.json} ({e.strerror or e}); its content is printed above", file=sys.stderr)
            return 1
    if error is not None:
        print(f"new_layouts: {error}" + (f" (stopped; the {len(rows)} rows above are the ones done" + (f", also in {args.json})" if args.json else ")") if rows else ""), file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
