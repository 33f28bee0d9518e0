"""Heading-aligned elevation patches (vwarp.env.patch) against an independent numpy/scipy reference."""

import numpy as np
import pytest
import torch
import warp as wp
from scipy.ndimage import map_coordinates

from vwarp.env.patch import (
    PATCH_PIXELS,
    PATCH_SIZE,
    PatchSampler,
    RandomPatchSampler,
    allocate_patches,
    cut_patches,
    patch_offsets,
    random_patches,
)
from vwarp.terrain import ElevationMap, TerrainSet

SX, SY = 3.1, 1.3


def _smooth_noise(rng, nx, ny, amp):
    g = rng.normal(size=(nx, ny))
    k = np.exp(-0.5 * (np.arange(-4, 5) / 1.5) ** 2)
    k /= k.sum()
    for ax in (0, 1):
        g = np.apply_along_axis(lambda v: np.convolve(v, k, mode="same"), ax, g)
    return (amp * g / np.abs(g).max()).astype(np.float32)


@pytest.fixture(scope="module")
def bumpy():
    """Non-square map with different cell sizes along x and y, a tilted plane as I_0 and noise as I_N."""
    rng = np.random.default_rng(7)
    nx, ny = 47, 23
    xs = np.linspace(-SX / 2, SX / 2, nx)
    ys = np.linspace(-SY / 2, SY / 2, ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    flat = ElevationMap((0.05 * gx - 0.1 * gy + 0.2).astype(np.float32), SX, SY)
    rugged = ElevationMap(_smooth_noise(rng, nx, ny, 0.4) + 0.3, SX, SY)
    return TerrainSet.from_maps(flat, rugged, num_levels=11, device="cpu")


def _ref_patch(ts, x, y, yaw, w, size, pixels=PATCH_PIXELS, norm="none", z=None, scale=1.0):
    """Reference: rotate pixel-centre offsets into the world, bilinear with scipy (edge-clamped), normalise."""
    h = (1.0 - w) * ts.flat_map.heights.astype(np.float64) + w * ts.rugged_map.heights.astype(np.float64)
    nx, ny = h.shape
    d = size / pixels
    off = -size / 2 + d / 2 + d * np.arange(pixels)
    fwd, left = np.meshgrid(off, off, indexing="ij")  # row = forward offset, column = leftward offset
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    pts = R @ np.stack([fwd.ravel(), left.ravel()]) + np.array([[x], [y]])
    fi = np.clip((pts[0] + ts.size_x / 2) * (nx - 1) / ts.size_x, 0, nx - 1)
    fj = np.clip((pts[1] + ts.size_y / 2) * (ny - 1) / ts.size_y, 0, ny - 1)
    p = map_coordinates(h, [fi, fj], order=1, mode="nearest").reshape(pixels, pixels)
    if norm == "minmax":
        lo, hi = p.min(), p.max()
        return np.zeros_like(p) if hi - lo <= 1e-5 else 2 * (p - lo) / (hi - lo) - 1
    if norm == "relative":
        if z is None:
            fi0 = np.clip((x + ts.size_x / 2) * (nx - 1) / ts.size_x, 0, nx - 1)
            fj0 = np.clip((y + ts.size_y / 2) * (ny - 1) / ts.size_y, 0, ny - 1)
            z = map_coordinates(h, [[fi0], [fj0]], order=1, mode="nearest")[0]
        return (p - z) / scale
    return p


def _poses(rng, n, ts):
    # Mostly inside the map, some beyond the edge (clamped skirt), arbitrary headings and continuous levels.
    x = rng.uniform(-0.7 * ts.size_x, 0.7 * ts.size_x, n).astype(np.float32)
    y = rng.uniform(-0.7 * ts.size_y, 0.7 * ts.size_y, n).astype(np.float32)
    yaw = rng.uniform(-2 * np.pi, 2 * np.pi, n).astype(np.float32)
    w = rng.uniform(0.0, 1.0, n).astype(np.float32)
    w[0] = 1.0
    return x, y, yaw, w


def _wp(a):
    return wp.array(np.asarray(a, dtype=np.float32), dtype=wp.float32, device="cpu")


@pytest.mark.parametrize("norm", ["none", "minmax", "relative"])
@pytest.mark.parametrize("size,pixels", [(1.28, 64), (0.9, 32)])
@pytest.mark.parametrize("by_column", [False, True])  # a thread per row (the CPU's default) or per column (the GPU's)
def test_patch_matches_numpy_reference(bumpy, rng, norm, size, pixels, by_column):
    n = 12
    x, y, yaw, w = _poses(rng, n, bumpy)
    z = rng.uniform(0.0, 0.6, n).astype(np.float32)
    use_z = norm == "relative" and pixels == 64  # the other relative case takes z from the terrain
    scale = 0.25 if norm == "relative" else 1.0
    out = allocate_patches(n, pixels, "cpu")
    cut_patches(bumpy, _wp(x), _wp(y), _wp(yaw), _wp(w), out, size=size, normalisation=norm, z=_wp(z) if use_z else None, scale=scale, by_column=by_column)
    got = out.numpy()
    other = allocate_patches(n, pixels, "cpu")  # the other loop order gives the same patches, bit for bit
    cut_patches(bumpy, _wp(x), _wp(y), _wp(yaw), _wp(w), other, size=size, normalisation=norm, z=_wp(z) if use_z else None, scale=scale, by_column=not by_column)
    assert np.array_equal(other.numpy(), got)
    assert got.shape == (n, 1, pixels, pixels) and got.dtype == np.float32
    for k in range(n):
        ref = _ref_patch(bumpy, float(x[k]), float(y[k]), float(yaw[k]), float(w[k]), size, pixels, norm, float(z[k]) if use_z else None, scale)
        tol = 2e-4 if norm == "minmax" else 2e-5 / scale
        np.testing.assert_allclose(got[k, 0], ref, atol=tol, err_msg=f"pose {k}: {x[k]}, {y[k]}, {yaw[k]}, w={w[k]}")
    if norm == "minmax":
        assert np.allclose(got.min(axis=(1, 2, 3)), -1) and np.allclose(got.max(axis=(1, 2, 3)), 1)


def test_patch_preset_sizes():
    assert PATCH_SIZE["hmmwv"] == pytest.approx(13.44)  # 64 px of 0.21 m, the original's crop
    assert PATCH_SIZE["v4w"] == pytest.approx(1.28) and PATCH_SIZE["v4w"] < SY
    off = patch_offsets("v4w")
    assert off.shape == (64,) and off[0] == pytest.approx(-0.63) and off[-1] == pytest.approx(0.63)
    assert off[32] - off[31] == pytest.approx(0.02) and off[31] == pytest.approx(-0.01)


def _flat_set(height, nx=30, ny=20):
    m = ElevationMap(np.full((nx, ny), height, np.float32), SX, SY)
    return TerrainSet.from_maps(ElevationMap(np.zeros((nx, ny), np.float32), SX, SY), m, num_levels=5, device="cpu")


@pytest.mark.parametrize("height,w", [(0.0, 1.0), (0.37, 0.0), (7.0, 1.0), (3.3, 0.5)])
def test_flat_patch_is_zeros(rng, height, w):
    ts = _flat_set(height)
    n = 6
    x, y, yaw, _ = _poses(rng, n, ts)
    out = allocate_patches(n, device="cpu")
    out.fill_(123.0)
    for by_column in (False, True):
        out.fill_(123.0)
        cut_patches(ts, _wp(x), _wp(y), _wp(yaw), _wp(np.full(n, w)), out, size="v4w", normalisation="minmax", by_column=by_column)
        got = out.numpy()
        assert np.all(np.isfinite(got)) and np.all(got == 0.0)
    # relative: a constant surface seen from its own height is 0, from 0.1 m above it is -0.1 / scale
    cut_patches(ts, _wp(x), _wp(y), _wp(yaw), _wp(np.full(n, w)), out, size="v4w", normalisation="relative", z=_wp(np.full(n, height * w + 0.1)), scale=0.5)
    np.testing.assert_allclose(out.numpy(), -0.2, atol=1e-5)


@pytest.mark.parametrize("by_column", [False, True])
def test_nan_pose_gives_nan_patch_and_range(bumpy, rng, by_column):
    """A NaN level weight (or pose) gives a NaN patch and a NaN height range, not a flat patch of zeros that would hide
    it from a NaN check (wp.min/max skip NaN, so such a patch's extrema stay at their start values)."""
    x, y, yaw, w = _poses(rng, 3, bumpy)
    w[1] = np.nan
    s = PatchSampler(bumpy, 3, size="v4w", normalisation="minmax")
    s.by_column = by_column
    s(_wp(x), _wp(y), _wp(yaw), _wp(w))
    got, rngs = s.out.numpy(), s.height_range().numpy()
    assert np.isnan(got[1]).all() and np.isnan(rngs[1])
    assert np.isfinite(got[[0, 2]]).all() and np.isfinite(rngs[[0, 2]]).all() and (rngs[[0, 2]] > 0).all()


def _rock_set(cx, cy, nx=321, ny=321, half=4.0, radius=0.08):
    xs = np.linspace(-half, half, nx)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    h = 0.2 * np.exp(-((gx - cx) ** 2 + (gy - cy) ** 2) / (2 * radius**2))
    return TerrainSet.from_maps(ElevationMap(np.zeros((nx, ny), np.float32), 2 * half, 2 * half), ElevationMap(h.astype(np.float32), 2 * half, 2 * half), num_levels=2, device="cpu")


def _peak(ts, x, y, yaw, size=1.28):
    out = allocate_patches(1, device="cpu")
    cut_patches(ts, _wp([x]), _wp([y]), _wp([yaw]), _wp([1.0]), out, size=size, normalisation="minmax")
    p = out.numpy()[0, 0]
    return np.unravel_index(np.argmax(p), p.shape), p


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_rock_ahead_is_in_front_half(yaw):
    x0, y0, d = 0.4, -0.3, 0.3
    ts = _rock_set(x0 + d * np.cos(yaw), y0 + d * np.sin(yaw))
    (r, c), p = _peak(ts, x0, y0, yaw)
    # 0.3 m ahead at 2 cm pixels: row 32 + 15 - 0.5 = 46.5, centred between columns 31 and 32
    assert r >= PATCH_PIXELS // 2 and abs(r - 46.5) <= 1.0 and abs(c - 31.5) <= 1.0
    assert p[PATCH_PIXELS // 2 :].max() == 1.0 and p[: PATCH_PIXELS // 2].max() < -0.9


def test_yaw_90_rotates_patch():
    yaw = np.pi / 2  # facing +y: ahead is +y, the robot's left is -x, its right is +x
    (r, c), _ = _peak(_rock_set(0.0, 0.3), 0.0, 0.0, yaw)
    assert abs(r - 46.5) <= 1.0 and abs(c - 31.5) <= 1.0  # ahead
    (r, c), _ = _peak(_rock_set(0.3, 0.0), 0.0, 0.0, yaw)
    assert abs(r - 31.5) <= 1.0 and abs(c - 16.5) <= 1.0  # to the right: low columns
    (r, c), _ = _peak(_rock_set(-0.3, 0.0), 0.0, 0.0, yaw)
    assert abs(r - 31.5) <= 1.0 and abs(c - 46.5) <= 1.0  # to the left: high columns
    (r, c), _ = _peak(_rock_set(0.0, -0.3), 0.0, 0.0, yaw)
    assert abs(r - 16.5) <= 1.0 and abs(c - 31.5) <= 1.0  # behind: low rows


def test_sampler_reuses_buffers_and_accepts_torch(bumpy, rng):
    n = 5
    s = PatchSampler(bumpy, n, size="v4w")
    x, y, yaw, w = (_wp(a) for a in _poses(rng, n, bumpy))
    a = s(x, y, yaw, w)
    ptr = s.out.ptr
    b = s(x, y, yaw, w)
    assert a is s.out and b is s.out and s.out.ptr == ptr
    t = torch.zeros((n, 1, 64, 64))
    s(x, y, yaw, w, out=t)
    assert torch.equal(t, s.out_torch) and s.out_torch.data_ptr() == ptr
    with pytest.raises(ValueError):
        cut_patches(bumpy, x, y, yaw, w, allocate_patches(n + 1, device="cpu"))
    with pytest.raises(ValueError):
        cut_patches(bumpy, x, y, yaw, w, s.out, normalisation="sobel")


@pytest.mark.parametrize("norm", ["minmax", "relative"])
def test_sampler_cpu_shards_give_the_same_patches(bumpy, rng, norm):
    """Patches cut in env shards from several threads (``cpu_threads``) equal one launch's bit for bit."""
    n = 7
    x, y, yaw, w = (torch.from_numpy(a) for a in _poses(rng, n, bumpy))
    z = torch.from_numpy(rng.uniform(0.0, 0.5, n).astype(np.float32)) if norm == "relative" else None
    one = PatchSampler(bumpy, n, size="v4w", normalisation=norm)
    three = PatchSampler(bumpy, n, size="v4w", normalisation=norm, cpu_threads=3)
    for _ in range(2):  # the first call runs the shards in turn (module load), the second from threads
        one(x, y, yaw, w, z=z)
        three(x, y, yaw, w, z=z)
        assert torch.equal(one.out_torch, three.out_torch)
        assert torch.equal(one.height_range(), three.height_range())
    assert float(one.out_torch.abs().max()) > 0.1
    with pytest.raises(ValueError, match="rows"):
        three(x[:5], y[:5], yaw[:5], w[:5])


def test_random_patches(bumpy):
    rs = RandomPatchSampler(bumpy, 256, size="v4w", levels=(2, 9))
    p = wp.to_torch(rs.sample(5)).clone()
    x, y, yaw, w = rs.x.numpy(), rs.y.numpy(), rs.yaw.numpy(), rs.w.numpy()
    assert np.all(np.abs(x) <= SX / 2) and np.all(np.abs(y) <= SY / 2) and np.all(np.abs(yaw) <= np.pi)
    assert x.std() > 0.6 and y.std() > 0.25 and yaw.std() > 1.5  # spread over the map and all headings
    lv = w * (bumpy.num_levels - 1)
    np.testing.assert_allclose(lv, np.round(lv), atol=1e-5)
    assert set(np.round(lv).astype(int)) == set(range(2, 10))
    assert p.shape == (256, 1, 64, 64) and p.min() >= -1 and p.max() <= 1
    # the stored poses reproduce the patches
    out = allocate_patches(256, device="cpu")
    cut_patches(bumpy, rs.x, rs.y, rs.yaw, rs.w, out, size="v4w")
    assert torch.equal(wp.to_torch(out), p)
    assert torch.equal(wp.to_torch(rs.sample(5)), p) and not torch.equal(wp.to_torch(rs.sample(6)), p)
    # the convenience function: deterministic per seed, chunked
    a = random_patches(bumpy, 300, size=0.8, seed=3, batch=128)
    b = random_patches(bumpy, 300, size=0.8, seed=3, batch=128)
    assert a.shape == (300, 1, 64, 64) and torch.equal(a, b)
    assert not torch.equal(a[:128], a[128:256])


def test_coarse_map_warning_compares_cells_with_patch_pixels():
    from vwarp.env.patch import PATCH_PIXELS, PATCH_SIZE, coarse_map_warning
    from vwarp.terrain import flat

    pixel = PATCH_SIZE["hmmwv"] / PATCH_PIXELS  # 0.21 m
    assert coarse_map_warning(flat(31.5, 31.5, 151, 151), "hmmwv") is None  # the testbed's own 0.21 m cells
    fine_enough = flat(100 * 4 * pixel, 10 * 4 * pixel, 101, 11)  # cells exactly 4 pixels: still accepted
    assert coarse_map_warning(fine_enough, "hmmwv") is None
    dem = flat(300.0, 300.0, 11, 11)  # a 30 m DEM
    msg = coarse_map_warning(dem, "hmmwv")
    assert msg is not None and "30 m" in msg and f"{30 / pixel:.0f} times" in msg
    assert coarse_map_warning(flat(31.5, 31.5, 151, 151), "v4w") is not None  # 0.21 m cells against 2 cm pixels
