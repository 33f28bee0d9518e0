"""Device-side terrain: a Warp struct holding the two base maps of Eq. 1 and ``@wp.func``s on it.

Level ``i`` of ``N + 1`` is never stored: kernels receive a per-env *level weight* ``w = i / N`` and
evaluate ``h_w(x, y) = (1 - w) * h_flat(x, y) + w * h_rugged(x, y)`` (paper Eq. 1) on the fly.
All functions follow the convention of :mod:`vwarp.terrain.elevation_map` (origin at the map centre,
x forward, y left, z up, bilinear between vertices, clamped to the edge outside the map).

Because ``w`` and both base maps enter the kernels as ordinary (differentiable) inputs, ``wp.Tape``
propagates gradients to the level weight and to every base-map height.
"""

from __future__ import annotations

import warp as wp


@wp.struct
class TerrainData:
    """The terrain as kernels see it.

    Fields:
        flat: heights of I_0, shape (nx, ny), metres.
        rugged: heights of I_N, shape (nx, ny), metres.
        friction: friction coefficients on their own grid over the same extent, shape (fx, fy) >= 2 x 2.
        half_x, half_y: half extents of the map in metres.
        inv_cell_x, inv_cell_y: 1 / vertex spacing of the height grid, 1/m.
        restitution: coefficient of restitution of the terrain material (dimensionless; recorded, not read by the
            vehicle's critically damped contacts: see :class:`vwarp.terrain.TerrainSet`).
        bound_flat, bound_rugged: (min, max) height of each base map over each block of ``block`` metres
            and its 8 neighbours (a conservative bound used to skip contact queries far above ground).
        block: side of a bound block, m.
        flat_zero: 1 when I_0 is zero everywhere and needs no gradient (then a level's height is
            ``w * h_rugged`` and lookups read one map instead of two: the same values, half the loads), else 0.
            Set by :meth:`~vwarp.terrain.terrain_set.TerrainSet.refresh_bounds`.
        rugged_quad: per cell ``(i, j)`` of the height grid the rugged map's heights at its four vertices,
            ``(h[i, j], h[i + 1, j], h[i, j + 1], h[i + 1, j + 1])`` (m), shape (nx - 1, ny - 1): one read per lookup
            instead of four (+28 % for the fused vehicle step on an H100; benchmarks/RESULTS.md, "GPU lease 16").
            Built where ``quad_ready``.
        quad_ready: 1 when ``flat_zero`` holds, the rugged map needs no gradient and ``rugged_quad`` holds its
            heights (then :func:`terrain_height_grad` reads the quad: the same values, bit for bit), else 0. Set by
            :meth:`~vwarp.terrain.terrain_set.TerrainSet.refresh_bounds`, and only there: the quad is a copy of the
            heights, which the lookups read instead of the map (it needs ``flat_zero``, whose flat map it leaves out).
        friction_uniform: 1 when every friction coefficient is the same and needs no gradient (then
            :func:`terrain_friction` returns it without a lookup: the same value, bit for bit; +8 % for the fused vehicle
            step on an H100, benchmarks/RESULTS.md, "GPU lease 16"), else 0. Set by
            :meth:`~vwarp.terrain.terrain_set.TerrainSet.refresh_bounds`.
    """

    flat: wp.array2d(dtype=wp.float32)
    rugged: wp.array2d(dtype=wp.float32)
    friction: wp.array2d(dtype=wp.float32)
    half_x: wp.float32
    half_y: wp.float32
    inv_cell_x: wp.float32
    inv_cell_y: wp.float32
    restitution: wp.float32
    bound_flat: wp.array2d(dtype=wp.vec2)
    bound_rugged: wp.array2d(dtype=wp.vec2)
    block: wp.float32
    flat_zero: wp.int32
    friction_uniform: wp.int32
    rugged_quad: wp.array2d(dtype=wp.vec4)
    quad_ready: wp.int32


@wp.func
def _grid_coord(u: float, half: float, inv_cell: float, n: int):
    """Clamped continuous index along one axis and its derivative d(index)/du (0 when clamped).

    A NaN coordinate gives index 0 (never an index outside the grid: the caller's state stays NaN and is reported by
    the non-finite checks, instead of a read out of bounds).
    """
    f = (u + half) * inv_cell
    hi = float(n - 1)
    if f >= hi:
        return hi, 0.0
    if f > 0.0:
        return f, inv_cell
    return 0.0, 0.0


@wp.func
def _cell(f: float, n: int):
    """Lower vertex index of the cell holding continuous index ``f`` and the fraction within it."""
    i = wp.min(int(wp.floor(f)), n - 2)
    return i, f - float(i)


@wp.func
def _mix(t: TerrainData, w: float, i: int, j: int):
    """Height of level weight ``w`` at vertex ``(i, j)``: ``(1 - w) * flat + w * rugged`` (m); with
    ``t.flat_zero`` the flat map is not read (``(1 - w) * 0 + x == x``: bit-identical)."""
    h = w * t.rugged[i, j]
    if t.flat_zero == 0:
        h = (1.0 - w) * t.flat[i, j] + h
    return h


@wp.func
def terrain_height_grad(t: TerrainData, w: float, x: float, y: float):
    """Height (m) and its gradient (dh/dx, dh/dy) of level weight ``w`` at world point ``(x, y)``.

    Returns ``wp.vec3(h, dh/dx, dh/dy)``. The gradient is that of the bilinear patch (zero outside the map).
    """
    nx = t.flat.shape[0]
    ny = t.flat.shape[1]
    fi, dfi = _grid_coord(x, t.half_x, t.inv_cell_x, nx)
    fj, dfj = _grid_coord(y, t.half_y, t.inv_cell_y, ny)
    i, a = _cell(fi, nx)
    j, b = _cell(fj, ny)
    q = wp.vec4(0.0, 0.0, 0.0, 0.0)
    if t.quad_ready != 0:
        q = w * t.rugged_quad[i, j]
    else:
        q = wp.vec4(_mix(t, w, i, j), _mix(t, w, i + 1, j), _mix(t, w, i, j + 1), _mix(t, w, i + 1, j + 1))
    h00 = q[0]
    h10 = q[1]
    h01 = q[2]
    h11 = q[3]
    h = (1.0 - a) * (1.0 - b) * h00 + a * (1.0 - b) * h10 + (1.0 - a) * b * h01 + a * b * h11
    dha = (1.0 - b) * (h10 - h00) + b * (h11 - h01)
    dhb = (1.0 - a) * (h01 - h00) + a * (h11 - h10)
    return wp.vec3(h, dha * dfi, dhb * dfj)


@wp.func
def terrain_height(t: TerrainData, w: float, x: float, y: float):
    """Height in metres of level weight ``w`` (0 = flat I_0, 1 = rugged I_N) at world point ``(x, y)`` (m)."""
    return terrain_height_grad(t, w, x, y)[0]


@wp.func
def terrain_normal(t: TerrainData, w: float, x: float, y: float):
    """Unit upward surface normal of level weight ``w`` at ``(x, y)``: normalize(-dh/dx, -dh/dy, 1)."""
    hg = terrain_height_grad(t, w, x, y)
    return wp.normalize(wp.vec3(-hg[1], -hg[2], 1.0))


@wp.func
def terrain_friction(t: TerrainData, x: float, y: float):
    """Coulomb friction coefficient at ``(x, y)``: bilinear on the friction grid, clamped to the edge.

    Written as two lerps along x and one along y, so that equal corner values give that value exactly; with
    ``t.friction_uniform`` the map is not read beyond its first coefficient (the same value, bit for bit).
    """
    m = t.friction
    mu = float(0.0)
    if t.friction_uniform != 0:
        mu = m[0, 0]
    else:
        fx = m.shape[0]
        fy = m.shape[1]
        fi, dfi = _grid_coord(x, t.half_x, float(fx - 1) / (2.0 * t.half_x), fx)
        fj, dfj = _grid_coord(y, t.half_y, float(fy - 1) / (2.0 * t.half_y), fy)
        i, a = _cell(fi, fx)
        j, b = _cell(fj, fy)
        lo = m[i, j] + a * (m[i + 1, j] - m[i, j])
        hi = m[i, j + 1] + a * (m[i + 1, j + 1] - m[i, j + 1])
        mu = lo + b * (hi - lo)
    return mu


@wp.func
def _block_upper_bound(t: TerrainData, w: float, bx: int, by: int):
    """The level-``w`` upper bound (m) stored for block ``(bx, by)`` (clamped to the grid of blocks): it holds over the
    block and its 8 neighbours."""
    bx = wp.clamp(bx, 0, t.bound_flat.shape[0] - 1)
    by = wp.clamp(by, 0, t.bound_flat.shape[1] - 1)
    f = t.bound_flat[bx, by]
    r = t.bound_rugged[bx, by]
    a = 1.0 - w
    return wp.where(a >= 0.0, a * f[1], a * f[0]) + wp.where(w >= 0.0, w * r[1], w * r[0])


@wp.func
def terrain_upper_bound(t: TerrainData, w: float, x: float, y: float):
    """An upper bound (m) of the level-``w`` height at every point within one ``t.block`` of ``(x, y)`` in x and y."""
    return _block_upper_bound(t, w, int(wp.floor((x + t.half_x) / t.block)), int(wp.floor((y + t.half_y) / t.block)))


@wp.func
def terrain_upper_bound_box(t: TerrainData, w: float, x0: float, x1: float, y0: float, y1: float, max_reads: int):
    """An upper bound (m) of the level-``w`` height over the box ``[x0, x1] x [y0, y1]`` (m, ``x0 <= x1``, ``y0 <= y1``).

    Each block's bound covers its 8 neighbours, so one read covers 3 x 3 blocks: a box spanning ``a x b`` blocks takes
    ``ceil(a / 3) * ceil(b / 3)`` reads. Where that is more than ``max_reads``, a coordinate is not finite or a
    block's bound is not (a NaN height) it returns 1e30 m: no bound. Points outside the map have the heights of its
    edge (clamped lookups), which the edge blocks' bounds hold, so clamping the block indices keeps the bound.
    """
    no_bound = float(1.0e30)
    span_x = (x1 - x0) / t.block
    span_y = (y1 - y0) / t.block
    limit = float(3 * max_reads + 3)
    # (a NaN fails every comparison: no bound)
    if not (span_x >= 0.0 and span_y >= 0.0 and span_x <= limit and span_y <= limit and wp.abs(x0) < 1.0e6 and wp.abs(y0) < 1.0e6):
        return no_bound
    bx0 = int(wp.floor((x0 + t.half_x) / t.block))
    bx1 = int(wp.floor((x1 + t.half_x) / t.block))
    by0 = int(wp.floor((y0 + t.half_y) / t.block))
    by1 = int(wp.floor((y1 + t.half_y) / t.block))
    nx = (bx1 - bx0) / 3 + 1
    ny = (by1 - by0) / 3 + 1
    if nx * ny > max_reads:
        return no_bound
    bound = float(-1.0e30)
    finite = bool(True)
    for i in range(nx):
        for j in range(ny):
            b = _block_upper_bound(t, w, bx0 + 1 + 3 * i, by0 + 1 + 3 * j)
            # (wp.max drops a NaN: a NaN height in a block must give no bound, as the per-point bound's NaN does)
            finite = finite and wp.isfinite(b)
            bound = wp.max(bound, b)
    if not finite:
        return no_bound
    return bound


@wp.kernel
def sample_height_kernel(
    t: TerrainData,
    weights: wp.array(dtype=wp.float32),
    xs: wp.array(dtype=wp.float32),
    ys: wp.array(dtype=wp.float32),
    out_h: wp.array(dtype=wp.float32),
    out_n: wp.array(dtype=wp.vec3),
    out_mu: wp.array(dtype=wp.float32),
):
    """Batched query: height, normal and friction at points ``(xs[k], ys[k])`` on level weight ``weights[k]``."""
    k = wp.tid()
    w = weights[k]
    out_h[k] = terrain_height(t, w, xs[k], ys[k])
    out_n[k] = terrain_normal(t, w, xs[k], ys[k])
    out_mu[k] = terrain_friction(t, xs[k], ys[k])
