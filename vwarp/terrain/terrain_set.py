"""A set of interpolated terrain levels (paper Eq. 1) held on a Warp device as two base maps."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..checks import is_integer
from .device import TerrainData
from .elevation_map import ElevationMap

#: Terrain material of the paper (Sec. III-A): Coulomb friction and restitution.
DEFAULT_FRICTION = 0.9
DEFAULT_RESTITUTION = 0.01
#: The largest restitution a terrain accepts: the vehicle contacts are critically damped (about 0 restitution), and
#: above this a recorded value would claim a bounce the simulator does not make.
MAX_RESTITUTION = 0.05


def _vertex_blocks(n: int, cell: float, block: float, nb: int) -> tuple[np.ndarray, np.ndarray]:
    """First and last block (along one axis) that a cell next to each of the ``n`` vertices overlaps.

    Vertex ``i`` at ``i * cell`` m is a corner of the cells ``[i - 1, i]`` and ``[i, i + 1]``: every block those cells
    overlap (by more than rounding) needs its height, whether or not the vertex lies inside the block (where cells are
    coarser along one axis than the block side's grid, a block can hold a cell's interior but none of its vertices).
    """
    tol = 1e-6
    i = np.arange(n)
    first = np.floor(np.maximum(i - 1, 0) * cell / block + tol).astype(int)
    last = np.ceil(np.minimum(i + 1, n - 1) * cell / block - tol).astype(int) - 1
    first = np.clip(first, 0, nb - 1)
    return first, np.clip(np.maximum(last, first), 0, nb - 1)


def _block_bounds(h: np.ndarray, m: ElevationMap, block: float) -> np.ndarray:
    """(min, max) of ``h`` over each ``block``-metre block and its 8 neighbours, shape (nbx, nby, 2).

    Block ``(bx, by)`` covers x in ``[-size_x/2 + bx*block, -size_x/2 + (bx+1)*block]``; it takes the heights of every
    vertex of every grid cell that overlaps it (a vertex on a block border counts for both neighbours), so the bound
    holds for the bilinear surface everywhere, also on grids with other spacings along x and y.
    """
    nx, ny = h.shape
    nbx = max(1, int(np.ceil(m.size_x / block)))
    nby = max(1, int(np.ceil(m.size_y / block)))
    lo = np.full((nbx, nby), np.inf)
    hi = np.full((nbx, nby), -np.inf)
    fx, lx = _vertex_blocks(nx, m.cell_x, block, nbx)
    fy, ly = _vertex_blocks(ny, m.cell_y, block, nby)
    for dx in range(int((lx - fx).max()) + 1):
        for dy in range(int((ly - fy).max()) + 1):
            gx, gy = np.meshgrid(np.minimum(fx + dx, lx), np.minimum(fy + dy, ly), indexing="ij")
            np.minimum.at(lo, (gx, gy), h)
            np.maximum.at(hi, (gx, gy), h)
    # dilate by one block in every direction
    plo = np.pad(lo, 1, constant_values=np.inf)
    phi = np.pad(hi, 1, constant_values=-np.inf)
    dlo = np.min([plo[i : i + nbx, j : j + nby] for i in range(3) for j in range(3)], axis=0)
    dhi = np.max([phi[i : i + nbx, j : j + nby] for i in range(3) for j in range(3)], axis=0)
    return np.stack([dlo, dhi], axis=-1).astype(np.float32)


#: most cells of the height grid for which the rugged map's per-cell quad (``TerrainData.rugged_quad``, 16 B a cell) is
#: built: at the cap 256 MiB on the device (and about twice that on the host while it is built); larger maps take four reads
QUAD_MAX_CELLS = 16 * 1024 * 1024


class TerrainSet:
    """Levels ``I_i = (1 - i/N) I_0 + (i/N) I_N`` for ``i = 0 .. N`` with ``N = num_levels - 1``.

    Only the two base maps live on the device; kernels evaluate a level from its weight ``i / N``
    (see :mod:`vwarp.terrain.device`). Build one with :meth:`from_maps`.

    Attributes:
        flat_map, rugged_map: the host copies of I_0 and I_N.
        num_levels: number of levels (N + 1).
        device: the Warp device holding the arrays.
        data: the :class:`~vwarp.terrain.device.TerrainData` struct passed to kernels.
    """

    def __init__(self, flat_map: ElevationMap, rugged_map: ElevationMap, num_levels: int, friction, restitution: float, device, requires_grad: bool, bound_cells: int = 8):
        if flat_map.shape != rugged_map.shape:
            raise ValueError(f"base maps differ in grid shape: {flat_map.shape} vs {rugged_map.shape}")
        if not (np.isclose(flat_map.size_x, rugged_map.size_x) and np.isclose(flat_map.size_y, rugged_map.size_y)):
            raise ValueError(
                f"base maps differ in extent: {flat_map.size_x} x {flat_map.size_y} m vs {rugged_map.size_x} x {rugged_map.size_y} m"
            )
        if int(num_levels) != num_levels or num_levels < 2:
            raise ValueError(f"num_levels must be an integer >= 2, got {num_levels}")
        if not (np.isfinite(restitution) and 0.0 <= restitution <= 1.0):
            raise ValueError(f"restitution must lie in [0, 1], got {restitution}")
        if restitution > MAX_RESTITUTION:
            raise ValueError(
                f"restitution {restitution} is not modelled: the simulator's contacts are critically damped (a restitution of about 0, "
                f"as the paper's {DEFAULT_RESTITUTION}); values up to {MAX_RESTITUTION} are accepted and recorded, a bouncier terrain is not simulated"
            )
        fr = np.asarray(friction, dtype=np.float32)
        if fr.ndim == 0:
            fr = np.full((2, 2), float(fr), dtype=np.float32)
        if fr.ndim != 2 or fr.shape[0] < 2 or fr.shape[1] < 2:
            raise ValueError(f"friction must be a scalar or a 2-D map of at least 2 x 2, got shape {fr.shape}")
        if not np.all(np.isfinite(fr)) or fr.min() < 0.0:
            raise ValueError("friction must be finite and non-negative everywhere")
        self.flat_map = flat_map
        self.rugged_map = rugged_map
        self.num_levels = int(num_levels)
        self.restitution = float(restitution)
        self.device = wp.get_device(device)
        self.friction_map = fr
        self.flat = wp.array(flat_map.heights, dtype=wp.float32, device=self.device, requires_grad=requires_grad)
        self.rugged = wp.array(rugged_map.heights, dtype=wp.float32, device=self.device, requires_grad=requires_grad)
        self.friction = wp.array(fr, dtype=wp.float32, device=self.device, requires_grad=requires_grad)
        d = TerrainData()
        d.flat = self.flat
        d.rugged = self.rugged
        d.friction = self.friction
        d.half_x = 0.5 * flat_map.size_x
        d.half_y = 0.5 * flat_map.size_y
        d.inv_cell_x = 1.0 / flat_map.cell_x
        d.inv_cell_y = 1.0 / flat_map.cell_y
        d.restitution = self.restitution
        if not is_integer(bound_cells) or bound_cells < 1:
            raise ValueError(f"bound_cells must be a positive integer (grid cells per block of the height bound), got {bound_cells!r}")
        self.bound_cells = int(bound_cells)
        d.block = float(self.bound_cells * min(flat_map.cell_x, flat_map.cell_y))
        self.data = d
        self.refresh_bounds()

    @classmethod
    def from_maps(
        cls,
        flat_map: ElevationMap,
        rugged_map: ElevationMap,
        num_levels: int = 100,
        device=None,
        friction=DEFAULT_FRICTION,
        restitution: float = DEFAULT_RESTITUTION,
        requires_grad: bool = False,
    ) -> "TerrainSet":
        """Hold I_0 (``flat_map``) and I_N (``rugged_map``) on ``device`` as ``num_levels`` levels.

        Args:
            flat_map, rugged_map: base maps with the same grid and extent.
            num_levels: N + 1 (100 training levels in the paper).
            device: Warp device (``"cpu"``, ``"cuda:0"``; ``None`` = Warp's default).
            friction: a scalar (default 0.9, the paper's) or a 2-D map of coefficients over the same extent.
            restitution: coefficient of restitution (default 0.01, the paper's), recorded with the terrain. The simulator's
                contacts (:mod:`vwarp.vehicle.kernels`) are critically damped, a restitution of about 0 whatever this
                value; above :data:`MAX_RESTITUTION` it is refused rather than silently ignored.
            requires_grad: allocate gradients for the base maps and the friction map (for ``wp.Tape``).
        """
        return cls(flat_map, rugged_map, num_levels, friction, restitution, device, requires_grad)

    def refresh_bounds(self) -> None:
        """Recompute the block height bounds (and whether the flat map is zero and the friction map uniform) from the
        device maps.

        Call this after changing the base-map heights or the friction map in place (e.g. gradient-based terrain design),
        and after turning on ``requires_grad`` of a map in place: the simulator skips contact queries that lie above
        these bounds, does not read a flat map that was zero when they were last computed, reads the rugged heights from
        their per-cell copy (``TerrainData.rugged_quad``) and a uniform friction map's value without a lookup, so a stale
        copy would give old heights and a flag set while a map needs gradients would keep them from it.
        (:class:`~vwarp.vehicle.Simulator` with ``differentiable=True`` calls it where the flags disagree with the maps'
        ``requires_grad``.) Arrays of unchanged shape are updated in place, so that CUDA graphs captured before keep
        reading them.
        """
        d = self.data
        flat = self.flat.numpy()
        # a zero flat map (the named terrains') is not read by the kernels: half the height loads. Not when
        # its heights need gradients (d h / d flat = 1 - w must still flow).
        d.flat_zero = int(not self.flat.requires_grad and not np.any(flat))
        # a uniform friction map (a scalar coefficient, the default) is not looked up: the same value, no gradient to lose
        fr = self.friction.numpy()
        d.friction_uniform = int(not self.friction.requires_grad and bool(np.all(fr == fr.flat[0])))
        d.bound_flat = self._device_array(getattr(d, "bound_flat", None), _block_bounds(flat, self.flat_map, d.block), wp.vec2)
        rugged = self.rugged.numpy()
        d.bound_rugged = self._device_array(getattr(d, "bound_rugged", None), _block_bounds(rugged, self.flat_map, d.block), wp.vec2)
        # each cell's four rugged heights side by side: a height lookup reads one vec4 instead of four floats (a zero
        # flat map and no gradients only; at most QUAD_MAX_CELLS cells, 16 bytes each)
        quad = bool(d.flat_zero) and not self.rugged.requires_grad and rugged[:-1, :-1].size <= QUAD_MAX_CELLS
        if quad:
            q = np.stack([rugged[:-1, :-1], rugged[1:, :-1], rugged[:-1, 1:], rugged[1:, 1:]], -1)
        else:
            q = np.zeros((1, 1, 4), dtype=np.float32)
        d.rugged_quad = self._device_array(getattr(d, "rugged_quad", None), np.ascontiguousarray(q, dtype=np.float32), wp.vec4)
        d.quad_ready = int(quad)

    def _device_array(self, old, values: np.ndarray, dtype):
        """``values`` (their last axis the components of the vector ``dtype``) as a device array of ``dtype``: written into
        ``old`` where it has their shape, else a new one."""
        if old is not None and tuple(old.shape) == values.shape[:-1] and old.dtype == dtype:
            old.assign(values)
            return old
        return wp.array(values, dtype=dtype, device=self.device)

    def lookup_flags_stale(self) -> bool:
        """True when a lookup shortcut is on although the map it skips now needs gradients (``requires_grad`` turned on
        after :meth:`refresh_bounds`): the tape's gradient would then miss that map."""
        d = self.data
        return bool((d.flat_zero and self.flat.requires_grad) or (d.quad_ready and self.rugged.requires_grad) or (d.friction_uniform and self.friction.requires_grad))

    @property
    def size_x(self) -> float:
        """Extent along x in metres."""
        return self.flat_map.size_x

    @property
    def size_y(self) -> float:
        """Extent along y in metres."""
        return self.flat_map.size_y

    def level_weight(self, level):
        """Weight ``i / N`` of level index ``level`` (int or array); raises for indices out of range."""
        lv = np.asarray(level)
        if not np.issubdtype(lv.dtype, np.integer):
            if not np.all(np.equal(np.mod(lv, 1), 0)):
                raise ValueError(f"level indices must be integers, got {level}")
            lv = lv.astype(np.int64)
        if np.any(lv < 0) or np.any(lv >= self.num_levels):
            raise ValueError(f"level index out of range [0, {self.num_levels - 1}]: {level}")
        return lv / float(self.num_levels - 1)

    def level_map(self, level: int) -> ElevationMap:
        """Host copy of level ``level`` as an :class:`ElevationMap` (for plots and files; kernels never need it)."""
        w = float(self.level_weight(level))
        h = (1.0 - w) * self.flat_map.heights + w * self.rugged_map.heights
        return ElevationMap(h.astype(np.float32), self.size_x, self.size_y)

    def __repr__(self) -> str:
        return f"TerrainSet({self.num_levels} levels, {self.size_x:g} x {self.size_y:g} m, rugged max {self.rugged_map.heights.max():.3f} m, device={self.device})"
