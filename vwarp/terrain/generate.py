"""Procedural elevation maps: the synthetic rock testbed and flat ground (numpy, deterministic per seed)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from ..checks import is_integer, is_real
from .elevation_map import ElevationMap


@dataclass(frozen=True)
class RockTestbedParams:
    """Parameters of :func:`rock_testbed`. Lengths in metres.

    Attributes:
        size_x, size_y: metric extent of the map.
        nx, ny: grid vertices along x and y.
        rock_size: mean rock diameter (footprint) in metres.
        rock_size_spread: relative standard deviation of the diameter (log-normal).
        max_height: the map is scaled so that its highest point is exactly this height.
        num_rocks: number of rocks placed (stacking happens where footprints overlap).
        boulder_fraction: share of rocks that are boulders (1.5 to 2.5 times the mean size).
        flank_exponent: super-ellipsoid exponent of the rock profile; > 2 gives steep flanks and flat tops.
        base_height: rocks rest on a ground plane at this height before the final scaling.
        margin: share of each side kept free of rock centres (0 = rocks up to the edge).
        settle: where a new rock comes to rest on what lies under its footprint, between the lowest
            point (0) and the mean height (1) there; larger values build taller stacks.
    """

    size_x: float
    size_y: float
    nx: int
    ny: int
    rock_size: float
    rock_size_spread: float = 0.35
    max_height: float = 0.5
    num_rocks: int = 400
    boulder_fraction: float = 0.08
    flank_exponent: float = 4.0
    base_height: float = 0.0
    margin: float = 0.0
    settle: float = 0.8


#: Presets of the rock testbed. ``v4w``: the physical indoor testbed of the paper (3.1 x 1.3 m, rocks of
#: ~0.3 m, highest point 0.5 m) at 1 cm per pixel. ``hmmwv``: the paper's simulation scale (31.5 x 31.5 m,
#: 150 x 150 px, heights 0 to 7 m); the original tiles the 2.88 m testbed scan 3 x 3 over 31.5 m, so its
#: rocks appear ~3.6x larger than in the testbed: ~1.1 m, plus boulders.
ROCK_PRESETS: dict[str, RockTestbedParams] = {
    "v4w": RockTestbedParams(size_x=3.1, size_y=1.3, nx=311, ny=131, rock_size=0.3, max_height=0.5, num_rocks=220),
    "hmmwv": RockTestbedParams(size_x=31.5, size_y=31.5, nx=150, ny=150, rock_size=1.6, max_height=7.0, num_rocks=700),
}


def _params(preset: str, overrides: dict) -> RockTestbedParams:
    if preset not in ROCK_PRESETS:
        raise ValueError(f"unknown terrain preset {preset!r}; choose one of {sorted(ROCK_PRESETS)}")
    names = {f.name for f in fields(RockTestbedParams)}
    unknown = set(overrides) - names
    if unknown:
        raise ValueError(f"unknown rock_testbed parameter(s) {sorted(unknown)}; valid: {sorted(names)}")
    p = replace(ROCK_PRESETS[preset], **overrides)
    for name in ("nx", "ny", "num_rocks"):
        v = getattr(p, name)
        if not is_integer(v):
            raise TypeError(f"{name} must be an integer, got {v!r}")
    for f in fields(RockTestbedParams):
        v = getattr(p, f.name)
        if f.name not in ("nx", "ny", "num_rocks") and not (is_real(v) and math.isfinite(v)):
            raise ValueError(f"{f.name} must be a finite number, got {v!r}")
    for name in ("size_x", "size_y", "rock_size", "max_height", "flank_exponent"):
        if not getattr(p, name) > 0:
            raise ValueError(f"{name} must be positive, got {getattr(p, name)}")
    for name, lo, hi in (("rock_size_spread", 0.0, math.inf), ("boulder_fraction", 0.0, 1.0), ("margin", 0.0, 1.0), ("settle", 0.0, 1.0)):
        v = getattr(p, name)
        if not lo <= v <= hi:
            raise ValueError(f"{name} must lie in [{lo:g}, {hi:g}], got {v}")
    if p.nx < 2 or p.ny < 2:
        raise ValueError(f"grid must be at least 2 x 2, got {p.nx} x {p.ny}")
    if p.num_rocks < 1:
        raise ValueError(f"num_rocks must be >= 1, got {p.num_rocks}")
    return p


def _rock_profile(dx, dy, radius_a, radius_b, height, exponent):
    """Height of one super-ellipsoid rock over local coordinates (dx, dy); 0 outside its footprint."""
    r = (np.abs(dx / radius_a) ** exponent + np.abs(dy / radius_b) ** exponent) ** (1.0 / exponent)
    inside = r < 1.0
    z = np.zeros(r.shape)
    z[inside] = height * (1.0 - r[inside] ** exponent) ** (1.0 / exponent)
    return z


def rock_testbed(preset: str = "v4w", seed: int = 0, tiles: int = 1, **overrides) -> ElevationMap:
    """A seeded synthetic rock testbed: randomly placed, stacked rocks and boulders with steep flanks.

    Each rock is a rotated super-ellipsoid cap (flat-ish top, steep flanks). Rocks are placed one after
    another; a rock whose footprint overlaps earlier rocks rests on them (its base is raised to
    ``min + settle * (mean - min)`` of the surface under its footprint), which produces stacks. Finally the map is scaled so its
    highest point equals ``max_height``. The generator uses only numpy's PCG64 stream of ``seed``, so the
    same seed gives the same map on every machine.

    Args:
        preset: ``"v4w"`` (3.1 x 1.3 m testbed) or ``"hmmwv"`` (31.5 x 31.5 m simulation map).
        seed: random seed.
        tiles: a rock field of ``tiles x tiles`` maps of the preset's (and ``overrides``') extent, grid spacing and rock
            density in one (``tiles**2`` times the rocks, placed over the whole field, so no seams), scaled so that the
            highest points of its tiles average ``max_height``: ``tiles**2`` layouts of the recipe side by side. 1 (the
            default) is the preset's map.
        **overrides: any field of :class:`RockTestbedParams` (e.g. ``rock_size=0.2``, ``max_height=0.4``).

    Returns:
        ElevationMap with heights in ``[base_height * scale, max_height]`` metres (``tiles`` > 1: the field's highest
        point may exceed ``max_height``; its tiles' maxima average it).
    """
    if int(tiles) != tiles or tiles < 1:
        raise ValueError(f"tiles must be a positive integer, got {tiles}")
    tiles = int(tiles)
    p = _params(preset, overrides)
    tile_nx, tile_ny = p.nx, p.ny
    if tiles > 1:
        p = replace(p, size_x=p.size_x * tiles, size_y=p.size_y * tiles, nx=(p.nx - 1) * tiles + 1, ny=(p.ny - 1) * tiles + 1, num_rocks=p.num_rocks * tiles * tiles)
    rng = np.random.Generator(np.random.PCG64(seed))
    xs = np.linspace(-p.size_x / 2, p.size_x / 2, p.nx)
    ys = np.linspace(-p.size_y / 2, p.size_y / 2, p.ny)
    h = np.full((p.nx, p.ny), p.base_height, dtype=np.float64)
    cell = min(p.size_x / (p.nx - 1), p.size_y / (p.ny - 1))
    for _ in range(p.num_rocks):
        boulder = rng.random() < p.boulder_fraction
        size = p.rock_size * np.exp(rng.normal(0.0, p.rock_size_spread))
        if boulder:
            size *= rng.uniform(1.5, 2.5)
        size = max(size, 3.0 * cell)
        a = 0.5 * size * rng.uniform(0.8, 1.25)
        b = 0.5 * size * rng.uniform(0.55, 1.0)
        height = size * rng.uniform(0.35, 0.75)
        theta = rng.uniform(0.0, np.pi)
        mx, my = p.margin * p.size_x / 2, p.margin * p.size_y / 2
        cx = rng.uniform(-p.size_x / 2 + mx, p.size_x / 2 - mx)
        cy = rng.uniform(-p.size_y / 2 + my, p.size_y / 2 - my)
        exponent = p.flank_exponent * rng.uniform(0.75, 1.25)
        rad = max(a, b)
        i0, i1 = np.searchsorted(xs, [cx - rad, cx + rad])
        j0, j1 = np.searchsorted(ys, [cy - rad, cy + rad])
        i1, j1 = min(i1 + 1, p.nx), min(j1 + 1, p.ny)
        if i1 <= i0 or j1 <= j0:
            continue
        gx, gy = (xs[i0:i1] - cx)[:, None], (ys[j0:j1] - cy)[None, :]  # broadcast to the (i, j) patch
        c, s = np.cos(theta), np.sin(theta)
        lx, ly = c * gx + s * gy, -s * gx + c * gy
        z = _rock_profile(lx, ly, a, b, height, exponent)
        footprint = z > 0.0
        if not footprint.any():
            continue
        patch = h[i0:i1, j0:j1]
        # The rock settles on what lies under it (between the lowest and the mean height under its
        # footprint), so rocks on rocks form stacks, and a rock beside a boulder leans on it.
        under = patch[footprint]
        rest = under.min() + p.settle * (under.mean() - under.min())
        np.maximum(patch, np.where(footprint, rest + z, patch), out=patch)
    if tiles == 1:
        top = h.max()
    else:  # the mean of the tiles' highest points (a tile's vertices: its own and its far edge's)
        top = float(np.mean([h[i * (tile_nx - 1) : (i + 1) * (tile_nx - 1) + 1, j * (tile_ny - 1) : (j + 1) * (tile_ny - 1) + 1].max() for i in range(tiles) for j in range(tiles)]))
    if top <= 0:
        raise ValueError("the generated map has no height above zero; increase num_rocks or rock_size")
    h *= p.max_height / top
    return ElevationMap(h.astype(np.float32), p.size_x, p.size_y)


def flat(size_x: float = 3.1, size_y: float = 1.3, nx: int = 311, ny: int = 131, height: float = 0.0) -> ElevationMap:
    """Flat ground at ``height`` metres over ``size_x`` x ``size_y`` metres (I_0 of Eq. 1)."""
    for name, v in (("nx", nx), ("ny", ny)):
        if not is_integer(v):
            raise TypeError(f"{name} must be an integer, got {v!r}")
    if nx < 2 or ny < 2:
        raise ValueError(f"grid must be at least 2 x 2, got {nx} x {ny}")
    return ElevationMap(np.full((nx, ny), height, dtype=np.float32), size_x, size_y)


def flat_like(m: ElevationMap, height: float = 0.0) -> ElevationMap:
    """Flat ground with the grid and extent of ``m``."""
    return flat(m.size_x, m.size_y, m.shape[0], m.shape[1], height)


def plane(size_x: float, size_y: float, nx: int, ny: int, slope_x: float = 0.0, slope_y: float = 0.0, z0: float = 0.0) -> ElevationMap:
    """A tilted plane ``z = z0 + slope_x * x + slope_y * y`` (slopes dimensionless, dz/dx and dz/dy)."""
    xs = np.linspace(-size_x / 2, size_x / 2, nx)
    ys = np.linspace(-size_y / 2, size_y / 2, ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return ElevationMap((z0 + slope_x * gx + slope_y * gy).astype(np.float32), size_x, size_y)
