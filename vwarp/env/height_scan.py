"""The metric height scan: a coarse, robot-centred elevation map in metres, beyond the paper's observation.

The paper's policy sees the terrain only through the SWAE latent of the min-max normalised patch, which is blind to
the terrain's amplitude and, trained on one rock layout, learns where it is rather than what lies ahead
(``benchmarks/observation_probe.py``, RESULTS.md session 23: on 16 layouts an 8 x 8 height scan foresaw trouble on
a new layout better than the latent, AUC 0.73 vs 0.64). The scan is the patch averaged over ``cells x cells``
equal cells, in metres, relative to the height at the patch centre (the robot's reference point, the mean of the
four central pixels). Cell ``(i, j)`` covers rows ``i k .. (i + 1) k - 1`` and columns ``j k .. (j + 1) k - 1``
(``k = pixels / cells``) of the patch's layout (:mod:`vwarp.env.patch`: rows forward, columns left); flattened
row-major, ``(N, cells * cells)``.

Torch only (no Warp): the env computes it, and an exported policy computes it inside the model from the patch and its
height range, so that a robot's onboard helper (:class:`vwarp.learn.export.OnboardPolicy`) gets the same numbers.
"""

from __future__ import annotations

import torch

#: Cells per side of the scan (``vwarp.train --height-scan-obs``): 8 x 8 cells of 8 x 8 pixels.
SCAN_CELLS = 8


def height_scan(patch: torch.Tensor, metres_per_unit: torch.Tensor | float, cells: int = SCAN_CELLS) -> torch.Tensor:
    """``(N, cells * cells)`` cell-mean heights (m) of the patches ``(N, 1, P, P)`` relative to each patch's centre.

    ``metres_per_unit``: metres per unit of the patch's values, ``(N,)`` or a number: half the height range (m) for
    min-max patches in [-1, 1] (``0.5 * relief``), the scale for ``"relative"`` patches, 1 for raw heights. ``P`` must
    be even and a multiple of ``cells`` (``ValueError`` otherwise).
    """
    pixels = patch.shape[-1]
    if not torch.jit.is_tracing():  # an exported model's patch shape is fixed: no checks in its trace
        if patch.dim() != 4 or patch.shape[1] != 1 or patch.shape[2] != patch.shape[3]:
            raise ValueError(f"patches must have shape (N, 1, P, P), got {tuple(patch.shape)}")
        if cells < 1 or pixels % cells or pixels % 2:
            raise ValueError(f"a height scan of {cells} x {cells} cells needs an even patch side divisible by {cells}, got {pixels}")
    c = pixels // 2
    centre = patch[:, 0, c - 1 : c + 1, c - 1 : c + 1].mean(dim=(1, 2))
    k = pixels // cells
    scan = torch.nn.functional.avg_pool2d(patch, kernel_size=k, stride=k).flatten(1)
    scale = metres_per_unit[:, None] if isinstance(metres_per_unit, torch.Tensor) else metres_per_unit
    return (scan - centre[:, None]) * scale
