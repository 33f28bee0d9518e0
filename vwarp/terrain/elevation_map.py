"""Elevation maps: a grid of heights with a metric extent.

Coordinate convention (used by every module of vwarp)
-----------------------------------------------------
World frame: origin at the centre of the map, ``x`` forward, ``y`` left, ``z`` up (metres).

An :class:`ElevationMap` stores ``heights`` with shape ``(nx, ny)``: axis 0 runs along ``+x``,
axis 1 along ``+y``. The samples sit on grid *vertices* that span the extent exactly::

    x(i) = -size_x / 2 + i * size_x / (nx - 1),   i = 0 .. nx-1
    y(j) = -size_y / 2 + j * size_y / (ny - 1),   j = 0 .. ny-1

so ``heights[0, 0]`` is the corner at ``(-size_x/2, -size_y/2)`` and ``heights[-1, -1]`` the corner at
``(+size_x/2, +size_y/2)``. Between vertices the surface is bilinear. Outside the extent the surface is
*clamped to the edge*: a query at ``(x, y)`` returns the height at the nearest point of the map, so the
terrain continues as a flat-topped "skirt" and its gradient there is zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ElevationMap:
    """Heights on a regular grid plus the metric extent of the grid.

    Attributes:
        heights: float32 array of shape ``(nx, ny)`` in metres, axis 0 along +x, axis 1 along +y.
        size_x: extent along x in metres (distance between the first and the last vertex).
        size_y: extent along y in metres.
    """

    heights: np.ndarray
    size_x: float
    size_y: float

    def __post_init__(self):
        h = np.asarray(self.heights)
        if h.ndim != 2:
            raise ValueError(f"heights must be a 2-D array, got shape {h.shape}")
        if h.shape[0] < 2 or h.shape[1] < 2:
            raise ValueError(f"heights must be at least 2 x 2, got {h.shape[0]} x {h.shape[1]}")
        if not np.issubdtype(h.dtype, np.number) or np.issubdtype(h.dtype, np.complexfloating):
            raise ValueError(f"heights must be real numbers, got dtype {h.dtype}")
        bad = ~np.isfinite(h)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(f"heights contain {int(bad.sum())} non-finite value(s) (NaN/Inf), first at index ({i}, {j})")
        with np.errstate(over="ignore", invalid="ignore"):
            h32_check = h.astype(np.float32)
        if not np.all(np.isfinite(h32_check)):
            raise ValueError("heights overflow float32 (|h| > 3.4e38 m)")
        for name, v in (("size_x", self.size_x), ("size_y", self.size_y)):
            if not np.isfinite(v) or v <= 0.0:
                raise ValueError(f"{name} must be a positive finite extent in metres, got {v}")
        # a read-only copy: the caller's array stays theirs (and writable), and no view of it can change the map
        h32 = np.array(h, dtype=np.float32, order="C", copy=True)
        h32.setflags(write=False)
        object.__setattr__(self, "heights", h32)
        object.__setattr__(self, "size_x", float(self.size_x))
        object.__setattr__(self, "size_y", float(self.size_y))

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape ``(nx, ny)``."""
        return self.heights.shape

    @property
    def cell_x(self) -> float:
        """Vertex spacing along x in metres."""
        return self.size_x / (self.shape[0] - 1)

    @property
    def cell_y(self) -> float:
        """Vertex spacing along y in metres."""
        return self.size_y / (self.shape[1] - 1)

    def grid(self) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates of the vertices: ``(xs, ys)`` with shapes ``(nx,)`` and ``(ny,)`` in metres."""
        nx, ny = self.shape
        return (np.linspace(-self.size_x / 2, self.size_x / 2, nx), np.linspace(-self.size_y / 2, self.size_y / 2, ny))

    def world_to_index(self, x, y):
        """Continuous (fractional) grid indices of world points, clamped to the map: returns ``(fi, fj)``."""
        nx, ny = self.shape
        fi = np.clip((np.asarray(x, dtype=np.float64) + self.size_x / 2) / self.cell_x, 0.0, nx - 1)
        fj = np.clip((np.asarray(y, dtype=np.float64) + self.size_y / 2) / self.cell_y, 0.0, ny - 1)
        return fi, fj

    def index_to_world(self, i, j):
        """World coordinates ``(x, y)`` in metres of (possibly fractional) grid indices ``(i, j)``."""
        return (np.asarray(i) * self.cell_x - self.size_x / 2, np.asarray(j) * self.cell_y - self.size_y / 2)

    def scaled(self, factor: float) -> "ElevationMap":
        """A copy with every height multiplied by ``factor``."""
        return ElevationMap(self.heights * np.float32(factor), self.size_x, self.size_y)

    def __repr__(self) -> str:
        h = self.heights
        return (
            f"ElevationMap({h.shape[0]}x{h.shape[1]} px, {self.size_x:g} x {self.size_y:g} m, "
            f"z in [{h.min():.3f}, {h.max():.3f}] m)"
        )
