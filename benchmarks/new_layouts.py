"""Does a trained policy beat straight-to-goal only on the rocks it trained on? Its training terrain against new rock
layouts of the same recipe, at the same level weights.

    python benchmarks/new_layouts.py RUN_OR_CHECKPOINT [...] [--levels 20,30] [--layouts 7,8] [--trials 50] [--json PATH]

For every policy and level ``L`` the policy and straight-to-goal (the ``op`` planner) drive the same ``--trials``
start/goal pairs (seed 12345, the periodic evaluation's) on

* the policy's own training terrain at level ``L`` (``train:L``: the single training map, or the centre of its
  ``--train-tiles`` field), and
* each new layout ``S`` of ``--layouts``: the training recipe's rock map of seed ``S`` (``named_rugged_map("train",
  preset, seed=S)``) at the level's weight ``w = L / (levels - 1)`` of Eq. 1 (flat ground is 0 m), evaluated as a map file.

The exact paired sign test (:func:`vwarp.eval.trials.paired_comparison`) is given per terrain and pooled over the new
layouts. Prints a table; ``--json`` writes every number (with the per-trial outcomes).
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


def compare(policies, levels, layouts, trials: int = 50, device: str = "cpu", log=print) -> list[dict]:
    """Rows of ``{policy, level, terrain, policy, op, trials, a_only, b_only, p_value, ...}`` (see the module docstring)
    and, per policy, two ``level == "all"`` rows pooling its training-terrain and new-layout trials."""
    from vwarp import evaluate as E
    from vwarp.eval.trials import paired_comparison

    rows, op_cache = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for pol in policies:
            pooled = {TRAINING: [], "new layouts": []}
            for level in levels:
                specs = [(TRAINING, dict(terrain=f"train:{level}"))]
                first = E.run_evaluation(policy=pol, trials=trials, device=device, **specs[0][1])
                preset = first["preset"]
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
                    row = dict(policy=str(pol), level=level, terrain=name, trials=trials, policy_successes=p.successes, op_successes=o.successes, **paired_comparison(p, o),
                               policy_outcomes=p.outcomes, op_outcomes=o.outcomes)
                    rows.append(row)
                    log(f"{pol} level {level} {name}: policy {p.successes} op {o.successes} of {trials}")
            for name, res in pooled.items():
                if res:
                    rows.append(dict(policy=str(pol), level="all", terrain=name, trials=sum(p.trials for p, _ in res), policy_successes=sum(p.successes for p, _ in res),
                                     op_successes=sum(o.successes for _, o in res), **_pooled(res)))
    return rows


def table(rows) -> str:
    """A plain-text table of :func:`compare`'s rows."""
    head = f"{'policy':<40} {'level':>5} {'terrain':<18} {'policy':>7} {'op':>5} {'of':>5} {'only pol':>8} {'only op':>7} {'p':>7}"
    lines = [head, "-" * len(head)]
    for r in rows:
        p = Path(r["policy"])
        name = (f"{p.parent.name}/{p.name}" if p.suffix == ".pt" else p.name)[-40:]
        lines.append(f"{name:<40} {r['level']!s:>5} {r['terrain']:<18} {r['policy_successes']:>7} {r['op_successes']:>5} {r['trials']:>5} {r['a_only']:>8} {r['b_only']:>7} {r['p_value']:>7.3f}")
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
    from vwarp.evaluate import EvaluateError

    try:
        rows = compare(args.policies, args.levels, args.layouts, args.trials, args.device)
    except EvaluateError as e:
        print(f"new_layouts: {e}", file=sys.stderr)
        return 2
    print(table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
