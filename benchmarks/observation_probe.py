"""What the policy's observation foresees: can it tell, while the car drives, that straight-to-goal is about
to fail?

    python benchmarks/observation_probe.py [--levels 25,30,35] [--envs 256] [--train-layouts 0] [--held-out-layout SEED] [--scan-cells 8] [--json PATH]

Straight-to-goal (steering 3 x heading error, full speed) drives one episode per env on each training level
(hmmwv, the final evaluation's kind of start/goal pairs, a seed per level). Every control step at which the car
moves (speed observation >= 0.5) and is not yet in trouble is a sample; its label says whether trouble starts
within the next 2 s: a flip, or the first step after which 3 s bring less than 1 m of progress towards the
goal (stuck). Small MLP probes (two hidden layers of 64, Adam, fixed seed) are fitted on subsets of the
observation and scored by the area under the ROC curve on held-out episodes (one fifth, by episode): 0.5 =
no foresight. Subsets: heading error and speed; plus the SWAE latent (the paper's observation); plus the
patch's height range (``--relief-obs``); heading error, speed, roll and pitch (privileged); heading error and speed with an
8 x 8 height scan (the patch averaged over 8 x 8 cells, in metres relative to the patch centre), with and without the
latent; all. ``--scan-cells C1,C2,...``: scans of several resolutions from the same rollouts (the scan rows use the
first; a row "heading error, speed + C x C height scan" per further one).

``--held-out-layout SEED``: the same rollouts also on another rock layout of the training recipe (``named_terrain("train",
seed=SEED)``, the same level weights); the probes fitted on the training map (or ``--train-layouts``) are scored there too (``auc_new_layout``):
does what the observation foresees on the map it was learnt on carry over to rocks it has not seen? ``--train-layouts
S1,S2,...`` (default 0, the training map): the probes' training samples (and the held-out episodes) come from these
rock layouts of the recipe, so that a probe fitted on several layouts can be scored on another.

Prints a table (and writes JSON with ``--json``): held-out and training AUC per subset, sample counts.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vwarp.env.height_scan import SCAN_CELLS  # noqa: E402  the scan: the patch averaged over SCAN_CELLS x SCAN_CELLS cells
from vwarp.env.patch import PATCH_PIXELS  # noqa: E402

HORIZON_STEPS = 20  # trouble within the next 2 s counts
STUCK_WINDOW = 30  # 3 s ...
STUCK_PROGRESS_M = 1.0  # ... bringing less than 1 m of progress = stuck
MOVING_SPEED = 0.5  # speed observation (fraction of max speed) at which a step is a sample

#: feature columns: 0 heading error, 1 speed, 2 relief (m), 3 roll, 4 pitch (rad), then the latent, then the scans (in --scan-cells order)
SUBSETS = {
    "heading error, speed": [0, 1],
    "+ SWAE latent (the paper's observation)": [0, 1, "latent"],
    "+ latent + relief": [0, 1, 2, "latent"],
    "heading error, speed, roll, pitch (privileged)": [0, 1, 3, 4],
    "heading error, speed + 8 x 8 height scan (m)": [0, 1, "scan"],
    "+ latent + height scan": [0, 1, "latent", "scan"],
    "all": [0, 1, 2, 3, 4, "latent", "scan"],
}


def collect(levels, num_envs: int, device: str, layout_seed: int | None = None, scan_cells=(SCAN_CELLS,)):
    """Straight-to-goal rollouts, one episode per env and level on the hmmwv training map (``layout_seed``: on that rock
    layout of its recipe instead); returns ``(features, labels, episode ids)``: features are heading error, speed,
    relief, roll, pitch, the latent, then a height scan of each of ``scan_cells`` cells per side, in that order."""
    import torch
    import warp as wp

    from vwarp.env.height_scan import height_scan
    from vwarp.env.nav_env import TerrainNavEnv
    from vwarp.terrain import named_terrain

    terrain = named_terrain("train", "hmmwv", device=wp.get_device(device), **({} if layout_seed is None else {"seed": layout_seed}))
    feats, labels, episodes = [], [], []
    for li, level in enumerate(levels):
        env = TerrainNavEnv(num_envs, preset="hmmwv", terrain=terrain, seed=1000 + li, fixed_level=level, validate_actions=False, patch_obs=False)
        rec = {k: [] for k in ("f", "dist", "speed", "done", "flip", "success")}
        active = torch.ones(num_envs, dtype=torch.bool, device=env.device)
        for _ in range(env.max_episode_length):
            scans = [height_scan(env.patches.out_torch, 0.5 * env.relief, c) for c in scan_cells]  # min-max patches: half the range per unit
            rec["f"].append(torch.cat([env.heading_error[:, None], env.speed_obs[:, None], env.relief[:, None], env.rpy[:, :2], env.latent, *scans], 1).cpu().numpy())
            rec["dist"].append(env.dist.cpu().numpy().copy())  # on the CPU numpy() is a view of the live buffer
            rec["speed"].append(env.speed_obs.cpu().numpy().copy())
            steer = (3.0 * env.heading_error).clamp(-1.0, 1.0)
            _, _, done, extras = env.step(torch.stack([steer, torch.ones_like(steer)], 1))
            d = done.bool() & active
            rec["done"].append(d.cpu().numpy())
            rec["flip"].append((d & env.flipped_buf).cpu().numpy())
            rec["success"].append((d & extras["success"]).cpu().numpy())
            active &= ~d
            if not bool(active.any()):
                break
        f, dist, speed = (np.stack(rec[k]) for k in ("f", "dist", "speed"))
        done, flip, success = (np.stack(rec[k]) for k in ("done", "flip", "success"))
        for e in range(num_envs):
            ends = np.nonzero(done[:, e])[0]
            n = int(ends[0]) + 1 if len(ends) else done.shape[0]
            onset = n - 1 if flip[n - 1, e] else None
            if not success[n - 1, e]:
                for k in range(n - STUCK_WINDOW):
                    if dist[k, e] - dist[k + STUCK_WINDOW, e] < STUCK_PROGRESS_M:
                        onset = k if onset is None else min(onset, k)
                        break
            for k in range(n if onset is None else onset + 1):
                if speed[k, e] < MOVING_SPEED:
                    continue
                feats.append(f[k, e])
                labels.append(float(onset is not None and onset - k < HORIZON_STEPS))
                episodes.append(li * num_envs + e)
    return np.asarray(feats, np.float32), np.asarray(labels, np.float32), np.asarray(episodes)


def auc(score: np.ndarray, label: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney U / (positives x negatives)); ties ranked arbitrarily."""
    order = np.argsort(score, kind="stable")
    rank = np.empty(len(score))
    rank[order] = np.arange(1, len(score) + 1)
    pos = label > 0.5
    n_pos, n_neg = int(pos.sum()), int((~pos).sum())
    return float((rank[pos].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def fit_probe(x_train, y_train, x_test, steps: int = 3000, seed: int = 0, x_other=None):
    """A 2 x 64 ReLU MLP classifier fitted with Adam on standardised features; returns the logits of train and test
    (and of ``x_other`` as a third, when given)."""
    import torch

    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    xt, xe = torch.tensor((x_train - mu) / sd), torch.tensor((x_test - mu) / sd)
    yt = torch.tensor(y_train)
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(xt.shape[1], 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(), torch.nn.Linear(64, 1))
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-2)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, len(xt), (512,), generator=gen)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(net(xt[idx]).squeeze(1), yt[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        out = (net(xt).squeeze(1).numpy(), net(xe).squeeze(1).numpy())
        if x_other is not None:
            out += (net(torch.tensor((x_other - mu) / sd)).squeeze(1).numpy(),)
        return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--levels", default="25,30,35", help="comma-separated training levels (hmmwv 'train' terrain)")
    ap.add_argument("--envs", type=int, default=256, help="episodes per level")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--train-layouts", default="0", metavar="S1,S2,...",
                    help="rock layouts (seeds of the training recipe; 0 = the training map) the probes learn from (default 0)")
    ap.add_argument("--held-out-layout", type=int, default=None, metavar="SEED",
                    help="also score the probes (fitted on --train-layouts) on this rock layout of the training recipe")
    ap.add_argument("--scan-cells", default=str(SCAN_CELLS), metavar="C1,C2,...",
                    help=f"height scans of these cells per side (each a divisor of the patch's 64 pixels); the table's scan rows use the first, and a row per other one is added (default {SCAN_CELLS})")
    ap.add_argument("--json", default=None, help="write the result here")
    args = ap.parse_args(argv)
    try:
        cells = [int(v) for v in args.scan_cells.split(",")]
    except ValueError:
        cells = []
    if not cells or any(c < 1 or PATCH_PIXELS % c for c in cells) or len(set(cells)) != len(cells):
        print(f"observation_probe: --scan-cells {args.scan_cells!r}: distinct integers, each dividing the patch's {PATCH_PIXELS} pixels", file=sys.stderr)
        return 2
    levels = [int(v) for v in args.levels.split(",")]
    import warp as wp

    wp.config.quiet = True
    t0 = time.time()
    layouts = [int(v) for v in args.train_layouts.split(",")]
    if args.held_out_layout is not None and args.held_out_layout in layouts:
        print(f"observation_probe: --held-out-layout {args.held_out_layout} is one of --train-layouts", file=sys.stderr)
        return 2
    parts = [collect(levels, args.envs, args.device, layout_seed=None if s == 0 else s, scan_cells=cells) for s in layouts]
    # episode ids unique over the layouts (the held-out fifth is chosen by episode)
    x, y = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    ep = np.concatenate([p[2] + k * len(levels) * args.envs for k, p in enumerate(parts)])
    if len(y) == 0 or y.min() == y.max():
        print("observation_probe: the rollouts gave no samples of both kinds; try other levels", file=sys.stderr)
        return 1
    x_new = y_new = None
    if args.held_out_layout is not None:
        x_new, y_new, _ = collect(levels, args.envs, args.device, layout_seed=args.held_out_layout, scan_cells=cells)
        if len(y_new) == 0 or y_new.min() == y_new.max():
            print(f"observation_probe: layout {args.held_out_layout} gave no samples of both kinds; try other levels", file=sys.stderr)
            return 1
    test = ep % 5 == 0
    rows = []
    # column ranges: the scans come last, in the order of --scan-cells
    starts = np.cumsum([0] + [c * c for c in cells])
    latent_end = x.shape[1] - int(starts[-1])
    scan_cols = {c: list(range(latent_end + int(starts[k]), latent_end + int(starts[k + 1]))) for k, c in enumerate(cells)}
    subsets = {name.replace("8 x 8", f"{cells[0]} x {cells[0]}"): cols for name, cols in SUBSETS.items()}
    subsets.update({f"heading error, speed + {c} x {c} height scan (m)": [0, 1, ("scan", c)] for c in cells[1:]})
    for name, cols in subsets.items():
        scan_of = [cells[0] if c == "scan" else c[1] for c in cols if c == "scan" or isinstance(c, tuple)]
        idx = [c for c in cols if isinstance(c, int)] + (list(range(5, latent_end)) if "latent" in cols else []) + [i for c in scan_of for i in scan_cols[c]]
        scores = fit_probe(x[~test][:, idx], y[~test], x[test][:, idx], x_other=None if x_new is None else x_new[:, idx])
        rows.append(dict(features=name, auc_held_out=auc(scores[1], y[test]), auc_train=auc(scores[0], y[~test])))
        if x_new is not None:
            rows[-1]["auc_new_layout"] = auc(scores[2], y_new)
    result = dict(levels=levels, envs_per_level=args.envs, train_layouts=layouts, scan_cells=cells, samples=int(len(y)), held_out_samples=int(test.sum()), positive_share=float(y.mean()), horizon_s=HORIZON_STEPS * 0.1, wall_s=time.time() - t0, probes=rows)
    if x_new is not None:
        result.update(held_out_layout=args.held_out_layout, new_layout_samples=int(len(y_new)), new_layout_positive_share=float(y_new.mean()))
    print(f"straight-to-goal on hmmwv train levels {levels}, rock layouts {layouts}: {len(y)} moving samples ({100 * y.mean():.0f} % with trouble within {HORIZON_STEPS * 0.1:g} s), {int(test.sum())} held out")
    if x_new is not None:
        print(f"rock layout {args.held_out_layout} of the same recipe: {len(y_new)} moving samples ({100 * y_new.mean():.0f} % with trouble)")
    new_col = f" {'AUC new layout':>14s}" if x_new is not None else ""
    print(f"{'features':50s} {'AUC held-out':>12s} {'AUC train':>10s}{new_col}")
    for r in rows:
        new = f" {r['auc_new_layout']:14.3f}" if "auc_new_layout" in r else ""
        print(f"{r['features']:50s} {r['auc_held_out']:12.3f} {r['auc_train']:10.3f}{new}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
