"""WMVCT's decomposed vehicle-terrain model: the footprint, its terrain features and the roll/pitch network.

The footprint is a 5 x 5 grid of points in the vehicle frame (x forward, y left, origin at the CG),
spanning the wheel contact patches: along x from ``-(wheelbase/2 + wheel_radius)`` to
``+(wheelbase/2 + wheel_radius)`` around the axles' mid-point (which lies ``cg_x`` behind the CG), across
y from ``-(track/2 + wheel_width/2)`` to ``+(track/2 + wheel_width/2)``. Its *features* are the terrain
heights at the 25 points minus their mean, divided by the wheelbase (dimensionless, so the model sees
shapes rather than absolute heights). :class:`RollPitchModel` maps them to the vehicle's roll and pitch
(rad) with a small MLP (25 -> 24 -> 24 -> 2, tanh), trained on states recorded from the full simulator
by :mod:`vwarp.planners.wmvct_train`. The network learns the *residual* over the least-squares plane
through the footprint (:func:`plane_fit_roll_pitch`), so that on terrain rougher than its training data it
falls back towards that geometric estimate. Weights ship as ``weights/wmvct_<preset>.npz`` (~7 KB).

Accuracy (held-out: the test terrain's evaluation level, RMSE in deg, roll / pitch; printed by the
training script): hmmwv network 20.0 / 7.5, plane fit 17.8 / 7.3, predicting 0: 26.3 / 16.8;
v4w network 12.3 / 3.2, plane fit 11.6 / 2.8, zero 17.8 / 7.4. The footprint explains only part of the
chassis attitude on these rocks (the vehicle often rests on a rock with its body or climbs a flank), and
the held-out terrain is rougher than most training levels, where the network does not beat the plane.
As a planning model it still does a little better: on the hmmwv test terrain's evaluation level 4 (as recalibrated
in session 22; 50 trials, start/goal seed 12345) WMVCT succeeds in 19/50 with the network and 16/50 with the plane
fit (OP 14); on its level 2 both reach 49/50. (The RMSE figures above were taken on the test terrain before
that recalibration, when it was higher.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import warp as wp

from . import kernels as PK

GRID = 5
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def footprint_offsets(params, grid: int = GRID) -> np.ndarray:
    """Footprint points ``(grid * grid, 2)`` in the vehicle frame relative to the CG, metres (x-major)."""
    hx = 0.5 * params.wheelbase + params.wheel_radius
    hy = 0.5 * params.track + 0.5 * params.wheel_width
    xs = -params.cg_x + np.linspace(-hx, hx, grid)
    ys = np.linspace(-hy, hy, grid)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], 1).astype(np.float32)


class Footprint:
    """Batched footprint features on a :class:`~vwarp.terrain.TerrainSet` (Warp kernel on its device)."""

    def __init__(self, params, terrain, grid: int = GRID):
        self.params = params
        self.terrain = terrain
        self.device = terrain.device
        self.offsets_np = footprint_offsets(params, grid)
        self.offsets = wp.array(self.offsets_np, dtype=wp.vec2, device=self.device)
        self.num_features = self.offsets_np.shape[0]
        self.inv_scale = 1.0 / params.wheelbase

    def features(self, x, y, yaw, w) -> tuple[torch.Tensor, torch.Tensor]:
        """Features ``(Q, F)`` and mean footprint height ``(Q,)`` (m) at poses ``(x, y, yaw)`` (m, m, rad) on
        level weights ``w``; inputs are float32 torch tensors ``(Q,)`` on the terrain's device."""
        q = x.shape[0]
        dev = wp.device_to_torch(self.device)
        feats = torch.zeros(q, self.num_features, dtype=torch.float32, device=dev)
        z = torch.zeros(q, dtype=torch.float32, device=dev)
        if q:
            ins = [wp.from_torch(a.contiguous().float()) for a in (x, y, yaw, w)]
            wp.launch(PK.footprint_kernel, q, inputs=[self.terrain.data, *ins, self.offsets, self.inv_scale], outputs=[wp.from_torch(feats), wp.from_torch(z)], device=self.device)
        return feats, z


def plane_fit_roll_pitch(feats: np.ndarray, offsets: np.ndarray, wheelbase: float) -> np.ndarray:
    """Baseline: roll and pitch (rad) of the least-squares plane through the footprint heights, ``(Q, 2)``.

    Pitch is positive nose-down and roll positive right-side-down, as the chassis' Z-Y-X Euler angles.
    """
    h = feats * wheelbase
    A = np.concatenate([offsets, np.ones((offsets.shape[0], 1))], 1)  # h = a x + b y + c
    coef, *_ = np.linalg.lstsq(A, h.T, rcond=None)
    a, b = coef[0], coef[1]
    pitch = -np.arctan(a)
    roll = np.arctan(b / np.sqrt(1.0 + a * a))
    return np.stack([roll, pitch], 1)


class RollPitchModel(torch.nn.Module):
    """``features (Q, F) -> [roll, pitch] (Q, 2)`` in rad: plane-fit angles plus an MLP residual (tanh).

    ``plane_proj`` ``(2, F)`` maps the features to the plane's slopes ``(dh/dx, dh/dy)`` (least squares over
    the footprint offsets, see :meth:`set_footprint`); the MLP sees standardised features.
    """

    def __init__(self, num_features: int = GRID * GRID, hidden: int = 24):
        super().__init__()
        self.net = torch.nn.Sequential(
            torch.nn.Linear(num_features, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, 2)
        )
        self.register_buffer("x_mean", torch.zeros(num_features))
        self.register_buffer("x_std", torch.ones(num_features))
        self.register_buffer("plane_proj", torch.zeros(2, num_features))
        self.meta: dict = {}

    def set_footprint(self, offsets: np.ndarray, wheelbase: float) -> None:
        """Fix the plane-fit projection for footprint ``offsets`` (F, 2) m and feature scale ``1 / wheelbase``."""
        A = np.concatenate([offsets, np.ones((offsets.shape[0], 1))], 1)
        proj = np.linalg.pinv(A)[:2] * wheelbase  # slopes from features (heights / wheelbase)
        self.plane_proj.copy_(torch.as_tensor(proj, dtype=torch.float32))

    def plane(self, feats: torch.Tensor) -> torch.Tensor:
        """Roll and pitch (rad) of the least-squares plane, ``(Q, 2)`` (as :func:`plane_fit_roll_pitch`)."""
        ab = feats @ self.plane_proj.T
        a, b = ab[:, 0], ab[:, 1]
        return torch.stack([torch.atan(b / torch.sqrt(1.0 + a * a)), -torch.atan(a)], 1)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.plane(feats) + self.net((feats - self.x_mean) / self.x_std)

    def save(self, path, meta: dict | None = None) -> Path:
        """Write the weights (float32) and ``meta`` (plain values) to an ``.npz`` file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in self.state_dict().items()}
        m = dict(self.meta, **(meta or {}))
        arrays["meta_keys"] = np.array(list(m.keys()))
        arrays["meta_values"] = np.array([str(v) for v in m.values()])
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path, device="cpu") -> "RollPitchModel":
        """Read a file of :meth:`save` (numpy only, no pickle)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no WMVCT roll/pitch model at {path}; train one with `python -m vwarp.planners.wmvct_train`")
        try:
            with np.load(path, allow_pickle=False) as f:
                state = {k: torch.from_numpy(f[k]) for k in f.files if not k.startswith("meta_")}
                meta = dict(zip(f["meta_keys"].tolist(), f["meta_values"].tolist())) if "meta_keys" in f.files else {}
            nf = state["net.0.weight"].shape[1]
            hidden = state["net.0.weight"].shape[0]
            m = cls(nf, hidden)
            m.load_state_dict(state)
        except Exception as e:
            raise ValueError(f"{path} is not a usable WMVCT roll/pitch model ({type(e).__name__}: {str(e).strip().splitlines()[0]}); retrain it with `python -m vwarp.planners.wmvct_train`") from None
        m.meta = meta
        return m.to(device).eval()


def weights_path(preset: str) -> Path:
    """Shipped roll/pitch weights of ``preset``: ``vwarp/planners/weights/wmvct_<preset>.npz``."""
    return WEIGHTS_DIR / f"wmvct_{preset}.npz"
