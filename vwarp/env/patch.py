"""Robot-centred, heading-aligned elevation patches cut from the current terrain level on a Warp device.

This is the observation of the paper (Sec. III-B / IV-A): the elevation map is shifted so the robot is at the
centre, rotated by its yaw, and a ``64 x 64`` patch is cropped and min-max normalised to ``[-1, 1]``
before it goes to the frozen SWAE encoder (:mod:`vwarp.encoders.swae`). Here the patch is not cut from an
image: each pixel is one bilinear sample ``terrain_height(t, w, x, y)`` of the env's current level
(:mod:`vwarp.terrain.device`), so patches of any metric size and resolution come from the same maps.

Patch convention
----------------
A patch ``P`` (shape ``(pixels, pixels)``, in the output ``(B, 1, pixels, pixels)``) is an elevation map in
the *robot frame*, laid out like :class:`vwarp.terrain.ElevationMap`:

* axis 0 (rows, index ``r``) runs along the robot's **forward** axis: ``r = 0`` is the rearmost row,
  ``r = pixels - 1`` the frontmost; the front half is ``P[pixels // 2:, :]``.
* axis 1 (columns, index ``c``) runs along the robot's **left** axis: ``c = 0`` is the rightmost column,
  ``c = pixels - 1`` the leftmost.

(Displayed with ``imshow(P.T, origin="lower")`` forward points right and left points up, as a map of the
robot frame; with ``imshow(P[::-1, ::-1])`` forward points up like a driver's view.)

Samples sit at pixel *centres*: with pixel size ``d = L / pixels`` (``L`` the metric patch size)::

    u(r) = (r + 0.5) * d - L / 2     # forward offset in metres, r = 0 .. pixels-1
    v(c) = (c + 0.5) * d - L / 2     # leftward offset in metres, c = 0 .. pixels-1
    x_w = x + cos(yaw) * u - sin(yaw) * v
    y_w = y + sin(yaw) * u + cos(yaw) * v
    P[r, c] = terrain_height(t, w, x_w, y_w)

so the robot's reference point ``(x, y)`` lies at the patch centre, between pixels ``31`` and ``32`` on both
axes, and the patch covers exactly ``[-L/2, L/2]^2`` of the robot frame. Outside the map the terrain is
clamped to the edge (the convention of :mod:`vwarp.terrain.elevation_map`).

Normalisations (``NORMALISATIONS``)
----------------------------------
* ``"minmax"`` (the original's): ``2 * (P - min P) / (max P - min P) - 1`` per patch, in ``[-1, 1]``; a patch
  whose height range is at most ``flat_eps`` metres (flat ground, a level of weight 0) becomes all zeros (plus
  ``FLAT_REL`` of the heights' magnitude: float32 rounding of flat ground at the altitude of an imported map).
  Note: this is invariant to scaling the heights, so with a flat base map I_0 every level ``w > 0`` of a
  TerrainSet gives the *same* patch at the same pose -- the latent does not see the level's amplitude.
* ``"relative"``: ``(P - z_ref) / scale``, dimensionless; ``z_ref`` is the vehicle's ``z`` (m) per env
  when given, else the terrain height under the robot's reference point; ``scale`` in metres (default 1).
* ``"none"``: raw heights in metres.

Patch sizes (``PATCH_SIZE``, metres)
-----------------------------------
* ``"hmmwv"``: 13.44 m = 64 map pixels of 0.21 m, exactly the original's crop of its 150 x 150 px,
  31.5 m map (``~2.7`` HMMWV lengths of 4.9 m, ``~0.43`` of the map's side).
* ``"v4w"``: 1.28 m = 64 pixels of 2 cm. Keeping the HMMWV's 2.7 vehicle lengths would give ~2.3 m, almost
  twice the 1.3 m width of the indoor course, so most of every patch would be the clamped skirt outside
  the course. 1.28 m is the largest power-of-two-pixel patch that still fits the course width when the
  car drives along its centre line; it covers ~1.5 car lengths (0.863 m), 0.64 m ahead (two rock
  diameters of ~0.3 m, i.e. the next obstacle), and its 2 cm pixels resolve a 0.3 m rock with ~15 px --
  about the 5-7 px per rock of the original's 0.21 m pixels on ~1.1 m rocks, with margin.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from vwarp.cpu_shards import ShardLauncher, check_cpu_threads, shard_ranges, sharding_applies
from vwarp.terrain.device import TerrainData, terrain_height

#: Side of a patch in pixels (the paper's 64 x 64).
PATCH_PIXELS = 64

#: Metric side ``L`` (m) of the square patch per vehicle preset; see the module docstring for the choice.
PATCH_SIZE: dict[str, float] = {"hmmwv": 64 * 0.21, "v4w": 64 * 0.02}

#: Normalisation modes of :func:`cut_patches`.
NORMALISATIONS = ("minmax", "relative", "none")
_MODE = {"none": 0, "minmax": 1, "relative": 2}

#: Default height range (m) at or below which a ``"minmax"`` patch counts as flat and becomes zeros (plus the
#: rounding of float32 heights at the patch's altitude: :func:`flat_threshold`).
FLAT_EPS = 1e-5
#: Relative float32 rounding allowed on top of ``flat_eps``: flat ground at 350 m has a bilinear range of ~6e-5 m.
FLAT_REL = 1e-6


@wp.func
def flat_threshold(lo: float, hi: float, flat_eps: float):
    """Height range (m) at or below which a patch with extrema ``lo``, ``hi`` (m) counts as flat: ``flat_eps`` plus
    ``FLAT_REL`` times the larger magnitude (float32 rounding grows with the altitude of imported maps)."""
    return flat_eps + FLAT_REL * wp.max(wp.abs(lo), wp.abs(hi))


def patch_size(size) -> float:
    """Metric patch side in metres from a preset name (``"hmmwv"``, ``"v4w"``) or a positive number (m)."""
    if isinstance(size, str):
        if size not in PATCH_SIZE:
            raise ValueError(f"unknown patch preset {size!r}; choose one of {sorted(PATCH_SIZE)} or give metres")
        return PATCH_SIZE[size]
    s = float(size)
    if not (math.isfinite(s) and s > 0.0):
        raise ValueError(f"patch size must be a positive finite length in metres, got {size}")
    return s


def patch_offsets(size, pixels: int = PATCH_PIXELS) -> np.ndarray:
    """Robot-frame offsets (m) of the pixel centres along one patch axis: shape ``(pixels,)``, ascending.

    Row ``r`` sits ``offsets[r]`` metres ahead of the robot, column ``c`` ``offsets[c]`` metres to its left.
    """
    L = patch_size(size)
    return ((np.arange(pixels) + 0.5) * (L / pixels) - 0.5 * L).astype(np.float64)


@wp.func
def patch_point(x: float, y: float, cos_yaw: float, sin_yaw: float, u: float, v: float):
    """World point ``(x_w, y_w)`` (m) at forward offset ``u`` and leftward offset ``v`` (m) of a robot at ``(x, y)`` whose
    heading has cosine ``cos_yaw`` and sine ``sin_yaw``."""
    return wp.vec2(x + cos_yaw * u - sin_yaw * v, y + sin_yaw * u + cos_yaw * v)


@wp.func
def patch_value(t: TerrainData, x: float, y: float, cos_yaw: float, sin_yaw: float, w: float, u: float, v: float, mode: int, zref: float, inv_scale: float):
    """The patch's value at forward offset ``u`` and leftward offset ``v`` (m) of a robot at ``(x, y)`` heading with
    cosine ``cos_yaw`` and sine ``sin_yaw``, on level ``w``: the terrain height (m), relative to ``zref`` and scaled in
    ``mode`` 2 (``"relative"``)."""
    p = patch_point(x, y, cos_yaw, sin_yaw, u, v)
    h = terrain_height(t, w, p[0], p[1])
    if mode == 2:
        h = (h - zref) * inv_scale
    return h


@wp.kernel
def _patch_lines_kernel(
    t: TerrainData,
    xs: wp.array(dtype=wp.float32),
    ys: wp.array(dtype=wp.float32),
    yaws: wp.array(dtype=wp.float32),
    ws: wp.array(dtype=wp.float32),
    zs: wp.array(dtype=wp.float32),
    use_z: int,
    mode: int,
    half: float,
    pixel: float,
    inv_scale: float,
    by_column: int,
    out: wp.array4d(dtype=wp.float32),
    line_min: wp.array2d(dtype=wp.float32),
    line_max: wp.array2d(dtype=wp.float32),
):
    """One thread per (env, line of pixels): sample the line's pixels; relative mode normalises, minmax stores the line's
    extrema. A line is a column with ``by_column`` 1 (on a GPU: a warp's threads store neighbouring pixels of a row,
    coalesced) and a row with 0 (on the CPU: each thread's stores are contiguous). Every pixel gets the same value."""
    b, line = wp.tid()
    n = out.shape[3]
    x = xs[b]
    y = ys[b]
    cy = wp.cos(yaws[b])  # once per thread, not per pixel
    sy = wp.sin(yaws[b])
    w = ws[b]
    zref = float(0.0)
    if mode == 2:
        if use_z != 0:
            zref = zs[b]
        else:
            zref = terrain_height(t, w, x, y)
    across = (float(line) + 0.5) * pixel - half  # the line's offset: leftward (a column) or forward (a row)
    lo = float(1.0e30)
    hi = float(-1.0e30)
    if by_column != 0:
        for r in range(n):
            h = patch_value(t, x, y, cy, sy, w, (float(r) + 0.5) * pixel - half, across, mode, zref, inv_scale)
            out[b, 0, r, line] = h
            lo = wp.min(lo, h)
            hi = wp.max(hi, h)
    else:
        for c in range(n):
            h = patch_value(t, x, y, cy, sy, w, across, (float(c) + 0.5) * pixel - half, mode, zref, inv_scale)
            out[b, 0, line, c] = h
            lo = wp.min(lo, h)
            hi = wp.max(hi, h)
    if mode == 1:
        line_min[b, line] = lo
        line_max[b, line] = hi


@wp.func
def minmax_value(h: float, flat: bool, lo: float, k2: float):
    """A pixel's height ``h`` mapped to [-1, 1] by the patch's minimum ``lo`` and ``k2 = 2 / range``; 0 on a flat patch."""
    if flat:
        return 0.0
    return (h - lo) * k2 - 1.0


@wp.kernel
def _patch_minmax_kernel(
    line_min: wp.array2d(dtype=wp.float32),
    line_max: wp.array2d(dtype=wp.float32),
    flat_eps: float,
    by_column: int,
    out: wp.array4d(dtype=wp.float32),
):
    """One thread per (env, line): reduce the line extrema of the env's patch and map its line (a column with
    ``by_column`` 1, else a row) to [-1, 1]."""
    b, line = wp.tid()
    n = out.shape[3]
    lo = line_min[b, 0]
    hi = line_max[b, 0]
    for k in range(1, n):
        lo = wp.min(lo, line_min[b, k])
        hi = wp.max(hi, line_max[b, k])
    rng = hi - lo
    # flat: every pixel becomes 0. wp.min/max skip NaN, so a patch of NaN heights only (a NaN pose or level) has hi < lo
    # here: not flat, its pixels stay NaN
    flat = rng >= 0.0 and rng <= flat_threshold(lo, hi, flat_eps)
    k2 = float(0.0)
    if not flat:
        k2 = 2.0 / rng
    if by_column != 0:
        for r in range(n):
            out[b, 0, r, line] = minmax_value(out[b, 0, r, line], flat, lo, k2)
    else:
        for c in range(n):
            out[b, 0, line, c] = minmax_value(out[b, 0, line, c], flat, lo, k2)


def _terrain_data(terrain) -> TerrainData:
    # A TerrainSet carries its struct in ``.data``; a bare TerrainData struct is used as is.
    return terrain.data if hasattr(terrain, "data") and hasattr(terrain, "num_levels") else terrain


def _as_wp(a, name: str):
    """A wp.array view of a wp.array or torch tensor (zero copy); anything else is an error."""
    if isinstance(a, wp.array):
        return a
    try:
        import torch
    except ImportError:  # pragma: no cover
        torch = None
    if torch is not None and isinstance(a, torch.Tensor):
        return wp.from_torch(a)
    raise TypeError(f"{name} must be a wp.array or a torch.Tensor on the terrain's device, got {type(a).__name__}")


def allocate_patches(num: int, pixels: int = PATCH_PIXELS, device=None) -> wp.array:
    """A float32 output buffer of shape ``(num, 1, pixels, pixels)`` on ``device`` for :func:`cut_patches`."""
    return wp.zeros((num, 1, pixels, pixels), dtype=wp.float32, device=device)


def allocate_line_stats(num: int, pixels: int = PATCH_PIXELS, device=None) -> tuple[wp.array, wp.array]:
    """Scratch buffers ``(line_min, line_max)``, each ``(num, pixels)`` float32: the extrema of each line of a patch (its
    columns on a GPU, its rows on the CPU), for ``"minmax"`` patches."""
    return (wp.zeros((num, pixels), dtype=wp.float32, device=device), wp.zeros((num, pixels), dtype=wp.float32, device=device))


def cut_patches(
    terrain,
    x,
    y,
    yaw,
    w,
    out,
    size="v4w",
    normalisation: str = "minmax",
    z=None,
    scale: float = 1.0,
    flat_eps: float = FLAT_EPS,
    line_stats: tuple | None = None,
    by_column: bool | None = None,
):
    """Cut one heading-aligned patch per env from that env's level (the observation of the paper).

    Launches one or two kernels on the terrain's device; allocates nothing when ``line_stats`` is given
    (or the normalisation is not ``"minmax"``) and all inputs are wp.arrays. For repeated calls prefer
    :class:`PatchSampler`, which holds the buffers.

    Args:
        terrain: a :class:`vwarp.terrain.TerrainSet` or its :class:`~vwarp.terrain.TerrainData`.
        x, y: robot reference points in the world frame, shape ``(B,)`` float32, metres.
        yaw: headings, shape ``(B,)`` float32, radians (0 = +x, counter-clockwise).
        w: level weights ``i / N`` in ``[0, 1]``, shape ``(B,)`` float32.
        out: output buffer ``(B, 1, P, P)`` float32 (wp.array or torch tensor on the same device), written
            in place; ``P`` (pixels) is taken from its shape. See the module docstring for the axes.
        size: patch side ``L`` in metres, or a preset name of :data:`PATCH_SIZE`.
        normalisation: ``"minmax"``, ``"relative"`` or ``"none"`` (see the module docstring).
        z: ``(B,)`` float32 reference heights (m, e.g. the vehicle's z) for ``"relative"``; ``None`` uses the
            terrain height under ``(x, y)``.
        scale: divisor (m) of ``"relative"`` patches.
        flat_eps: height range (m) at or below which a ``"minmax"`` patch becomes zeros.
        line_stats: optional ``(line_min, line_max)`` scratch from :func:`allocate_line_stats`.
        by_column: one thread per patch column (True) or per row (False); the same patches either way. None (default):
            per column on a GPU (a warp's stores then fall on neighbouring pixels), per row on the CPU.

    Returns:
        ``out``.
    """
    if normalisation not in _MODE:
        raise ValueError(f"unknown normalisation {normalisation!r}; choose one of {NORMALISATIONS}")
    if not (scale > 0.0 and math.isfinite(scale)):
        raise ValueError(f"scale must be positive and finite, got {scale}")
    data = _terrain_data(terrain)
    device = data.flat.device
    out_t = out
    out = _as_wp(out, "out")
    xs, ys, yaws, ws = (_as_wp(a, n) for a, n in ((x, "x"), (y, "y"), (yaw, "yaw"), (w, "w")))
    if out.ndim != 4 or out.shape[1] != 1 or out.shape[2] != out.shape[3]:
        raise ValueError(f"out must have shape (B, 1, P, P), got {out.shape}")
    B, P = out.shape[0], out.shape[2]
    for a, n in ((xs, "x"), (ys, "y"), (yaws, "yaw"), (ws, "w")):
        if a.shape != (B,):
            raise ValueError(f"{n} must have shape ({B},) to match out, got {a.shape}")
    L = patch_size(size)
    mode = _MODE[normalisation]
    use_z = 0
    if z is not None:
        zs = _as_wp(z, "z")
        if zs.shape != (B,):
            raise ValueError(f"z must have shape ({B},), got {zs.shape}")
        use_z = 1
    else:
        zs = xs  # unused placeholder of the right type
    if mode == 1:
        if line_stats is None:
            line_stats = allocate_line_stats(B, P, device)
        rmin, rmax = line_stats
        if rmin.shape[0] < B or rmin.shape[1] != P or rmax.shape != rmin.shape:
            raise ValueError(f"line_stats must be two ({B}, {P}) arrays, got {rmin.shape} and {rmax.shape}")
    else:
        rmin = rmax = _dummy_stats(device)
    if B == 0:
        return out_t
    by_column = int(device.is_cuda if by_column is None else bool(by_column))
    wp.launch(
        _patch_lines_kernel,
        dim=(B, P),
        inputs=[data, xs, ys, yaws, ws, zs, use_z, mode, 0.5 * L, L / P, 1.0 / scale, by_column],
        outputs=[out, rmin, rmax],
        device=device,
    )
    if mode == 1:
        wp.launch(_patch_minmax_kernel, dim=(B, P), inputs=[rmin, rmax, float(flat_eps), by_column], outputs=[out], device=device)
    return out_t


_DUMMY: dict = {}


def _dummy_stats(device):
    key = str(device)
    if key not in _DUMMY:
        _DUMMY[key] = wp.zeros((1, 1), dtype=wp.float32, device=device)
    return _DUMMY[key]


class PatchSampler:
    """Preallocated patch cutter for ``num_envs`` robots: ``sampler(x, y, yaw, w)`` fills :attr:`out` in place.

    The kernels run on Warp's stream of the terrain's device; before torch reads :attr:`out_torch` on
    another CUDA stream, call ``wp.synchronize_device()`` (or run torch on Warp's stream via
    ``wp.stream_from_torch`` / ``torch.cuda.ExternalStream``). On the CPU launches are synchronous.

    Attributes:
        out: ``(num_envs, 1, pixels, pixels)`` float32 wp.array on the terrain's device.
        out_torch: the same memory as a torch tensor (zero copy; created on first use).
        size: patch side in metres.
    """

    def __init__(self, terrain, num_envs: int, size="v4w", normalisation: str = "minmax", scale: float = 1.0, pixels: int = PATCH_PIXELS, flat_eps: float = FLAT_EPS,
                 cpu_threads: int = 1):
        if normalisation not in _MODE:
            raise ValueError(f"unknown normalisation {normalisation!r}; choose one of {NORMALISATIONS}")
        self.terrain = terrain
        self.data = _terrain_data(terrain)
        self.device = self.data.flat.device
        self.num_envs = int(num_envs)
        self.pixels = int(pixels)
        self.size = patch_size(size)
        self.normalisation = normalisation
        self.scale = float(scale)
        self.flat_eps = float(flat_eps)
        self.out = allocate_patches(self.num_envs, self.pixels, self.device)
        self.line_stats = allocate_line_stats(self.num_envs, self.pixels, self.device) if normalisation == "minmax" else None
        self.cpu_threads = check_cpu_threads(cpu_threads)
        self.by_column: bool | None = None  # cut_patches' loop order: None per device (columns on a GPU, rows on the CPU)
        self._torch = None
        self._line_stats_torch = None
        self._launch_shards = ShardLauncher()

    @property
    def out_torch(self):
        """:attr:`out` as a torch tensor sharing its memory, shape ``(num_envs, 1, pixels, pixels)``."""
        if self._torch is None:
            self._torch = wp.to_torch(self.out)
        return self._torch

    def height_range(self):
        """Height range (max - min, m) of each env's last patch before normalisation: a ``(num_envs,)`` torch
        tensor on the device (from the line extrema for ``"minmax"``, else from :attr:`out` and the scale)."""
        if self.line_stats is not None:
            if self._line_stats_torch is None:
                self._line_stats_torch = tuple(wp.to_torch(a) for a in self.line_stats)
            lo, hi = self._line_stats_torch
            r = hi.amax(dim=1) - lo.amin(dim=1)
            return r.masked_fill(r < 0, float("nan"))  # no finite height in the patch (NaN pose or level): NaN, not -2e30
        flat = self.out_torch.flatten(1)
        return (flat.amax(dim=1) - flat.amin(dim=1)) * self.metres_per_unit()

    def metres_per_unit(self, height_range=None):
        """Metres per unit of :attr:`out`'s values: half the height range (``"minmax"``, whose patches span [-1, 1]; a
        ``(num_envs,)`` tensor, ``height_range`` if given, else :meth:`height_range`), the scale (``"relative"``) or 1."""
        if self.normalisation == "minmax":
            return 0.5 * (self.height_range() if height_range is None else height_range)
        return self.scale if self.normalisation == "relative" else 1.0

    def __call__(self, x, y, yaw, w, z=None, out=None):
        """Cut the patches of robots at ``(x, y, yaw)`` (m, m, rad; ``(num_envs,)`` each) on levels ``w``.

        Returns ``out`` (default :attr:`out`), shape ``(num_envs, 1, pixels, pixels)``. With
        ``cpu_threads > 1`` on the CPU the envs are cut in contiguous shards from as many threads
        (:mod:`vwarp.cpu_shards`; the same patches).
        """
        out = self.out if out is None else out
        if not sharding_applies(self.device, self.cpu_threads, self.num_envs):
            return self._cut(x, y, yaw, w, z, out, self.line_stats)
        args = (x, y, yaw, w, z, _as_wp(out, "out"))
        if self.line_stats is not None:
            args += self.line_stats
        if any(a is not None and a.shape[0] != self.num_envs for a in args):
            raise ValueError(f"x, y, yaw, w, z and out must all have {self.num_envs} rows (this sampler's num_envs)")
        shards = [tuple(None if a is None else a[lo:hi] for a in args) for lo, hi in shard_ranges(self.num_envs, self.cpu_threads)]

        def cut(shard):
            xs, ys, yaws, ws, zs, o, *stats = shard
            self._cut(xs, ys, yaws, ws, zs, o, tuple(stats) if stats else None)

        self._launch_shards(cut, shards)
        return out

    def _cut(self, x, y, yaw, w, z, out, line_stats):
        return cut_patches(
            self.data, x, y, yaw, w, out,
            size=self.size, normalisation=self.normalisation, z=z, scale=self.scale, flat_eps=self.flat_eps, line_stats=line_stats, by_column=self.by_column,
        )


@wp.kernel
def _random_pose_kernel(
    seed: int,
    half_x: float,
    half_y: float,
    level_lo: int,
    level_hi: int,
    num_levels: int,
    xs: wp.array(dtype=wp.float32),
    ys: wp.array(dtype=wp.float32),
    yaws: wp.array(dtype=wp.float32),
    ws: wp.array(dtype=wp.float32),
):
    """Uniform positions in ``[-half_x, half_x] x [-half_y, half_y]``, headings in ``[-pi, pi)``, levels in [lo, hi]."""
    k = wp.tid()
    st = wp.rand_init(seed, k)
    xs[k] = wp.randf(st, -half_x, half_x)
    ys[k] = wp.randf(st, -half_y, half_y)
    yaws[k] = wp.randf(st, -wp.pi, wp.pi)
    lv = wp.randi(st, level_lo, level_hi + 1)
    ws[k] = float(lv) / float(num_levels - 1)


class RandomPatchSampler:
    """Batches of patches at random poses and levels, sampled on the device (SWAE training data).

    Each call draws, per patch, a position uniform over the map shrunk by ``margin`` metres on every side,
    a heading uniform in ``[-pi, pi)`` and a level index uniform in ``levels = (lo, hi)`` (inclusive;
    default all levels of the TerrainSet, weight ``i / (num_levels - 1)``), then cuts the patches with
    :func:`cut_patches` into the preallocated :attr:`out` ``(batch, 1, pixels, pixels)``.
    The poses of the last call stay in :attr:`x`, :attr:`y`, :attr:`yaw`, :attr:`w` (``(batch,)`` wp.arrays).
    """

    def __init__(self, terrain, batch: int, size="v4w", normalisation: str = "minmax", scale: float = 1.0, pixels: int = PATCH_PIXELS, margin: float = 0.0, levels: tuple[int, int] | None = None):
        if not hasattr(terrain, "num_levels"):
            raise TypeError("terrain must be a TerrainSet (its number of levels is needed)")
        self.terrain = terrain
        self.num_levels = int(terrain.num_levels)
        lo, hi = (0, self.num_levels - 1) if levels is None else (int(levels[0]), int(levels[1]))
        if not (0 <= lo <= hi < self.num_levels):
            raise ValueError(f"levels must satisfy 0 <= lo <= hi < {self.num_levels}, got {levels}")
        self.levels = (lo, hi)
        self.half_x = 0.5 * terrain.size_x - float(margin)
        self.half_y = 0.5 * terrain.size_y - float(margin)
        if self.half_x < 0 or self.half_y < 0:
            raise ValueError(f"margin {margin} m exceeds half the map extent")
        self.sampler = PatchSampler(terrain, batch, size=size, normalisation=normalisation, scale=scale, pixels=pixels)
        dev = self.sampler.device
        self.batch = int(batch)
        self.x, self.y, self.yaw, self.w = (wp.zeros(self.batch, dtype=wp.float32, device=dev) for _ in range(4))

    @property
    def out(self) -> wp.array:
        """The patch buffer ``(batch, 1, pixels, pixels)`` float32."""
        return self.sampler.out

    def sample(self, seed: int) -> wp.array:
        """Draw new poses with Warp's RNG stream ``seed`` and cut their patches; returns :attr:`out`."""
        wp.launch(
            _random_pose_kernel,
            dim=self.batch,
            inputs=[int(seed) & 0x7FFFFFFF, self.half_x, self.half_y, self.levels[0], self.levels[1], self.num_levels],
            outputs=[self.x, self.y, self.yaw, self.w],
            device=self.sampler.device,
        )
        return self.sampler(self.x, self.y, self.yaw, self.w)


def random_patches(terrain, num: int, size="v4w", normalisation: str = "minmax", seed: int = 0, batch: int = 1024, margin: float = 0.0, levels=None, scale: float = 1.0):
    """``num`` patches at random poses and levels as one torch tensor ``(num, 1, 64, 64)`` float32 on the device.

    Generated in chunks of ``batch`` by a :class:`RandomPatchSampler`; chunk ``k`` uses RNG stream
    ``seed * 1_000_003 + k``, so the result depends only on ``seed``, ``batch`` and ``num``.
    """
    import torch

    batch = max(1, min(int(batch), int(num)))
    rs = RandomPatchSampler(terrain, batch, size=size, normalisation=normalisation, scale=scale, margin=margin, levels=levels)
    view = wp.to_torch(rs.out)
    res = torch.empty((int(num), 1, rs.sampler.pixels, rs.sampler.pixels), dtype=torch.float32, device=view.device)
    k = 0
    for start in range(0, int(num), batch):
        rs.sample(seed * 1_000_003 + k)
        m = min(batch, int(num) - start)
        wp.synchronize_device(rs.sampler.device)
        res[start : start + m].copy_(view[:m])
        k += 1
    return res


def coarse_map_warning(m, preset: str, factor: float = 4.0) -> str | None:
    """A warning when the map ``m`` (an :class:`~vwarp.terrain.ElevationMap`) is much coarser than the policy's patch
    pixels of ``preset`` (more than ``factor`` times their size), else None: the patch and the vehicle then see the
    bilinear surface between far-apart vertices, smoother than the rock testbed the SWAE encoder learnt from."""
    pixel = PATCH_SIZE[preset] / PATCH_PIXELS
    cell = max(float(m.cell_x), float(m.cell_y))
    if cell <= factor * pixel * (1.0 + 1e-9):  # round-off of a map built at exactly the limit
        return None
    return (
        f"the map's cells ({cell:.3g} m) are {cell / pixel:.3g} times the {preset} patch pixels ({pixel:.3g} m): the vehicle and its "
        "patches see the bilinear surface between them, smoother than the rock testbed the SWAE encoder was trained on "
        f"(resample the map finer, or choose the preset whose scale it has)"
    )
