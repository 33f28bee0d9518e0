"""Plots for the viewer's GUI panel, rendered with matplotlib (Agg) to RGB images for ``gui.add_image``.

* :func:`episode_plot`: roll, pitch, speed and reward over the episode(s), with a cursor at the frame shown.
* :func:`read_metrics` / :func:`curriculum_plot`: a training run's ``metrics.csv`` — the level sampler's
  distribution q over levels at each evaluation as a heatmap (levels x env-steps), the final q, and the
  test success rate.
"""

from __future__ import annotations

import csv
import json
import threading
from pathlib import Path

import numpy as np

from .scene import episode_color

_MPL_LOCK = threading.Lock()  # pyplot-free, but keep renders serial (matplotlib is not thread-safe)


def _figure(width_px: int, height_px: int, dpi: int = 100):
    from matplotlib.figure import Figure

    return Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)


def _to_image(fig) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def episode_plot(rollout, episodes=None, frame: int | None = None, width_px: int = 480, height_px: int = 520) -> np.ndarray:
    """RGB image (H, W, 3) of roll and pitch (deg), forward speed (m/s) and reward per step over time."""
    eps = list(range(rollout.num_episodes)) if episodes is None else [int(e) for e in episodes]
    t = rollout.times
    with _MPL_LOCK:
        fig = _figure(width_px, height_px)
        axs = fig.subplots(4, 1, sharex=True)
        for e in eps:
            c = np.array(episode_color(e)) / 255.0
            n = int(rollout.length[e]) + 1
            axs[0].plot(t[:n], np.degrees(rollout.rpy[:n, e, 0]), color=c, lw=1.2)
            axs[1].plot(t[:n], np.degrees(rollout.rpy[:n, e, 1]), color=c, lw=1.2)
            axs[2].plot(t[:n], rollout.speed[:n, e], color=c, lw=1.2, label=f"ep {e}")
            axs[3].plot(t[1:n], rollout.rewards[: n - 1, e], color=c, lw=1.0)
        for ax, label in zip(axs, ("roll (deg)", "pitch (deg)", "speed (m/s)", "reward")):
            ax.set_ylabel(label, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            if frame is not None:
                ax.axvline(frame * rollout.dt, color="k", lw=0.8, alpha=0.6)
        axs[3].set_xlabel("time (s)", fontsize=8)
        if 1 < len(eps) <= 10:
            axs[2].legend(fontsize=6, ncol=min(len(eps), 5), loc="lower right")
        fig.tight_layout(pad=0.4)
        return _to_image(fig)


def _eval_terrain_label(config_path: Path) -> str:
    """What a run's periodic evaluation drove on (``python -m vwarp.train --eval-terrain``), a map by its file name:
    ``"test"`` without a ``config.json`` (metrics of runs from before the setting), ``"unknown"`` if it cannot be read."""
    if not config_path.is_file():
        return "test"
    from ..train import LEGACY_SETTINGS, TrainSettings

    try:
        settings = TrainSettings(**{**LEGACY_SETTINGS, **json.loads(config_path.read_text())["settings"]})
        label = settings.eval_terrain_label()
    except (OSError, ValueError, KeyError, TypeError) as e:
        return f"unknown ({config_path.name}: {type(e).__name__})"
    return Path(label).name if settings.train_map is not None and label.startswith(settings.train_map["path"]) else label


def read_metrics(path) -> dict:
    """Columns of a run's ``metrics.csv``: ``iteration``, ``env_steps``, ``test_successes``, ``test_trials``,
    ``train_success_rate`` (arrays over evaluations) and ``q`` (evaluations x levels; NaN where empty), and
    ``eval_terrain``: what the periodic evaluation drove on, from the run's ``config.json`` ("test" without one)."""
    path = Path(path)
    if path.is_dir():
        path = path / "metrics.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no metrics file at {path}")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} holds no evaluations yet")
    qcols = sorted((k for k in rows[0] if k and k.startswith("q_")), key=lambda k: int(k[2:]))
    if not qcols:
        raise ValueError(f"{path} has no q_### columns (the sampler's distribution over levels)")

    def col(name, dtype=float):
        out = []
        for r in rows:
            v = r.get(name, "")
            try:
                out.append(dtype(float(v)))
            except (TypeError, ValueError):
                out.append(np.nan)
        return np.asarray(out, dtype=np.float64)

    q = np.array([[float(r[k]) if r.get(k) not in (None, "") else np.nan for k in qcols] for r in rows], dtype=np.float64)
    return {
        "path": str(path),
        "eval_terrain": _eval_terrain_label(path.parent / "config.json"),
        "iteration": col("iteration"),
        "env_steps": col("env_steps"),
        "train_success_rate": col("train_success_rate"),
        "test_successes": col("test_successes"),
        "test_trials": col("test_trials"),
        "q": q,
    }


def curriculum_plot(metrics: dict, width_px: int = 480, height_px: int = 560) -> np.ndarray:
    """RGB image: the heatmap of q over levels (x) and env-steps (y), the last q, and test success."""
    q = metrics["q"]
    steps = metrics["env_steps"]
    L = q.shape[1]
    with _MPL_LOCK:
        fig = _figure(width_px, height_px)
        gs = fig.add_gridspec(3, 1, height_ratios=(3.0, 1.2, 1.2))
        ax = fig.add_subplot(gs[0])
        y = steps if np.all(np.isfinite(steps)) and np.all(np.diff(steps) > 0) else np.arange(len(steps), dtype=np.float64)
        if len(y) > 1:
            mid = 0.5 * (y[1:] + y[:-1])
            edges = np.r_[y[0] - (mid[0] - y[0]), mid, y[-1] + (y[-1] - mid[-1])]
        else:
            edges = np.array([y[0] - 0.5, y[0] + 0.5])
        im = ax.pcolormesh(np.arange(L + 1) - 0.5, edges, np.ma.masked_invalid(q), cmap="magma", shading="flat")
        ax.set_title("sampling distribution q over levels", fontsize=9)
        ax.set_xlabel("level", fontsize=8)
        ax.set_ylabel("env steps" if y is steps else "evaluation", fontsize=8)
        ax.tick_params(labelsize=7)
        cb = fig.colorbar(im, ax=ax, fraction=0.05, pad=0.02)
        cb.ax.tick_params(labelsize=7)
        ax2 = fig.add_subplot(gs[1])
        last = q[-1]
        ax2.bar(np.arange(L), np.nan_to_num(last), width=1.0, color="tab:purple")
        ax2.axhline(1.0 / L, color="k", lw=0.8, ls="--", alpha=0.6)
        ax2.set_xlim(-0.5, L - 0.5)
        ax2.set_ylabel(f"q at {int(steps[-1]) if np.isfinite(steps[-1]) else '?'}", fontsize=8)
        ax2.tick_params(labelsize=7)
        ax3 = fig.add_subplot(gs[2])
        trials = np.where(metrics["test_trials"] > 0, metrics["test_trials"], np.nan)
        ax3.plot(steps, metrics["test_successes"] / trials, "o-", ms=3, color="tab:green", label=f"eval success ({metrics.get('eval_terrain', 'test')})")
        ax3.plot(steps, metrics["train_success_rate"], "-", color="tab:blue", label="train success")
        ax3.set_ylim(-0.05, 1.05)
        ax3.set_xlabel("env steps", fontsize=8)
        ax3.tick_params(labelsize=7)
        ax3.legend(fontsize=6, loc="upper left")
        ax3.grid(alpha=0.3)
        fig.tight_layout(pad=0.4)
        return _to_image(fig)
