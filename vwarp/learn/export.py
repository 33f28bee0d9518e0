"""Deployment: the trained policy with its frozen SWAE encoder as one TorchScript / ONNX model, and an
onboard inference helper that needs neither Warp nor the simulator.

The exported model maps ``(patch (B, 1, 64, 64), heading_error (B, 1), speed (B, 1))`` — the patch
normalised as in training (min-max to [-1, 1]), heading error / pi and speed / max speed in [-1, 1] —
to the deterministic action ``(B, 2)`` = [steering, speed] in [-1, 1] (the mean of the Gaussian). A policy
trained with ``--relief-obs`` or ``--height-scan-obs`` takes a fourth input ``relief (B, 1)``: the patch's height range in
metres (a height-scan policy computes its 8 x 8 scan from the patch and this range, :mod:`vwarp.env.height_scan`).

:class:`OnboardPolicy` is what a robot's computer (e.g. a Jetson on the physical car) runs: give it an
elevation map around the robot in the robot frame (any resolution, metric side ``patch_size``), the
heading error to the goal (rad) and the forward speed (m/s); it builds the 64 x 64 patch with plain
numpy (bilinear resampling, min-max normalisation) and returns steering (rad) and speed (m/s) targets.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from vwarp.env.height_scan import SCAN_CELLS
from vwarp.env.height_scan import height_scan as scan_of_patches
from vwarp.env.patch import FLAT_EPS, flat_threshold


class DeployedPolicy(nn.Module):
    """Encoder + actor network (+ observation normaliser) -> deterministic action, export-friendly."""

    def __init__(self, encoder: nn.Module, actor_mlp: nn.Module, obs_normalizer: nn.Module | None = None, clip: bool = True, relief: bool = False,
                 height_scan: bool = False):
        super().__init__()
        self.relief = bool(relief)  # the actor reads the height range (m)
        self.height_scan = bool(height_scan)  # the actor reads the 8 x 8 height scan (m), made from the patch and its range
        self.encoder = encoder
        self.actor = actor_mlp
        self.obs_normalizer = obs_normalizer if obs_normalizer is not None else nn.Identity()
        self.clip = clip

    @property
    def reads_relief(self) -> bool:
        """Whether the model takes the height range (m) as its fourth input (for the relief or the height scan)."""
        return self.relief or self.height_scan

    def forward(self, patch: torch.Tensor, heading_error: torch.Tensor, speed: torch.Tensor, relief: torch.Tensor | None = None) -> torch.Tensor:
        z = self.encoder(patch)
        parts = [z, heading_error, speed]
        if self.reads_relief and relief is None:
            raise ValueError("this policy reads the patch's height range: pass relief (B, 1) in metres")
        if self.relief:
            parts.append(relief)
        if self.height_scan:
            parts.append(scan_of_patches(patch, 0.5 * relief[:, 0]))
        x = torch.cat(parts, dim=-1)
        a = self.actor(self.obs_normalizer(x))
        a = a[..., :2]
        if self.clip:
            a = torch.clamp(a, -1.0, 1.0)
        return a


def deployed_from_runner(runner, encoder: nn.Module, relief: bool = False, height_scan: bool = False) -> DeployedPolicy:
    """Build a :class:`DeployedPolicy` (on the CPU, eval mode) from a trained runner and the env's encoder;
    ``relief``: the policy reads the patch's height range (trained with ``--relief-obs``); ``height_scan``: its height
    scan (``--height-scan-obs``)."""
    import copy

    actor = runner.alg.get_policy()
    mlp = copy.deepcopy(actor.mlp).cpu().eval()
    norm = copy.deepcopy(actor.obs_normalizer).cpu().eval()
    enc = copy.deepcopy(encoder).cpu().float().eval()
    m = DeployedPolicy(enc, mlp, norm, relief=relief, height_scan=height_scan).eval()
    for p in m.parameters():
        p.requires_grad_(False)
    return m


def input_names(model: DeployedPolicy) -> list[str]:
    """Names of the model's inputs, in order."""
    return ["patch", "heading_error", "speed"] + (["relief"] if model.reads_relief else [])


def _dummy(model: DeployedPolicy, batch: int = 2):
    return (torch.zeros(batch, 1, 64, 64),) + tuple(torch.zeros(batch, 1) for _ in input_names(model)[1:])


def export_torchscript(model: DeployedPolicy, path) -> Path:
    """Trace ``model`` to TorchScript at ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        traced = torch.jit.trace(model, _dummy(model))
    traced.save(str(path))
    return path


def export_onnx(model: DeployedPolicy, path) -> Path:
    """Export ``model`` to ONNX at ``path`` (dynamic batch size); needs the ``onnx`` package."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = input_names(model)
    torch.onnx.export(
        model,
        _dummy(model),
        str(path),
        input_names=names,
        output_names=["action"],
        dynamic_axes={name: {0: "batch"} for name in names + ["action"]},
        opset_version=18,
        dynamo=False,
    )
    return path


#: The files :func:`export_policy` writes (``policy.onnx`` unless ``onnx=False``).
EXPORT_FILES = ("policy.pt", "policy.onnx", "policy.json")


def export_policy(runner, encoder, out_dir, max_speed: float, max_steer: float, patch_size: float, onnx: bool = True, relief: bool = False,
                  height_scan: bool = False, decision_period: float = 0.1) -> dict:
    """Write ``policy.pt`` (TorchScript), optionally ``policy.onnx``, and ``policy.json`` (scales) to ``out_dir``.

    ``decision_period``: seconds between the policy's decisions, its action held in between (the control step, 0.1 s,
    times the run's ``action_repeat``); ``policy.json`` records it as ``decision_period_s`` (:attr:`OnboardPolicy.decision_period`).
    """
    if not (math.isfinite(decision_period) and decision_period > 0):
        raise ValueError(f"decision_period must be a positive number of seconds, got {decision_period}")
    out = Path(out_dir)
    model = deployed_from_runner(runner, encoder, relief=relief, height_scan=height_scan)
    files = {"torchscript": str(export_torchscript(model, out / "policy.pt"))}
    if onnx:
        files["onnx"] = str(export_onnx(model, out / "policy.onnx"))
    meta = dict(max_speed=max_speed, max_steer=max_steer, patch_size=patch_size, pixels=64, normalisation="minmax", inputs=input_names(model),
                relief_obs=model.relief, height_scan_cells=SCAN_CELLS if model.height_scan else 0, decision_period_s=float(decision_period))
    (out / "policy.json").write_text(json.dumps(meta, indent=2))
    files["meta"] = str(out / "policy.json")
    return files


#: Conventions of a robot-frame elevation map given to :func:`resample_map` / :class:`OnboardPolicy`: ``"cells"``, each
#: value is the height at the centre of one of ``nx x ny`` equal cells tiling the square (a grid map's convention, and the
#: env's own patch: a 64 x 64 map of cells is taken as it is); ``"vertices"``, the values lie on a grid whose first and
#: last rows and columns lie on the square's edges.
MAP_GRIDS = ("cells", "vertices")


def _continuous_index(n: int, pixels: int, grid: str) -> np.ndarray:
    """Continuous index into an axis of ``n`` map samples of each of ``pixels`` pixel centres (clamped to the samples)."""
    c = (np.arange(pixels) + 0.5) / pixels  # pixel centres as a fraction of the side
    f = c * n - 0.5 if grid == "cells" else c * (n - 1)
    return np.clip(f, 0.0, n - 1.0)


def resample_map(heights: np.ndarray, pixels: int = 64, grid: str = "cells") -> np.ndarray:
    """Heights (m) of a robot-frame elevation map (axis 0 forward, axis 1 left, covering the patch's square) at
    ``pixels`` x ``pixels`` pixel centres of the same square, bilinear (float64); ``grid`` says where the map's
    samples lie (:data:`MAP_GRIDS`; beyond the outermost cell centres the edge values hold)."""
    if grid not in MAP_GRIDS:
        raise ValueError(f"grid must be one of {MAP_GRIDS}, got {grid!r}")
    h = np.asarray(heights, dtype=np.float64)
    if h.ndim != 2 or h.shape[0] < 2 or h.shape[1] < 2:
        raise ValueError(f"the elevation map must be 2-D and at least 2 x 2, got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError("the elevation map contains NaN/Inf")
    nx, ny = h.shape
    fi = _continuous_index(nx, pixels, grid)
    fj = _continuous_index(ny, pixels, grid)
    i0 = np.minimum(np.floor(fi).astype(int), nx - 2)
    j0 = np.minimum(np.floor(fj).astype(int), ny - 2)
    a = (fi - i0)[:, None]
    b = (fj - j0)[None, :]
    I0, J0 = i0[:, None], j0[None, :]
    return (1 - a) * (1 - b) * h[I0, J0] + a * (1 - b) * h[I0 + 1, J0] + (1 - a) * b * h[I0, J0 + 1] + a * b * h[I0 + 1, J0 + 1]


def patch_from_map(heights: np.ndarray, pixels: int = 64, flat_eps: float = FLAT_EPS, grid: str = "cells") -> np.ndarray:
    """The map resampled to pixel centres (:func:`resample_map`) and min-max normalised to [-1, 1].

    The patch covers the same metric square as the map; a map whose height range is at most ``flat_eps``
    (plus float32 rounding at the map's altitude, as in training) becomes zeros.
    """
    return minmax_normalise(resample_map(heights, pixels, grid), flat_eps)


def minmax_normalise(p: np.ndarray, flat_eps: float = FLAT_EPS) -> np.ndarray:
    """``2 (p - min) / (max - min) - 1`` as float32; zeros where the range is at most
    :func:`vwarp.env.patch.flat_threshold` (``flat_eps`` m plus the rounding at the heights' altitude)."""
    lo, hi = float(p.min()), float(p.max())
    if hi - lo <= flat_threshold(lo, hi, flat_eps):
        return np.zeros(p.shape, dtype=np.float32)
    return (2.0 * (p - lo) / (hi - lo) - 1.0).astype(np.float32)


class OnboardPolicy:
    """Run an exported policy on a robot: elevation map + heading error + speed -> steering and speed targets."""

    def __init__(self, model_path, meta_path=None, grid: str = "cells"):
        """Load ``policy.pt`` and its ``policy.json`` (``meta_path``, default beside it); ``grid``: where the samples of
        the elevation maps given to the call lie (:data:`MAP_GRIDS`, default ``"cells"``: cell centres)."""
        if grid not in MAP_GRIDS:
            raise ValueError(f"grid must be one of {MAP_GRIDS}, got {grid!r}")
        self.grid = grid
        model_path = Path(model_path)
        meta_path = Path(meta_path) if meta_path else model_path.with_name("policy.json")
        self.meta = json.loads(meta_path.read_text())
        self.model = torch.jit.load(str(model_path), map_location="cpu").eval()

    @property
    def decision_period(self) -> float:
        """Seconds between two calls the policy was trained for (its action held in between; 0.1 s: the paper's 10 Hz,
        also for exports from before it was recorded)."""
        return float(self.meta.get("decision_period_s", 0.1))

    def __call__(self, elevation_map: np.ndarray, heading_error: float, speed: float) -> tuple[float, float]:
        """Returns ``(steering_rad, speed_m_per_s)`` for one robot.

        Args:
            elevation_map: heights (m) in the robot frame, axis 0 forward, axis 1 left, centred on the
                robot, covering ``meta["patch_size"]`` metres on each side (its samples at cell centres, or on
                vertices spanning the square: the ``grid`` given to the constructor).
            heading_error: angle from the robot's heading to the goal direction, rad (+ = goal to the left).
            speed: forward speed, m/s.
        """
        for name, value in (("heading_error", heading_error), ("speed", speed)):
            if not math.isfinite(float(value)):
                raise ValueError(f"{name} must be finite, got {value!r}")
        heights = resample_map(elevation_map, self.meta["pixels"], self.grid)
        patch = torch.from_numpy(minmax_normalise(heights))[None, None]
        he = torch.tensor([[((heading_error + math.pi) % (2 * math.pi) - math.pi) / math.pi]], dtype=torch.float32)
        sp = torch.tensor([[max(-1.0, min(1.0, speed / self.meta["max_speed"]))]], dtype=torch.float32)
        inputs = [patch, he, sp]
        if "relief" in self.meta.get("inputs", ()):
            inputs.append(torch.tensor([[float(heights.max() - heights.min())]], dtype=torch.float32))
        with torch.no_grad():
            a = self.model(*inputs)[0].numpy()
        return float(a[0]) * self.meta["max_steer"], float(a[1]) * self.meta["max_speed"]
