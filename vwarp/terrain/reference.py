"""Pure-numpy reference of the terrain queries, for tests and for host-side tools.

This module re-derives the convention of :mod:`vwarp.terrain.elevation_map` from its text, without
sharing code with the Warp functions of :mod:`vwarp.terrain.device`:

* vertex ``(i, j)`` of an ``(nx, ny)`` grid over ``size_x`` x ``size_y`` metres sits at
  ``x = -size_x/2 + i * size_x/(nx-1)``, ``y = -size_y/2 + j * size_y/(ny-1)``;
* between vertices the surface is bilinear;
* outside the extent a query returns the value at the nearest point of the map (clamp to the edge),
  so the gradient there is zero.

Level weight ``w`` blends the two base maps as in paper Eq. 1:
``h_w = (1 - w) * h_flat + w * h_rugged`` (``w = i / N`` for level ``i`` of ``N + 1``).

Gradient on cell boundaries (where the bilinear surface has a kink), following the device code:
on an interior grid line the cell of the *higher* index is used; on the border of the map itself
(``x = +-size_x/2`` or ``y = +-size_y/2``) and beyond it the derivative across that border is zero.

Every function is vectorised: ``x``, ``y`` (and ``w``) may be scalars or arrays that broadcast
together; computation is in float64.
"""

from __future__ import annotations

import numpy as np

from .elevation_map import ElevationMap


def _axis(u, size: float, n: int):
    """Lower vertex index, fraction in the cell, 1/spacing, and 'strictly inside' mask along one axis.

    The query coordinate ``u`` (m) is clamped to ``[-size/2, size/2]`` first (nearest point of the map),
    then converted to a vertex index.
    """
    u = np.asarray(u, dtype=np.float64)
    half = 0.5 * float(size)
    spacing = float(size) / (n - 1)
    uc = np.minimum(np.maximum(u, -half), half)
    f = (uc + half) / spacing  # continuous vertex index in [0, n-1]
    lo = np.floor(f).astype(np.int64)
    lo = np.minimum(np.maximum(lo, 0), n - 2)  # the last vertex belongs to the last cell
    frac = f - lo
    inside = (u > -half) & (u < half)
    return lo, frac, 1.0 / spacing, inside


def _patch(grid: np.ndarray, size_x: float, size_y: float, x, y):
    """Bilinear value and its partial derivatives (per metre) of ``grid`` at ``(x, y)``."""
    g = np.asarray(grid, dtype=np.float64)
    nx, ny = g.shape
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    i, a, inv_dx, in_x = _axis(x, size_x, nx)
    j, b, inv_dy, in_y = _axis(y, size_y, ny)
    z00 = g[i, j]
    z10 = g[i + 1, j]
    z01 = g[i, j + 1]
    z11 = g[i + 1, j + 1]
    # Bilinear interpolation written as two linear interpolations (first along x, then along y).
    zx0 = z00 + a * (z10 - z00)
    zx1 = z01 + a * (z11 - z01)
    value = zx0 + b * (zx1 - zx0)
    d_da = (z10 - z00) + b * ((z11 - z01) - (z10 - z00))
    d_db = zx1 - zx0
    dx = np.where(in_x, d_da * inv_dx, 0.0)
    dy = np.where(in_y, d_db * inv_dy, 0.0)
    return value, dx, dy


def _check_pair(map_flat: ElevationMap, map_rugged: ElevationMap):
    if map_flat.shape != map_rugged.shape:
        raise ValueError(f"base maps differ in grid shape: {map_flat.shape} vs {map_rugged.shape}")
    if not (np.isclose(map_flat.size_x, map_rugged.size_x) and np.isclose(map_flat.size_y, map_rugged.size_y)):
        raise ValueError("base maps differ in extent")


def height_grad(map_flat: ElevationMap, map_rugged: ElevationMap, w, x, y):
    """Height (m) and gradient of level weight ``w`` at world points ``(x, y)`` (m).

    Args:
        map_flat, map_rugged: the base maps I_0 and I_N (same grid and extent).
        w: level weight(s), dimensionless (0 = flat, 1 = rugged); broadcasts with ``x``, ``y``.
        x, y: world coordinates in metres.

    Returns:
        ``(h, dh_dx, dh_dy)``: arrays of the broadcast shape; height in metres, slopes dimensionless.
    """
    _check_pair(map_flat, map_rugged)
    w = np.asarray(w, dtype=np.float64)
    h0, gx0, gy0 = _patch(map_flat.heights, map_flat.size_x, map_flat.size_y, x, y)
    h1, gx1, gy1 = _patch(map_rugged.heights, map_flat.size_x, map_flat.size_y, x, y)
    return (1.0 - w) * h0 + w * h1, (1.0 - w) * gx0 + w * gx1, (1.0 - w) * gy0 + w * gy1


def height(map_flat: ElevationMap, map_rugged: ElevationMap, w, x, y):
    """Height in metres of level weight ``w`` (Eq. 1) at world points ``(x, y)`` in metres."""
    return height_grad(map_flat, map_rugged, w, x, y)[0]


def normal(map_flat: ElevationMap, map_rugged: ElevationMap, w, x, y):
    """Unit upward normal ``normalize(-dh/dx, -dh/dy, 1)`` at ``(x, y)`` (m); shape ``broadcast + (3,)``."""
    _, gx, gy = height_grad(map_flat, map_rugged, w, x, y)
    n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def friction(friction_map, size_x: float, size_y: float, x, y):
    """Friction coefficient (dimensionless) at world points ``(x, y)`` (m).

    Args:
        friction_map: a scalar (uniform friction) or a 2-D grid of at least 2 x 2 coefficients whose
            vertices span the map extent exactly (its resolution may differ from the height grid's).
        size_x, size_y: extent of the map in metres.
        x, y: world coordinates in metres (clamped to the edge outside the map).
    """
    fm = np.asarray(friction_map, dtype=np.float64)
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    if fm.ndim == 0:
        return np.full(x.shape, float(fm))
    if fm.ndim != 2 or fm.shape[0] < 2 or fm.shape[1] < 2:
        raise ValueError(f"friction map must be a scalar or 2-D of at least 2 x 2, got shape {fm.shape}")
    return _patch(fm, size_x, size_y, x, y)[0]
