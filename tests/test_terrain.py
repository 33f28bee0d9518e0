"""Terrain: generators, Eq. 1 level sets on the device vs the numpy reference, gradients, file I/O, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from PIL import Image
from scipy import ndimage, stats

from vwarp.terrain import (
    ROCK_PRESETS,
    ElevationMap,
    TerrainSet,
    flat,
    flat_like,
    load_map,
    named_terrain,
    plane,
    reference,
    rock_testbed,
    save_map,
)
from vwarp.terrain.device import TerrainData, sample_height_kernel, terrain_upper_bound

# ----------------------------------------------------------------------------------------------------
# helpers


def sample(ts: TerrainSet, w, x, y):
    """Run sample_height_kernel; returns numpy (h, n, mu)."""
    x, y, w = np.broadcast_arrays(np.asarray(x, np.float32), np.asarray(y, np.float32), np.asarray(w, np.float32))
    n = x.size
    dev = ts.device
    out_h = wp.zeros(n, dtype=wp.float32, device=dev)
    out_n = wp.zeros(n, dtype=wp.vec3, device=dev)
    out_mu = wp.zeros(n, dtype=wp.float32, device=dev)
    wp.launch(
        sample_height_kernel,
        dim=n,
        inputs=[ts.data, wp.array(w.ravel(), dtype=wp.float32, device=dev), wp.array(x.ravel(), dtype=wp.float32, device=dev), wp.array(y.ravel(), dtype=wp.float32, device=dev)],
        outputs=[out_h, out_n, out_mu],
        device=dev,
    )
    return out_h.numpy(), out_n.numpy(), out_mu.numpy()


def random_map(rng, nx, ny, size_x, size_y, scale=0.3, offset=0.0) -> ElevationMap:
    return ElevationMap((offset + scale * rng.standard_normal((nx, ny))).astype(np.float32), size_x, size_y)


def points(rng, size_x, size_y, n, spill=1.3):
    """Random float32 points over ``spill`` times the map extent (so some lie outside)."""
    x = rng.uniform(-spill * size_x / 2, spill * size_x / 2, n).astype(np.float32)
    y = rng.uniform(-spill * size_y / 2, spill * size_y / 2, n).astype(np.float32)
    return x, y


def away_from_grid_lines(m: ElevationMap, x, y, tol=1e-3):
    """Mask of points not within ``tol`` cells of a grid line (gradient is discontinuous there)."""
    fi = (x.astype(np.float64) + m.size_x / 2) / m.cell_x
    fj = (y.astype(np.float64) + m.size_y / 2) / m.cell_y
    return (np.abs(fi - np.rint(fi)) > tol) & (np.abs(fj - np.rint(fj)) > tol)


def slopes(m: ElevationMap):
    gx, gy = np.gradient(m.heights.astype(np.float64), m.cell_x, m.cell_y)
    return gx, gy


def roughness_stats(m: ElevationMap):
    """(excess kurtosis of the slope components, 99th percentile / median of the slope magnitude)."""
    gx, gy = slopes(m)
    s = np.hypot(gx, gy)
    return float(stats.kurtosis(np.concatenate([gx.ravel(), gy.ravel()]))), float(np.percentile(s, 99) / max(np.median(s), 1e-12))


# ----------------------------------------------------------------------------------------------------
# generators


@pytest.mark.parametrize("preset", sorted(ROCK_PRESETS))
def test_rock_testbed_deterministic_per_seed(preset):
    a = rock_testbed(preset, seed=7)
    b = rock_testbed(preset, seed=7)
    c = rock_testbed(preset, seed=8)
    assert a.heights.tobytes() == b.heights.tobytes()
    assert (a.size_x, a.size_y) == (b.size_x, b.size_y)
    assert a.shape == c.shape
    # A different seed gives a different map, not a near-copy.
    assert np.mean(a.heights != c.heights) > 0.5
    assert np.abs(a.heights - c.heights).max() > 0.1 * ROCK_PRESETS[preset].max_height


def test_named_terrain_deterministic_and_test_is_rougher(device):
    from vwarp.terrain.named import NAMED_TERRAINS, amplitude_of

    for preset in ("v4w", "hmmwv"):
        a = named_terrain("train", preset, device=device)
        b = named_terrain("train", preset, device=device)
        t = named_terrain("test", preset, device=device)
        assert a.rugged_map.heights.tobytes() == b.rugged_map.heights.tobytes()
        assert not np.array_equal(a.rugged_map.heights, t.rugged_map.heights)
        assert np.all(a.flat_map.heights == 0.0)
        assert a.num_levels == 100 and t.num_levels == 10
        amp = amplitude_of(NAMED_TERRAINS["test"], preset)
        assert t.rugged_map.heights.max() == pytest.approx(amp * ROCK_PRESETS[preset].max_height, rel=1e-6)
        # the test map is a denser rock field: more of its area is rock, and its slopes are steeper
        # relative to its height
        def coverage_and_rel_slope(m):
            h = m.heights
            gx, gy = np.gradient(h, m.size_x / (h.shape[0] - 1), m.size_y / (h.shape[1] - 1))
            return np.mean(h > 0.2 * h.max()), np.mean(np.hypot(gx, gy)) / h.max()

        (ca, sa), (ct, st) = coverage_and_rel_slope(a.rugged_map), coverage_and_rel_slope(t.rugged_map)
        assert ct > ca + 0.02 and st > sa * 1.05, (preset, ca, ct, sa, st)


@pytest.mark.parametrize("preset", sorted(ROCK_PRESETS))
def test_rock_map_statistics(preset):
    p = ROCK_PRESETS[preset]
    m = rock_testbed(preset, seed=0)
    h = m.heights
    assert m.shape == (p.nx, p.ny) and (m.size_x, m.size_y) == (p.size_x, p.size_y)
    # Height within the preset's bound, reaching it (the map is scaled to max_height), ground at 0.
    assert h.max() <= p.max_height * (1 + 1e-6)
    assert h.max() >= p.max_height * (1 - 1e-6)
    assert h.min() >= 0.0
    # A real share of the ground is covered by rock.
    assert np.mean(h > 0.02 * p.max_height) > 0.5
    # Steep flanks: a share of cells steeper than 45 degrees.
    gx, gy = slopes(m)
    assert np.mean(np.hypot(gx, gy) > 1.0) > 0.05
    # Not smooth noise: heavy-tailed slopes (flat tops and bare ground plus steep flanks).
    kurt, tail = roughness_stats(m)
    assert kurt > 3.0
    assert tail > 5.0


@pytest.mark.parametrize("preset", sorted(ROCK_PRESETS))
def test_smooth_noise_fails_the_roughness_criteria(preset, rng):
    """Negative control: the 'not smooth noise' criteria of test_rock_map_statistics do reject smooth noise."""
    p = ROCK_PRESETS[preset]
    m = rock_testbed(preset, seed=0)
    noise = ndimage.gaussian_filter(rng.standard_normal(m.shape), sigma=0.25 * p.rock_size / m.cell_x)
    noise = (noise - noise.min()) / (noise.max() - noise.min()) * p.max_height
    kurt, tail = roughness_stats(ElevationMap(noise.astype(np.float32), m.size_x, m.size_y))
    assert kurt < 3.0
    assert tail < 5.0


@pytest.mark.parametrize("preset", sorted(ROCK_PRESETS))
def test_rocks_stack(preset):
    """Stacks rise higher than any single rock can.

    With ``rock_size_spread=0`` and no boulders every rock has diameter ``rock_size`` and (by the
    generator's construction) a height of at most 0.75 * rock_size above what it rests on. A ground plane at
    ``base_height=1`` (which only shifts the unscaled map) reveals the final scale factor: bare ground
    ends at ``1 * scale``. If the map had no bare ground this underestimates rock heights, so the test
    stays conservative.
    """
    p = ROCK_PRESETS[preset]
    m = rock_testbed(preset, seed=0, base_height=1.0, rock_size_spread=0.0, boulder_fraction=0.0)
    h = m.heights.astype(np.float64)
    scale = h.min() / 1.0
    above_ground = (h - h.min()) / scale
    single = 0.75 * max(p.rock_size, 3.0 * min(m.cell_x, m.cell_y))
    assert above_ground.max() > 1.5 * single
    assert np.mean(above_ground > single) > 0.01


def test_flat_and_plane():
    f = flat(2.0, 1.0, 5, 3, height=0.25)
    assert f.shape == (5, 3) and np.all(f.heights == np.float32(0.25))
    g = flat_like(rock_testbed("v4w", seed=0, nx=20, ny=10), height=-1.0)
    assert g.shape == (20, 10) and (g.size_x, g.size_y) == (3.1, 1.3) and np.all(g.heights == -1.0)
    p = plane(2.0, 1.0, 5, 3, slope_x=0.5, slope_y=-2.0, z0=1.0)
    xs, ys = p.grid()
    np.testing.assert_allclose(p.heights, 1.0 + 0.5 * xs[:, None] - 2.0 * ys[None, :], atol=1e-6)
    with pytest.raises(ValueError, match="2 x 2"):
        flat(1.0, 1.0, 1, 5)
    with pytest.raises(TypeError, match="nx must be an integer"):
        flat(1.0, 1.0, 2.5, 5)
    with pytest.raises(ValueError, match="bound_cells must be a positive integer"):  # was a ZeroDivisionError
        TerrainSet(f, f, 2, 0.9, 0.01, "cpu", False, bound_cells=0)
    # the rock recipe's parameters are checked by name (they were numpy or division errors deep inside)
    for kw, error, says in ((dict(rock_size_spread=-0.1), ValueError, "rock_size_spread must lie in"), (dict(margin=3), ValueError, "margin must lie in"),
                            (dict(flank_exponent=0), ValueError, "flank_exponent must be positive"), (dict(nx=32.5), TypeError, "nx must be an integer"),
                            (dict(max_height=float("inf")), ValueError, "max_height must be a finite number"), (dict(settle=float("nan")), ValueError, "settle must be")):
        with pytest.raises(error, match=says):
            rock_testbed("v4w", **kw)


# ----------------------------------------------------------------------------------------------------
# Eq. 1 and bilinear interpolation on the device vs the numpy reference


@pytest.fixture
def level_set(device, rng):
    """A small level set whose flat map is not zero (so Eq. 1 is tested with two non-trivial maps)."""
    rugged = rock_testbed("v4w", seed=3, nx=33, ny=15)
    base = plane(rugged.size_x, rugged.size_y, *rugged.shape, slope_x=0.05, slope_y=-0.1, z0=0.02)
    base = ElevationMap(base.heights + 0.01 * rng.standard_normal(base.shape).astype(np.float32), base.size_x, base.size_y)
    return TerrainSet.from_maps(base, rugged, num_levels=11, device=device)


def test_eq1_endpoints_and_linearity(level_set, rng):
    ts = level_set
    f, r, N = ts.flat_map, ts.rugged_map, ts.num_levels - 1
    x, y = points(rng, ts.size_x, ts.size_y, 400)
    h0 = sample(ts, ts.level_weight(0), x, y)[0]
    hN = sample(ts, ts.level_weight(N), x, y)[0]
    assert ts.level_weight(0) == 0.0 and ts.level_weight(N) == 1.0
    # i = 0 is the flat map, i = N the rugged one (each vs the reference of that map alone).
    np.testing.assert_allclose(h0, reference.height(f, f, 0.0, x, y), atol=2e-6)
    np.testing.assert_allclose(hN, reference.height(r, r, 1.0, x, y), atol=2e-6)
    assert np.abs(h0 - hN).max() > 0.1  # the two ends differ, so the checks above are not vacuous
    # In between: per-point random levels, linear in the weight.
    levels = rng.integers(0, N + 1, x.size)
    w = ts.level_weight(levels)
    h, n, _ = sample(ts, w, x, y)
    np.testing.assert_allclose(h, reference.height(f, r, w, x, y), atol=2e-6)
    np.testing.assert_allclose(h, (1 - w) * h0 + w * hN, atol=2e-6)
    # Normals (and so the gradient) agree with the reference away from the kinks on grid lines.
    ok = away_from_grid_lines(f, x, y)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(n[ok], reference.normal(f, r, w, x, y)[ok], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)


def test_level_map_matches_device_at_vertices(level_set):
    ts = level_set
    xs, ys = ts.flat_map.grid()
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    for level in (0, 4, ts.num_levels - 1):
        h = sample(ts, ts.level_weight(level), gx.ravel(), gy.ravel())[0]
        np.testing.assert_allclose(h.reshape(gx.shape), ts.level_map(level).heights, atol=2e-6)


def test_reference_is_bilinear_on_vertices():
    """The reference itself: exact at vertices, midpoint = mean of the 4 corners, clamped outside."""
    h = np.arange(12, dtype=np.float32).reshape(4, 3) ** 2
    m = ElevationMap(h, 3.0, 1.0)  # vertices at x = -1.5, -0.5, 0.5, 1.5 and y = -0.5, 0, 0.5
    np.testing.assert_allclose(reference.height(m, m, 1.0, -0.5, 0.0), h[1, 1])
    np.testing.assert_allclose(reference.height(m, m, 1.0, 0.0, 0.25), h[1:3, 1:3].mean())
    np.testing.assert_allclose(reference.height(m, m, 1.0, 9.0, -9.0), h[3, 0])
    np.testing.assert_allclose(reference.height(m, m, 1.0, -0.25, 7.0), 0.75 * h[1, 2] + 0.25 * h[2, 2])
    _, gx, gy = reference.height_grad(m, m, 1.0, np.array([0.25, 2.0]), np.array([0.1, 0.1]))
    np.testing.assert_allclose(gx[0], (0.8 * (h[2, 1] - h[1, 1]) + 0.2 * (h[2, 2] - h[1, 2])) / 1.0)
    assert gx[1] == 0.0 and gy[1] != 0.0


@pytest.mark.parametrize("slopes_xy", [(0.3, -0.5), (-1.2, 0.8)])
def test_plane_is_exact_and_clamped(device, rng, slopes_xy):
    a, b = slopes_xy
    sx, sy, z0 = 2.0, 1.2, 0.2
    pl = plane(sx, sy, 9, 7, slope_x=a, slope_y=b, z0=z0)
    ts = TerrainSet.from_maps(flat_like(pl), pl, num_levels=3, device=device)
    x, y = points(rng, sx, sy, 500, spill=1.6)
    h, n, _ = sample(ts, 1.0, x, y)
    xc, yc = np.clip(x, -sx / 2, sx / 2), np.clip(y, -sy / 2, sy / 2)
    np.testing.assert_allclose(h, z0 + a * xc + b * yc, atol=5e-6)
    inside_x, inside_y = np.abs(x) < sx / 2, np.abs(y) < sy / 2
    inside = inside_x & inside_y
    assert inside.mean() > 0.3 and (~inside_x).sum() > 20 and (~inside_y).sum() > 20
    # Normal: normalize(-a, -b, 1) inside; a slope component vanishes where that coordinate is clamped.
    expect = np.stack([np.where(inside_x, -a, 0.0), np.where(inside_y, -b, 0.0), np.ones_like(h)], axis=1)
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    np.testing.assert_allclose(n, expect, atol=2e-6)
    np.testing.assert_allclose(n[inside], np.broadcast_to(np.array([-a, -b, 1.0]) / np.sqrt(a * a + b * b + 1), (inside.sum(), 3)), atol=2e-6)
    # Level weight 0.5 halves the plane (flat base is zero).
    h_half = sample(ts, 0.5, x, y)[0]
    np.testing.assert_allclose(h_half, 0.5 * (z0 + a * xc + b * yc), atol=5e-6)


def test_friction_uniform_default(device, rng):
    m = rock_testbed("v4w", seed=0, nx=12, ny=6)
    ts = TerrainSet.from_maps(flat_like(m), m, num_levels=2, device=device)
    x, y = points(rng, m.size_x, m.size_y, 200, spill=2.0)
    mu = sample(ts, 1.0, x, y)[2]
    np.testing.assert_allclose(mu, 0.9, atol=1e-7)
    np.testing.assert_allclose(reference.friction(0.9, m.size_x, m.size_y, x, y), 0.9)


def test_friction_map_vs_reference(device, rng):
    m = rock_testbed("v4w", seed=0, nx=12, ny=6)
    fr = rng.uniform(0.3, 1.0, size=(7, 4)).astype(np.float32)  # its own grid, coarser than the height grid
    ts = TerrainSet.from_maps(flat_like(m), m, num_levels=2, device=device, friction=fr)
    x, y = points(rng, m.size_x, m.size_y, 500, spill=1.4)
    mu = sample(ts, 0.3, x, y)[2]
    ref = reference.friction(fr, m.size_x, m.size_y, x, y)
    np.testing.assert_allclose(mu, ref, atol=1e-6)
    assert ref.std() > 0.05
    # Corners of the map (and beyond them) carry the corner coefficients.
    mu_c = sample(ts, 0.0, [-5.0, 5.0, -5.0, 5.0], [-5.0, -5.0, 5.0, 5.0])[2]
    np.testing.assert_allclose(mu_c, [fr[0, 0], fr[-1, 0], fr[0, -1], fr[-1, -1]], atol=1e-7)


# ----------------------------------------------------------------------------------------------------
# gradients through wp.Tape


def _tape_height(ts: TerrainSet, w, x, y, seed: str = "height"):
    """Heights at the points and the tape's gradients of their sum (of the friction coefficients' sum with
    ``seed="friction"``) with respect to the level weights and the coordinates; the terrain's own gradients land in
    ``ts``'s arrays."""
    dev = ts.device
    n = x.size
    W = wp.array(w.astype(np.float32), dtype=wp.float32, device=dev, requires_grad=True)
    X = wp.array(x, dtype=wp.float32, device=dev, requires_grad=True)
    Y = wp.array(y, dtype=wp.float32, device=dev, requires_grad=True)
    H = wp.zeros(n, dtype=wp.float32, device=dev, requires_grad=True)
    Nn = wp.zeros(n, dtype=wp.vec3, device=dev, requires_grad=True)
    M = wp.zeros(n, dtype=wp.float32, device=dev, requires_grad=True)
    tape = wp.Tape()
    with tape:
        wp.launch(sample_height_kernel, dim=n, inputs=[ts.data, W, X, Y], outputs=[H, Nn, M], device=dev)
    tape.backward(grads={{"height": H, "friction": M}[seed]: wp.ones(n, dtype=wp.float32, device=dev)})
    return H.numpy(), W.grad.numpy(), X.grad.numpy(), Y.grad.numpy()


def test_tape_gradient_wrt_level_weight(device, rng):
    f = random_map(rng, 6, 5, 1.5, 1.0, offset=0.1)
    r = random_map(rng, 6, 5, 1.5, 1.0, offset=0.4)
    ts = TerrainSet.from_maps(f, r, num_levels=4, device=device, requires_grad=True)
    x, y = points(rng, 1.5, 1.0, 64)
    w = rng.uniform(0.0, 1.0, x.size)
    h, dw, dx, dy = _tape_height(ts, w, x, y)
    np.testing.assert_allclose(dw, reference.height(r, r, 1.0, x, y) - reference.height(f, f, 0.0, x, y), atol=2e-6)
    # Finite difference of the device result (h is linear in w, so a large step is exact up to round-off).
    eps = 0.25
    hp = sample(ts, w + eps, x, y)[0]
    hm = sample(ts, w - eps, x, y)[0]
    np.testing.assert_allclose(dw, (hp - hm) / (2 * eps), atol=1e-5)
    # The spatial gradient matches the reference (away from the kinks on grid lines).
    _, gx, gy = reference.height_grad(f, r, w, x, y)
    ok = away_from_grid_lines(f, x, y)
    np.testing.assert_allclose(dx[ok], gx[ok], atol=1e-4)
    np.testing.assert_allclose(dy[ok], gy[ok], atol=1e-4)


def test_tape_gradient_wrt_base_heights(device, rng):
    nx, ny, sx, sy = 5, 4, 2.0, 1.5
    f = random_map(rng, nx, ny, sx, sy)
    r = random_map(rng, nx, ny, sx, sy, offset=0.5)
    ts = TerrainSet.from_maps(f, r, num_levels=5, device=device, requires_grad=True)
    x, y = points(rng, sx, sy, 16, spill=1.2)
    w = rng.uniform(0.0, 1.0, x.size)
    _tape_height(ts, w, x, y)
    g_flat, g_rugged = ts.flat.grad.numpy(), ts.rugged.grad.numpy()
    # Expected: the bilinear weight of each vertex, from the reference evaluated on one-hot maps.
    exp_flat = np.zeros((nx, ny))
    exp_rugged = np.zeros((nx, ny))
    for i in range(nx):
        for j in range(ny):
            e = np.zeros((nx, ny), np.float32)
            e[i, j] = 1.0
            one_hot = ElevationMap(e, sx, sy)
            wt = reference.height(one_hot, one_hot, 0.0, x, y)
            exp_flat[i, j] = np.sum((1.0 - w) * wt)
            exp_rugged[i, j] = np.sum(w * wt)
    np.testing.assert_allclose(g_flat, exp_flat, atol=1e-5)
    np.testing.assert_allclose(g_rugged, exp_rugged, atol=1e-5)
    assert np.count_nonzero(exp_flat) >= 4
    # Finite differences on the device for a few vertices of each base map (h is linear in them).
    eps = 0.1
    base = sample(ts, w, x, y)[0].sum()
    for which, grad in (("flat", g_flat), ("rugged", g_rugged)):
        for i, j in [(0, 0), (2, 1), (nx - 1, ny - 1), tuple(np.unravel_index(np.argmax(grad), grad.shape))]:
            hf = f.heights.copy()
            hr = r.heights.copy()
            (hf if which == "flat" else hr)[i, j] += eps
            ts2 = TerrainSet.from_maps(ElevationMap(hf, sx, sy), ElevationMap(hr, sx, sy), num_levels=5, device=device)
            fd = (sample(ts2, w, x, y)[0].sum() - base) / eps
            assert fd == pytest.approx(grad[i, j], abs=2e-4), (which, i, j)


def test_zero_flat_map_is_skipped_bit_identically(device, rng):
    """A zero flat map (the named terrains') is not read: the same heights, normals and friction to the bit
    as reading it; a non-zero one, or one whose heights need gradients, is read; after an in-place change
    refresh_bounds() notices it."""
    r = random_map(rng, 9, 7, 2.0, 1.5, offset=0.2)
    ts = TerrainSet.from_maps(flat_like(r), r, num_levels=11, device=device)
    assert ts.data.flat_zero == 1
    x, y = points(rng, ts.size_x, ts.size_y, 500)
    w = ts.level_weight(rng.integers(0, 11, x.size))
    skipped = sample(ts, w, x, y)
    ts.data.flat_zero = 0
    ts.data.quad_ready = 0  # (the per-cell quad holds the rugged heights only: it needs the zero flat map)
    read = sample(ts, w, x, y)
    for a, b in zip(skipped, read):
        assert np.array_equal(a, b)
    np.testing.assert_allclose(skipped[0], reference.height(flat_like(r), r, w, x, y), atol=2e-6)
    assert TerrainSet.from_maps(random_map(rng, 9, 7, 2.0, 1.5), r, device=device).data.flat_zero == 0
    # with gradients the flat map's heights get d h / d flat = 1 - w even where they are zero
    tg = TerrainSet.from_maps(flat_like(r), r, num_levels=11, device=device, requires_grad=True)
    assert tg.data.flat_zero == 0
    _tape_height(tg, w, x, y)
    assert tg.flat.grad.numpy().sum() == pytest.approx(float(np.sum(1.0 - w)), rel=1e-4)
    # heights changed in place: refresh_bounds() makes the kernels read the flat map again
    ts.data.flat_zero = 1
    ts.flat.assign(np.full(r.shape, 0.25, np.float32))
    ts.refresh_bounds()
    assert ts.data.flat_zero == 0 and ts.data.quad_ready == 0
    np.testing.assert_allclose(sample(ts, w, x, y)[0], reference.height(ElevationMap(np.full(r.shape, 0.25, np.float32), 2.0, 1.5), r, w, x, y), atol=2e-6)


def test_rugged_quad_lookup_is_bit_identical(device, rng, monkeypatch):
    """Where the flat map is zero, a height lookup reads the cell's four rugged heights as one vec4 (``rugged_quad``):
    the same heights and normals to the bit as four reads; not built with gradients or past QUAD_MAX_CELLS cells; after
    an in-place change refresh_bounds() rebuilds it."""
    import vwarp.terrain.terrain_set as terrain_set_module

    r = random_map(rng, 9, 7, 2.0, 1.5, offset=0.2)
    ts = TerrainSet.from_maps(flat_like(r), r, num_levels=11, device=device)
    assert ts.data.quad_ready == 1 and ts.data.rugged_quad.shape == (8, 6)
    quad = ts.data.rugged_quad.numpy()
    h = r.heights
    np.testing.assert_array_equal(quad[3, 2], [h[3, 2], h[4, 2], h[3, 3], h[4, 3]])
    x, y = points(rng, ts.size_x, ts.size_y, 500)
    w = ts.level_weight(rng.integers(0, 11, x.size))
    from_quad = sample(ts, w, x, y)
    ts.data.quad_ready = 0
    four_reads = sample(ts, w, x, y)
    for a, b in zip(from_quad, four_reads):
        assert np.array_equal(a, b)
    np.testing.assert_allclose(from_quad[0], reference.height(flat_like(r), r, w, x, y), atol=2e-6)
    # heights changed in place: refresh_bounds() rebuilds the quad from them
    ts.rugged.assign(np.asarray(h * 2.0, np.float32))
    ts.refresh_bounds()
    assert ts.data.quad_ready == 1
    np.testing.assert_allclose(sample(ts, w, x, y)[0], reference.height(flat_like(r), ElevationMap(h * 2.0, 2.0, 1.5), w, x, y), atol=4e-6)
    # not with gradients (the quad is a copy the tape cannot see): the rugged map's alone, turned on in place, is enough
    # once refresh_bounds() has run (a differentiable Simulator runs it where the flags disagree with requires_grad)
    ts.rugged.requires_grad = True
    assert ts.lookup_flags_stale()
    ts.refresh_bounds()
    assert ts.data.quad_ready == 0 and ts.data.flat_zero == 1 and not ts.lookup_flags_stale()
    assert TerrainSet.from_maps(flat_like(r), r, device=device, requires_grad=True).data.quad_ready == 0
    # nor on a grid larger than QUAD_MAX_CELLS cells
    monkeypatch.setattr(terrain_set_module, "QUAD_MAX_CELLS", 8 * 6 - 1)
    big = TerrainSet.from_maps(flat_like(r), r, device=device)
    assert big.data.quad_ready == 0 and big.data.flat_zero == 1
    np.testing.assert_array_equal(sample(big, w, x, y)[0], from_quad[0])


def test_uniform_friction_is_not_looked_up_and_keeps_its_gradient(device, rng):
    """A uniform friction map (a scalar coefficient) is returned without a lookup, the same float to the bit as the
    bilinear lookup, whose lerps give equal corners exactly; a varying map, or one that needs gradients, is looked up,
    and the tape's gradient of the coefficients reaches the map's corners with their bilinear weights."""
    m = rock_testbed("v4w", seed=0, nx=12, ny=6)
    ts = TerrainSet.from_maps(flat_like(m), m, num_levels=2, device=device, friction=0.7)
    assert ts.data.friction_uniform == 1
    x, y = points(rng, m.size_x, m.size_y, 300, spill=1.4)
    shortcut = sample(ts, 1.0, x, y)[2]
    ts.data.friction_uniform = 0
    looked_up = sample(ts, 1.0, x, y)[2]
    assert np.array_equal(shortcut, looked_up) and np.all(shortcut == np.float32(0.7))
    fr = rng.uniform(0.3, 1.0, size=(7, 4)).astype(np.float32)
    assert TerrainSet.from_maps(flat_like(m), m, device=device, friction=fr).data.friction_uniform == 0
    # a uniform map that needs gradients is looked up, so that each point's gradient reaches its own four corners
    tu = TerrainSet.from_maps(flat_like(m), m, num_levels=2, device=device, friction=0.7, requires_grad=True)
    assert tu.data.friction_uniform == 0
    _tape_height(tu, np.ones(x.size), x, y, seed="friction")
    gu = tu.friction.grad.numpy()
    assert np.count_nonzero(gu) == 4 and gu.sum() == pytest.approx(x.size, rel=1e-5)  # the 2 x 2 map's corners share it
    assert gu.max() < 0.9 * x.size
    tg = TerrainSet.from_maps(flat_like(m), m, num_levels=2, device=device, friction=fr, requires_grad=True)
    assert tg.data.friction_uniform == 0
    n = x.size
    _tape_height(tg, np.ones(n), x, y, seed="friction")
    grad = tg.friction.grad.numpy()
    # d(sum mu)/d(coefficient (i, j)) = the sum of its bilinear weights over the points: the reference's friction of
    # the map that is 1 at (i, j) and 0 elsewhere
    for i, j in [(0, 0), (3, 2), (6, 3)]:
        e = np.zeros_like(fr)
        e[i, j] = 1.0
        assert grad[i, j] == pytest.approx(float(reference.friction(e, m.size_x, m.size_y, x, y).sum()), rel=1e-4, abs=1e-4)
    assert grad.sum() == pytest.approx(n, rel=1e-5)


# ----------------------------------------------------------------------------------------------------
# file I/O: round trips


@pytest.fixture
def rock_map():
    return rock_testbed("v4w", seed=5, nx=40, ny=17)


def test_roundtrip_npy_exact(tmp_path, rock_map):
    path = tmp_path / "m.npy"
    assert save_map(rock_map, path) is None
    back = load_map(path, (rock_map.size_x, rock_map.size_y))
    assert back.heights.dtype == np.float32
    assert back.heights.tobytes() == rock_map.heights.tobytes()
    assert (back.size_x, back.size_y) == (rock_map.size_x, rock_map.size_y)
    # Plain numpy arrays saved by others load too (float64 and integers are converted).
    np.save(tmp_path / "i.npy", np.arange(6, dtype=np.int16).reshape(2, 3))
    np.testing.assert_array_equal(load_map(tmp_path / "i.npy", (1.0, 2.0)).heights, np.arange(6).reshape(2, 3))


@pytest.mark.parametrize("ext,bits", [(".png", 16), (".png", 8), (".bmp", 8)])
def test_roundtrip_image(tmp_path, rock_map, ext, bits):
    path = tmp_path / f"m{ext}"
    z_range = save_map(rock_map, path, bit_depth=8 if (ext, bits) == (".png", 8) else None)  # default: 16-bit PNG, 8-bit BMP
    h = rock_map.heights
    assert z_range == (float(h.min()), float(h.max()))
    with Image.open(path) as img:
        assert img.mode == ("I;16" if bits == 16 else "L")
        assert img.size == (rock_map.shape[1], rock_map.shape[0])  # (width = ny, height = nx)
    back = load_map(path, (rock_map.size_x, rock_map.size_y), z_range=z_range)
    quantum = (z_range[1] - z_range[0]) / (2**bits - 1)
    err = np.abs(back.heights.astype(np.float64) - h)
    assert err.max() <= quantum / 2 * (1 + 1e-4) + 1e-7
    assert err.max() > 0 or bits == 16  # 8-bit quantisation does lose something: the check above is real
    # An explicit, wider z_range also round-trips within its (larger) quantum.
    z2 = (-1.0, 2.0)
    save_map(rock_map, path, z_range=z2, bit_depth=bits)
    back2 = load_map(path, (rock_map.size_x, rock_map.size_y), z_range=z2)
    assert np.abs(back2.heights.astype(np.float64) - h).max() <= 3.0 / (2**bits - 1) / 2 * (1 + 1e-4) + 1e-7


def test_image_orientation_and_pixel_formula(tmp_path):
    h = np.zeros((4, 6), np.float32)
    h[1, 3] = 1.0  # x index 1, y index 3
    save_map(ElevationMap(h, 3.0, 5.0), tmp_path / "o.png")
    with Image.open(tmp_path / "o.png") as img:
        assert img.size == (6, 4)
        assert img.getpixel((3, 1)) == 65535  # PIL (column, row)
        assert np.asarray(img)[1, 3] == 65535
    # A foreign 8-bit image: p -> z_min + p / 255 * (z_max - z_min).
    px = np.array([[0, 51, 255], [102, 204, 17]], np.uint8)
    Image.fromarray(px).save(tmp_path / "f.png")
    m = load_map(tmp_path / "f.png", (2.0, 1.0), z_range=(-0.5, 1.5))
    np.testing.assert_allclose(m.heights, -0.5 + px / 255.0 * 2.0, atol=1e-7)
    assert m.shape == (2, 3) and (m.size_x, m.size_y) == (2.0, 1.0)
    # Upper-case extension works the same.
    Image.fromarray(px).save(tmp_path / "F.PNG")
    np.testing.assert_array_equal(load_map(tmp_path / "F.PNG", (2.0, 1.0), z_range=(-0.5, 1.5)).heights, m.heights)


def test_flat_map_image_default_range(tmp_path):
    m = flat(1.0, 1.0, 3, 4, height=0.3)
    z_range = save_map(m, tmp_path / "flat.png")
    assert z_range == (pytest.approx(0.3), pytest.approx(1.3))
    with Image.open(tmp_path / "flat.png") as img:
        assert np.all(np.asarray(img) == 0)
    back = load_map(tmp_path / "flat.png", (1.0, 1.0), z_range=z_range)
    np.testing.assert_array_equal(back.heights, m.heights)


# ----------------------------------------------------------------------------------------------------
# file I/O: bad input


def _write_npy(path, arr):
    np.save(path, arr)
    return path


@pytest.mark.parametrize(
    "arr,match",
    [
        (np.array([[0.0, np.nan], [1.0, 2.0]]), "hold NaN.*nodata_fill"),
        (np.array([[0.0, np.inf], [1.0, 2.0]]), "non-finite"),
        (np.array([[0.0, 1e39], [1.0, 2.0]]), "float32 range"),
        (np.zeros(5), "2-D"),
        (np.zeros((3, 3, 2)), "2-D"),
        (np.zeros((1, 5)), "2 x 2"),
        (np.zeros((5, 1)), "2 x 2"),
        (np.zeros((2, 2), dtype=complex), "real numbers"),
        (np.zeros((2, 2), dtype=bool), "real numbers"),
    ],
)
def test_load_npy_bad_arrays(tmp_path, arr, match):
    with pytest.raises(ValueError, match=match):
        load_map(_write_npy(tmp_path / "bad.npy", arr), (1.0, 1.0))


@pytest.mark.parametrize("extent", [(0.0, 1.0), (1.0, -2.0), (1.0, float("nan")), (1.0, float("inf")), (1.0,), "ab", None])
def test_load_bad_extent(tmp_path, extent):
    path = _write_npy(tmp_path / "ok.npy", np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="extent"):
        load_map(path, extent)


def test_load_image_z_range_errors(tmp_path):
    Image.fromarray(np.zeros((3, 3), np.uint8)).save(tmp_path / "a.png")
    with pytest.raises(ValueError, match="z_range.*required"):
        load_map(tmp_path / "a.png", (1.0, 1.0))
    for bad in [(1.0, 1.0), (2.0, 1.0), (0.0, float("nan")), (0.0,), 5.0]:
        with pytest.raises(ValueError, match="z_range"):
            load_map(tmp_path / "a.png", (1.0, 1.0), z_range=bad)
    with pytest.raises(ValueError, match="z_range must be None"):
        load_map(_write_npy(tmp_path / "ok.npy", np.zeros((3, 3))), (1.0, 1.0), z_range=(0.0, 1.0))


@pytest.mark.parametrize("mode", ["RGB", "RGBA", "P", "LA", "1"])
def test_load_non_grayscale_image_refused(tmp_path, mode):
    img = Image.fromarray(np.full((4, 4), 128, np.uint8)).convert(mode)
    img.save(tmp_path / "c.png")
    with pytest.raises(ValueError, match="grayscale"):
        load_map(tmp_path / "c.png", (1.0, 1.0), z_range=(0.0, 1.0))


def test_load_rgb_bmp_refused(tmp_path):
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "c.bmp")
    with pytest.raises(ValueError, match="grayscale"):
        load_map(tmp_path / "c.bmp", (1.0, 1.0), z_range=(0.0, 1.0))


def test_load_tiny_image_refused(tmp_path):
    Image.fromarray(np.zeros((1, 5), np.uint8)).save(tmp_path / "t.png")
    with pytest.raises(ValueError, match="2 x 2"):
        load_map(tmp_path / "t.png", (1.0, 1.0), z_range=(0.0, 1.0))


# ----------------------------------------------------------------------------------------------------
# file I/O: (Geo)TIFF digital elevation models


def _geotiff(path, raster, scale=(0.5, 0.25), keys=((1024, 1), (3076, 9001)), nodata=None, **kwargs):
    """``raster`` (rows north to south) as a TIFF with the given GeoTIFF tags, as a GIS would (tifffile; ``kwargs``
    go to ``tifffile.imwrite``: compression, tiles, ...)."""
    import tifffile

    tags = []
    if scale is not None:
        tags.append((33550, 12, 3, (*scale, 0.0), True))
    if keys:
        directory = tuple([1, 1, 0, len(keys)] + [v for k, val in keys for v in (k, 0, 1, val)])
        tags.append((34735, 3, len(directory), directory, True))
    if nodata is not None:
        tags.append((42113, 2, 0, str(nodata), True))
    tifffile.imwrite(path, raster, metadata=None, extratags=tags, **kwargs)
    return path


@pytest.mark.parametrize("ext", [".tif", ".TIFF"])
def test_roundtrip_geotiff_exact_with_its_extent(tmp_path, rock_map, ext):
    path = tmp_path / f"m{ext}"
    assert save_map(rock_map, path) is None
    with Image.open(path) as img:
        assert img.mode == "F" and img.size == (rock_map.shape[0], rock_map.shape[1])  # north-up: x along the columns
        assert tuple(img.tag_v2[33550])[:2] == pytest.approx((rock_map.cell_x, rock_map.cell_y), rel=1e-12)
    back = load_map(path)  # the extent comes from the pixel scale
    assert back.heights.tobytes() == rock_map.heights.tobytes()
    assert (back.size_x, back.size_y) == pytest.approx((rock_map.size_x, rock_map.size_y), rel=1e-12)
    # An explicit extent wins over the tags; the "xy" layout stores the array as it is, without geo-tags.
    assert load_map(path, (7.0, 3.0)).size_x == 7.0
    save_map(rock_map, tmp_path / "xy.tif", layout="xy")
    with Image.open(tmp_path / "xy.tif") as img:
        assert img.size == (rock_map.shape[1], rock_map.shape[0]) and 33550 not in img.tag_v2
    with pytest.raises(ValueError, match="no GeoTIFF pixel scale"):
        load_map(tmp_path / "xy.tif", layout="xy")
    xy = load_map(tmp_path / "xy.tif", (rock_map.size_x, rock_map.size_y), layout="xy")
    assert xy.heights.tobytes() == rock_map.heights.tobytes()


def test_north_up_layout_puts_the_top_row_at_plus_y(tmp_path):
    raster = np.zeros((3, 5), np.float32)  # 3 rows (north to south), 5 columns (west to east)
    raster[0, 4] = 2.0  # north-east corner
    raster[2, 1] = 1.0  # southern row, second column
    m = load_map(_geotiff(tmp_path / "ne.tif", raster), layout=None)
    assert m.shape == (5, 3) and (m.size_x, m.size_y) == (2.0, 0.5)  # (5 - 1) * 0.5 m, (3 - 1) * 0.25 m
    i, j = np.unravel_index(np.argmax(m.heights), m.shape)
    assert m.index_to_world(i, j) == pytest.approx((1.0, 0.25))  # +x (east), +y (north)
    assert m.heights[1, 0] == 1.0  # x index 1, the southern (-y) edge
    # The same picture as an 8-bit PNG with layout="north-up" lands on the same cells.
    Image.fromarray((raster * 100).astype(np.uint8)).save(tmp_path / "ne.png")
    png = load_map(tmp_path / "ne.png", (2.0, 0.5), z_range=(0.0, 2.55), layout="north-up")
    np.testing.assert_allclose(png.heights, m.heights, atol=1e-6)


def test_geotiff_nodata_refused_or_filled(tmp_path):
    raster = np.array([[10, 11, -9999], [12, 13, 14]], np.int16)
    path = _geotiff(tmp_path / "dem.tif", raster, scale=(2.0, 3.0), nodata=-9999)
    with pytest.raises(ValueError, match=r"1 of 6 cells hold the no-data value -9999 or NaN \(first at row 0, column 2.*nodata_fill"):
        load_map(path)
    m = load_map(path, nodata_fill=5.5)
    assert (m.size_x, m.size_y) == (4.0, 3.0)
    np.testing.assert_array_equal(m.heights, np.array([[12, 10], [13, 11], [14, 5.5]], np.float32))
    # NaN cells of a float raster (or an .npy) are no-data too.
    nan_raster = np.array([[0.0, np.nan], [1.0, 2.0]], np.float32)
    with pytest.raises(ValueError, match="1 of 4 cells hold NaN"):
        load_map(_geotiff(tmp_path / "nan.tif", nan_raster))
    np.save(tmp_path / "nan.npy", nan_raster)
    np.testing.assert_array_equal(load_map(tmp_path / "nan.npy", (1.0, 1.0), nodata_fill=-1.0).heights, [[0.0, -1.0], [1.0, 2.0]])
    with pytest.raises(ValueError, match="nodata_fill must be a finite"):
        load_map(tmp_path / "nan.npy", (1.0, 1.0), nodata_fill=float("nan"))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"keys": ((1024, 2),)}, "geographic"),  # pixel scale in degrees
        ({"keys": ((1024, 1), (3076, 9005))}, "linear unit is EPSG code 9005, which vwarp does not know"),  # Clarke's foot
        ({"keys": ((1024, 1), (3072, 2227))}, "EPSG:2227 is not one whose unit vwarp knows"),
        ({"keys": ()}, "the pixel scale's unit is unknown"),
        ({"scale": None}, "no GeoTIFF pixel scale"),
    ],
)
def test_geotiff_extent_refused_unless_metric(tmp_path, kwargs, match):
    path = _geotiff(tmp_path / "g.tif", np.zeros((3, 4), np.float32), **kwargs)
    with pytest.raises(ValueError, match=match):
        load_map(path)
    assert load_map(path, (3.0, 2.0)).shape == (4, 3)  # an explicit extent loads it


def test_bad_tiff_input_refused(tmp_path):
    with pytest.raises(ValueError, match="vertical unit is EPSG code 9005, which vwarp does not know"):
        load_map(_geotiff(tmp_path / "ft.tif", np.zeros((3, 3), np.float32), keys=((1024, 1), (3076, 9001), (4099, 9005))))
    path = _geotiff(tmp_path / "ok.tif", np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="z_range must be None"):
        load_map(path, z_range=(0.0, 1.0))
    with pytest.raises(ValueError, match="layout must be one of"):
        load_map(path, layout="south-up")
    for arr in (np.zeros((3, 3), np.uint8), np.zeros((3, 3, 3), np.uint8)):
        Image.fromarray(arr).save(tmp_path / "pic.tif")
        with pytest.raises(ValueError, match="not a single band"):
            load_map(tmp_path / "pic.tif", (1.0, 1.0))
    Image.fromarray(np.zeros((3, 3), np.uint8)).save(tmp_path / "png_content.tif", format="PNG")
    with pytest.raises(ValueError, match="file content is PNG"):
        load_map(tmp_path / "png_content.tif", (1.0, 1.0))
    (tmp_path / "cut.tif").write_bytes(path.read_bytes()[:40])
    with pytest.raises(ValueError, match="cannot read"):
        load_map(tmp_path / "cut.tif", (1.0, 1.0))
    with pytest.raises(ValueError, match="z_range and bit_depth must be None"):
        save_map(flat(1.0, 1.0, 3, 3), tmp_path / "o.tif", z_range=(0.0, 1.0))


GDAL_DIR = Path(__file__).parent / "data" / "geotiff"
#: The raster of every GDAL fixture (tests/data/geotiff/make_gdal_fixtures.py): 4 rows (north to south) x 6 columns
#: (west to east), 30 m x 10 m pixels, so the map is (6, 4) vertices over 150 x 30 m with heights[i, j] = GDAL_BASE[3 - j, i].
GDAL_BASE = np.arange(24, dtype=np.float64).reshape(4, 6) + 100.0
US_FOOT = 1200.0 / 3937.0


@pytest.mark.parametrize("name", ["utm_f32.tif", "utm_south_up.tif"])
def test_gdal_written_geotiffs_load_in_the_world_frame(name):
    """Files GDAL wrote (reference implementation): a metric UTM raster north-up or south-up (ModelTransformationTag
    with a positive row step) gives the same map: extent from the pixel scale, north edge at +y, east at +x."""
    m = load_map(GDAL_DIR / name)
    assert m.shape == (6, 4) and (m.size_x, m.size_y) == (150.0, 30.0)
    np.testing.assert_array_equal(m.heights, GDAL_BASE[::-1, :].T)
    assert m.heights[5, 0] == 123.0  # the south-east corner: GDAL_BASE's last row and column
    assert m.index_to_world(5, 0) == pytest.approx((75.0, -15.0))


def test_gdal_written_geotiff_details():
    """No-data, unsigned 32-bit samples, overviews, GDAL's band scale/offset/unit, feet, refusals: against GDAL's files."""
    m = load_map(GDAL_DIR / "utm_i16_nodata.tif", nodata_fill=-1.0)
    expected = GDAL_BASE[::-1, :].T.copy()
    expected[1, 3] = -1.0  # the cell holding 101 was written as GDAL's no-data (-32768)
    np.testing.assert_array_equal(m.heights, expected)
    with pytest.raises(ValueError, match="1 of 24 cells hold the no-data value -32768"):
        load_map(GDAL_DIR / "utm_i16_nodata.tif")
    u32 = load_map(GDAL_DIR / "utm_u32.tif").heights  # 3e9 + BASE: unsigned, not wrapped to negative int32
    assert np.all(np.abs(u32.astype(np.float64) - (3e9 + GDAL_BASE[::-1, :].T)) <= 256)
    tiled = load_map(GDAL_DIR / "utm_tiled_overviews.tif")  # tiled, deflate, with an overview page (skipped)
    assert tiled.shape == (48, 32) and (tiled.size_x, tiled.size_y) == (47 * 30.0, 31 * 10.0)
    np.testing.assert_array_equal(tiled.heights, np.kron(GDAL_BASE, np.ones((8, 8)))[::-1, :].T)
    # uint16 decimetres-of-feet with GDAL's scale 0.1, offset 100 and unit "ft": height = (raw * 0.1 + 100) ft
    np.testing.assert_allclose(load_map(GDAL_DIR / "utm_scaled_feet.tif").heights, GDAL_BASE[::-1, :].T * 0.3048, rtol=1e-6)
    # California zone 3 (ftUS) + NAVD88 height (ftUS): the heights are converted; the plane's CRS unit is not named
    ft = load_map(GDAL_DIR / "ftus_compound.tif", extent=(150.0, 30.0))
    np.testing.assert_allclose(ft.heights, GDAL_BASE[::-1, :].T * US_FOOT, rtol=1e-6)
    for name, match in (("ftus_compound.tif", "EPSG:2227 is not one whose unit vwarp knows"), ("geographic.tif", "geographic"),
                        ("ftus_heights_unknown.tif", "does not say in which unit its heights are"), ("utm_rotated.tif", "rotated or sheared")):
        with pytest.raises(ValueError, match=match):
            load_map(GDAL_DIR / name)
    with pytest.raises(ValueError, match="rotated or sheared"):  # not even with an explicit extent
        load_map(GDAL_DIR / "utm_rotated.tif", extent=(150.0, 30.0))


def test_geotiff_units_and_unrepresentable_nodata(tmp_path):
    raster = np.array([[1, 55537], [2, 3]], np.uint16)
    # -9999 cannot be a uint16 sample (it would wrap to 55537): ignored as GDAL ignores it
    m = load_map(_geotiff(tmp_path / "u.tif", raster, nodata=-9999))
    assert sorted(m.heights.ravel().tolist()) == [1.0, 2.0, 3.0, 55537.0]
    # a float no-data of -inf is matched too (GDAL writes such files)
    inf = np.array([[-np.inf, 1.0], [2.0, 3.0]], np.float32)
    assert load_map(_geotiff(tmp_path / "inf.tif", inf, nodata="-inf"), nodata_fill=0.0).heights.min() == 0.0
    # map unit US survey feet (3076 = 9003) with heights in feet (4099 = 9002): both converted
    keys = ((1024, 1), (3076, 9003), (4099, 9002))
    ft = load_map(_geotiff(tmp_path / "ft.tif", np.full((3, 5), 10.0, np.float32), scale=(2.0, 1.0), keys=keys))
    assert (ft.size_x, ft.size_y) == pytest.approx((4 * 2.0 * US_FOOT, 2 * 1.0 * US_FOOT))
    np.testing.assert_allclose(ft.heights, 3.048, rtol=1e-6)
    with pytest.raises(ValueError, match="images have no cells without data"):
        Image.fromarray(np.zeros((3, 3), np.uint8)).save(tmp_path / "i.png")
        load_map(tmp_path / "i.png", (1.0, 1.0), z_range=(0.0, 1.0), nodata_fill=0.0)


def test_geotiff_writer_places_the_raster_for_gis(tmp_path, rock_map):
    """save_map's tie point and raster type: pixel (0, 0)'s corner at (-size_x/2 - dx/2, +size_y/2 + dy/2), PixelIsArea."""
    save_map(rock_map, tmp_path / "w.tif")
    with Image.open(tmp_path / "w.tif") as img:
        tags = dict(img.tag_v2)
    dx, dy = rock_map.cell_x, rock_map.cell_y
    assert tuple(tags[33922]) == pytest.approx((0.0, 0.0, 0.0, -0.5 * rock_map.size_x - 0.5 * dx, 0.5 * rock_map.size_y + 0.5 * dy, 0.0))
    keys = tags[34735]
    entries = {keys[4 + 4 * k]: keys[7 + 4 * k] for k in range(keys[3])}
    assert entries == {1024: 1, 1025: 1, 3076: 9001, 4099: 9001}


def test_evaluate_plays_a_geotiff_without_extent(tmp_path, rock_map):
    from vwarp.evaluate import EvaluateError, build_terrain

    save_map(rock_map, tmp_path / "dem.tif")
    ts, level, desc = build_terrain(str(tmp_path / "dem.tif"), "v4w", "cpu")
    assert (level, ts.num_levels) == (1, 2) and desc.endswith("dem.tif")
    assert (ts.size_x, ts.size_y) == pytest.approx((rock_map.size_x, rock_map.size_y), rel=1e-12)
    i, j = np.unravel_index(np.argmax(rock_map.heights), rock_map.shape)  # off-centre: a mirrored map would miss it
    x, y = rock_map.index_to_world(i, j)
    h, _, _ = sample(ts, 1.0, x, y)  # the map itself is level I_N of weight 1 (shifted to its lowest point)
    assert h[0] == pytest.approx(float(rock_map.heights.max() - rock_map.heights.min()), abs=1e-5)
    save_map(rock_map, tmp_path / "m.npy")
    with pytest.raises(EvaluateError, match="--extent SX,SY"):
        build_terrain(str(tmp_path / "m.npy"), "v4w", "cpu")
    with pytest.raises(EvaluateError, match="--map-layout"):
        build_terrain("test", "v4w", "cpu", layout="xy")


@pytest.mark.parametrize("ext", [".npy", ".png", ".bmp", ".tif"])
def test_load_truncated_file(tmp_path, rock_map, ext):
    full = tmp_path / f"full{ext}"
    save_map(rock_map, full)
    data = full.read_bytes()
    cut = tmp_path / f"cut{ext}"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated"):
        load_map(cut, (1.0, 1.0), z_range=None if ext in (".npy", ".tif") else (0.0, 1.0))


@pytest.mark.parametrize("ext", [".npy", ".png", ".bmp", ".tif"])
def test_load_unreadable_file(tmp_path, ext):
    junk = tmp_path / f"junk{ext}"
    junk.write_bytes(b"this is not a map file\x00\x01\x02" * 10)
    z = None if ext in (".npy", ".tif") else (0.0, 1.0)
    with pytest.raises(ValueError, match="cannot read"):
        load_map(junk, (1.0, 1.0), z_range=z)
    with pytest.raises(ValueError, match="no such file"):
        load_map(tmp_path / f"missing{ext}", (1.0, 1.0), z_range=z)
    empty = tmp_path / f"empty{ext}"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="cannot read"):
        load_map(empty, (1.0, 1.0), z_range=z)


def test_load_npy_with_trailing_garbage_refused(tmp_path):
    path = _write_npy(tmp_path / "g.npy", np.zeros((3, 3), np.float32))
    with open(path, "ab") as fh:
        fh.write(b"extra")
    with pytest.raises(ValueError, match="corrupt"):
        load_map(path, (1.0, 1.0))


def test_load_format_extension_mismatch(tmp_path):
    Image.fromarray(np.zeros((3, 3), np.uint8)).save(tmp_path / "x.png", format="BMP")
    with pytest.raises(ValueError, match="BMP"):
        load_map(tmp_path / "x.png", (1.0, 1.0), z_range=(0.0, 1.0))


@pytest.mark.parametrize("name", ["m.jpg", "m.tga", "m.npz", "m", "m.png.txt"])
def test_unsupported_extension(tmp_path, rock_map, name):
    (tmp_path / name).write_bytes(b"\x00" * 64)
    with pytest.raises(ValueError, match="unsupported file extension"):
        load_map(tmp_path / name, (1.0, 1.0), z_range=(0.0, 1.0))
    with pytest.raises(ValueError, match="unsupported file extension"):
        save_map(rock_map, tmp_path / name)


def test_save_errors(tmp_path, rock_map):
    h = rock_map.heights
    # Heights outside an explicit z_range raise rather than clip, on either side.
    with pytest.raises(ValueError, match="outside z_range"):
        save_map(rock_map, tmp_path / "a.png", z_range=(float(h.min()), float(h.max()) * 0.9))
    with pytest.raises(ValueError, match="outside z_range"):
        save_map(rock_map, tmp_path / "a.bmp", z_range=(float(h.min()) + 1e-3, float(h.max())))
    for bad in [(1.0, 1.0), (1.0, 0.0), (0.0, float("inf"))]:
        with pytest.raises(ValueError, match="z_range"):
            save_map(rock_map, tmp_path / "a.png", z_range=bad)
    with pytest.raises(ValueError, match="z_range and bit_depth must be None"):
        save_map(rock_map, tmp_path / "a.npy", z_range=(0.0, 1.0))
    with pytest.raises(ValueError, match="8-bit only"):
        save_map(rock_map, tmp_path / "a.bmp", bit_depth=16)
    with pytest.raises(ValueError, match="bit_depth"):
        save_map(rock_map, tmp_path / "a.png", bit_depth=12)
    with pytest.raises(TypeError):
        save_map(np.zeros((3, 3)), tmp_path / "a.npy")
    assert not any(tmp_path.iterdir())  # nothing was written by the failed calls
    # An exact explicit range (the map's own min/max) is accepted.
    assert save_map(rock_map, tmp_path / "b.png", z_range=(float(h.min()), float(h.max()))) == (float(h.min()), float(h.max()))


# ----------------------------------------------------------------------------------------------------
# TerrainSet errors


def test_terrain_set_errors(device):
    a = flat(2.0, 1.0, 5, 4)
    with pytest.raises(ValueError, match="grid shape"):
        TerrainSet.from_maps(a, flat(2.0, 1.0, 5, 3), device=device)
    with pytest.raises(ValueError, match="extent"):
        TerrainSet.from_maps(a, flat(2.0, 1.5, 5, 4), device=device)
    for bad in (1, 0, -3, 2.5):
        with pytest.raises(ValueError, match="num_levels"):
            TerrainSet.from_maps(a, a, num_levels=bad, device=device)
    with pytest.raises(ValueError, match="friction"):
        TerrainSet.from_maps(a, a, device=device, friction=np.ones(3))
    with pytest.raises(ValueError, match="friction"):
        TerrainSet.from_maps(a, a, device=device, friction=-0.1)
    with pytest.raises(ValueError, match="restitution"):
        TerrainSet.from_maps(a, a, device=device, restitution=1.5)
    with pytest.raises(ValueError, match="critically damped"):  # accepted but not simulated: refused, not ignored
        TerrainSet.from_maps(a, a, device=device, restitution=0.9)
    assert TerrainSet.from_maps(a, a, device=device, restitution=0.03).restitution == 0.03
    ts = TerrainSet.from_maps(a, a, num_levels=5, device=device)
    assert ts.level_weight(4) == 1.0
    np.testing.assert_allclose(ts.level_weight(np.arange(5)), np.arange(5) / 4)
    for bad in (-1, 5, np.array([0, 2, 5])):
        with pytest.raises(ValueError, match="out of range"):
            ts.level_weight(bad)
    with pytest.raises(ValueError, match="out of range"):
        ts.level_map(5)


def test_elevation_map_errors():
    with pytest.raises(ValueError, match="non-finite"):
        ElevationMap(np.array([[0.0, np.nan], [0.0, 0.0]]), 1.0, 1.0)
    with pytest.raises(ValueError, match="2-D"):
        ElevationMap(np.zeros(4), 1.0, 1.0)
    with pytest.raises(ValueError, match="2 x 2"):
        ElevationMap(np.zeros((1, 4)), 1.0, 1.0)
    with pytest.raises(ValueError, match="size_x"):
        ElevationMap(np.zeros((2, 2)), 0.0, 1.0)
    with pytest.raises(ValueError, match="real numbers"):
        ElevationMap(np.zeros((2, 2), dtype=complex), 1.0, 1.0)


def test_elevation_map_keeps_its_own_copy():
    """The map copies the heights: the caller's float32 array stays writable, and writing through it (or an
    earlier view) after construction cannot change the validated map (before: it froze the caller's array and
    shared its memory, so a NaN written through a view got past the check)."""
    a = np.zeros((3, 3), np.float32)
    view = a[1:, 1:]
    m = ElevationMap(a, 1.0, 1.0)
    a[0, 0] = 1.0
    view[0, 0] = np.nan
    assert not np.shares_memory(a, m.heights) and not m.heights.flags.writeable
    assert np.all(m.heights == 0.0)


def test_block_upper_bound_holds_near_every_point(device):
    """terrain_upper_bound(x, y) bounds the surface at every point within one block of (x, y), any level."""
    import warp as wp

    @wp.kernel
    def bound_kernel(t: TerrainData, ws: wp.array(dtype=float), xs: wp.array(dtype=float), ys: wp.array(dtype=float), out: wp.array(dtype=float)):
        k = wp.tid()
        out[k] = terrain_upper_bound(t, ws[k], xs[k], ys[k])

    ts = named_terrain("train", "v4w", device=device)
    rng = np.random.default_rng(7)
    n = 4000
    x = rng.uniform(-1.7, 1.7, n).astype(np.float32)  # a little beyond the map too
    y = rng.uniform(-0.75, 0.75, n).astype(np.float32)
    w = rng.uniform(0, 1, n).astype(np.float32)
    out = wp.zeros(n, dtype=float, device=device)
    wp.launch(bound_kernel, n, inputs=[ts.data, wp.array(w, device=device), wp.array(x, device=device), wp.array(y, device=device), out], device=device)
    bound = out.numpy()
    b = ts.data.block
    worst = -np.inf
    for _ in range(20):
        px = x + rng.uniform(-b, b, n)
        py = y + rng.uniform(-b, b, n)
        h = reference.height(ts.flat_map, ts.rugged_map, w, px, py)
        worst = max(worst, float(np.max(h - bound)))
    assert worst <= 1e-5
    # and it is a useful bound: not just the global maximum
    assert np.mean(bound < 0.9 * ts.rugged_map.heights.max()) > 0.2


def test_box_upper_bound_holds_over_every_box(device):
    """terrain_upper_bound_box bounds the surface over random boxes (some reaching beyond the map), any level; a box
    needing more than max_reads reads, or with a NaN corner, gets no bound (1e30)."""
    from vwarp.terrain.device import terrain_upper_bound_box

    @wp.kernel
    def box_kernel(t: TerrainData, ws: wp.array(dtype=float), boxes: wp.array(dtype=wp.vec4), out: wp.array(dtype=float)):
        k = wp.tid()
        b = boxes[k]
        out[k] = terrain_upper_bound_box(t, ws[k], b[0], b[1], b[2], b[3], 16)

    ts = named_terrain("train", "v4w", device=device)
    rng = np.random.default_rng(8)
    n = 3000
    blk = ts.data.block
    c = rng.uniform(-0.6, 0.6, (n, 2)) * [ts.size_x, ts.size_y]
    half = rng.uniform(0.0, 4.0, (n, 2)) * blk
    boxes = np.stack([c[:, 0] - half[:, 0], c[:, 0] + half[:, 0], c[:, 1] - half[:, 1], c[:, 1] + half[:, 1]], 1)
    boxes[:6] = [[0.0, 60 * blk, 0.0, 0.0], [0.0, 45 * blk, -0.2, 0.2], [np.nan, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, np.nan], [0.1, 0.0, 0.0, 0.0], [0.0, 0.2, -0.3, 0.3]]
    w = rng.uniform(-0.2, 1.2, n)
    out = wp.zeros(n, dtype=float, device=device)
    wp.launch(box_kernel, n, inputs=[ts.data, wp.array(w.astype(np.float32), device=device), wp.array(boxes.astype(np.float32), dtype=wp.vec4, device=device), out], device=device)
    bound = out.numpy()
    # 60 blocks wide (past the span check); 45 x 5 blocks (16 x 2 reads > 16); NaN; NaN; x0 > x1 — and one of about
    # 3 x 8 blocks (<= 6 reads)
    assert np.all(bound[:5] == 1.0e30) and bound[5] < 1.0e30
    ok = bound < 1.0e30
    assert ok[6:].mean() > 0.99
    for _ in range(20):
        u = rng.uniform(0, 1, (n, 2))
        px = boxes[:, 0] + u[:, 0] * (boxes[:, 1] - boxes[:, 0])
        py = boxes[:, 2] + u[:, 1] * (boxes[:, 3] - boxes[:, 2])
        h = reference.height(ts.flat_map, ts.rugged_map, w[ok], px[ok], py[ok])
        assert np.all(h <= bound[ok] + 1e-5)
    # a useful bound: below the global maximum for most small boxes of the rugged end
    small = ok & (half.max(axis=1) < blk) & (w > 0.8)
    assert np.mean(bound[small] < 0.9 * w[small] * ts.rugged_map.heights.max()) > 0.2


def test_box_upper_bound_gives_no_bound_over_a_nan_height(device):
    """A NaN height (an in-place edit, then refresh_bounds) makes its blocks' bounds NaN: a box over them gets no bound
    (1e30), as the per-point bound's NaN gives none (wp.max would drop the NaN and bound a 1 m plateau at -1e30)."""
    from vwarp.terrain.device import terrain_upper_bound_box

    @wp.kernel
    def box_kernel(t: TerrainData, out: wp.array(dtype=float)):
        out[0] = terrain_upper_bound_box(t, 1.0, 0.40, 0.45, 0.40, 0.45, 16)

    h = np.ones((41, 41), np.float32)  # a 1 m plateau, 4 m x 4 m, 10 cm cells (blocks of 0.8 m)
    ts = TerrainSet.from_maps(ElevationMap(np.zeros_like(h), 4.0, 4.0), ElevationMap(h, 4.0, 4.0), 2, device=device)
    out = wp.zeros(1, dtype=float, device=device)
    wp.launch(box_kernel, 1, inputs=[ts.data, out], device=device)
    assert 1.0 <= out.numpy()[0] < 1.0e30
    h[30, 30] = np.nan  # 0.6 m away, within the blocks read
    ts.rugged.assign(h)
    ts.refresh_bounds()
    wp.launch(box_kernel, 1, inputs=[ts.data, out], device=device)
    assert out.numpy()[0] == 1.0e30


def test_block_upper_bound_holds_on_a_grid_coarser_along_y(device):
    """Cells of 1 cm x 3 cm (blocks of 8 cm): a block can hold a cell's interior but none of its vertices along y.
    A 1 m ridge along one grid line must still bound every point within one block (before: the bound 0.08 m short
    of the ridge read 0 m where the surface 7.9 cm away stood at 0.27 m)."""

    @wp.kernel
    def bound_kernel(t: TerrainData, ys: wp.array(dtype=float), out: wp.array(dtype=float)):
        k = wp.tid()
        out[k] = terrain_upper_bound(t, 1.0, 0.0, ys[k])

    h = np.zeros((101, 34), np.float32)
    h[:, 6] = 1.0
    m = ElevationMap(h, 1.0, 0.99)
    ts = TerrainSet.from_maps(flat_like(m), m, 2, device=device)
    b = ts.data.block
    assert b == pytest.approx(0.08) and m.cell_y == pytest.approx(0.03)
    q = np.linspace(-0.495, 0.495, 400).astype(np.float32)
    out = wp.zeros(q.size, dtype=float, device=device)
    wp.launch(bound_kernel, q.size, inputs=[ts.data, wp.array(q, device=device), out], device=device)
    offsets = np.linspace(-b, b, 161)
    near = reference.height(ts.flat_map, ts.rugged_map, np.ones(1), np.zeros((q.size, offsets.size)), q[:, None] + offsets[None, :])
    assert np.max(near.max(axis=1) - out.numpy()) <= 1e-6


def test_a_nan_point_reads_inside_the_grid(device):
    """Lookups at a NaN coordinate read the map's first row or column (clamped), not memory outside the arrays (a NaN
    made the cell index INT_MIN: a segmentation fault on the CPU)."""
    m = rock_testbed("v4w", seed=0, nx=64, ny=32)
    ts = TerrainSet.from_maps(flat_like(m), m, 2, device=device)
    h, n, mu = sample(ts, 1.0, [np.nan, -0.5 * m.size_x, 0.3], [0.1, 0.1, np.nan])
    h_edge, _, _ = sample(ts, 1.0, [0.3], [-0.5 * m.size_y])
    assert np.all(np.isfinite(h)) and np.all(np.isfinite(n)) and np.all(np.isfinite(mu))
    assert h[0] == h[1] and h[2] == h_edge[0]


@pytest.mark.parametrize(
    "dtype,kwargs",
    [
        (np.float64, {}),  # GDAL's Float64
        (np.float16, {}),
        (np.float32, {"compression": "lzw", "rowsperstrip": 3}),
        (np.float32, {"compression": "zstd", "tile": (16, 16)}),
        (np.float32, {"compression": "lerc"}),  # the imagecodecs extra
        (np.int32, {"compression": "zlib", "predictor": True, "bigtiff": True}),
        (np.float32, {"compression": "packbits", "byteorder": ">"}),
    ],
)
def test_geotiff_sample_types_and_compressions(tmp_path, dtype, kwargs):
    """tifffile reads what GIS tools write beyond Pillow's float32: float64/float16, LZW, ZSTD, LERC, predictors,
    tiles, BigTIFF, big-endian; every cell as written (float16 to its own precision)."""
    rng = np.random.default_rng(3)
    raster = (rng.uniform(-50.0, 900.0, (20, 37))).astype(dtype)
    m = load_map(_geotiff(tmp_path / "dem.tif", raster, **kwargs))
    assert m.shape == (37, 20) and (m.size_x, m.size_y) == (18.0, 4.75)
    np.testing.assert_array_equal(m.heights, raster[::-1, :].T.astype(np.float32))


def test_geotiff_float64_beyond_float32_refused(tmp_path):
    raster = np.zeros((3, 3), np.float64)
    raster[1, 2] = 1e300
    with pytest.raises(ValueError, match="beyond float32 range"):
        load_map(_geotiff(tmp_path / "big.tif", raster))


def test_tiff_bands_palettes_and_sparse_tiles_refused(tmp_path):
    import tifffile

    with pytest.raises(ValueError, match="3 samples per pixel.*take one band"):
        load_map(_geotiff(tmp_path / "rgb.tif", np.zeros((4, 5, 3), np.float32), photometric="rgb"))
    with pytest.raises(ValueError, match="2 samples per pixel"):
        load_map(_geotiff(tmp_path / "two.tif", np.zeros((2, 4, 5), np.int16), photometric="minisblack", planarconfig="separate"))
    cmap = np.zeros((3, 65536), np.uint16)
    with pytest.raises(ValueError, match="photometric PALETTE, uint16 samples"):
        load_map(_geotiff(tmp_path / "pal.tif", np.zeros((4, 5), np.uint16), photometric="palette", colormap=cmap))
    # A sparse GeoTIFF: one 16 x 16 tile left out (byte count 0). Its cells are the no-data value where the file has one ...
    raster = np.arange(32 * 32, dtype=np.float32).reshape(32, 32)
    for name, nodata in (("sparse_nodata.tif", -9999), ("sparse.tif", None)):
        path = _geotiff(tmp_path / name, raster, nodata=nodata, tile=(16, 16))
        with tifffile.TiffFile(path, mode="r+b") as tif:  # the north-east tile left out, as GDAL does: offset and byte count 0
            counts = list(tif.pages[0].databytecounts)
            counts[1] = 0
            tif.pages[0].tags["TileByteCounts"].overwrite(counts)
        with pytest.raises(ValueError, match="an offset but no bytes"):  # a byte count of 0 with an offset: corrupt
            load_map(path)
        with tifffile.TiffFile(path, mode="r+b") as tif:
            offsets = list(tif.pages[0].dataoffsets)
            offsets[1] = 0
            tif.pages[0].tags["TileOffsets"].overwrite(offsets)
    with pytest.raises(ValueError, match="256 of 1024 cells hold the no-data value -9999"):
        load_map(tmp_path / "sparse_nodata.tif")
    m = load_map(tmp_path / "sparse_nodata.tif", nodata_fill=-1.0)
    expected = raster.copy()
    expected[:16, 16:] = -1.0
    np.testing.assert_array_equal(m.heights, expected[::-1, :].T)
    # ... and refused where the file names none (they would read as zeros)
    with pytest.raises(ValueError, match="leaves some tiles or strips out"):
        load_map(tmp_path / "sparse.tif")


def test_tiff_nodata_without_geotags_still_applies(tmp_path):
    """A TIFF without geo-placement (loaded with an explicit extent) still has its GDAL no-data cells refused."""
    import tifffile

    raster = np.array([[1.0, -9999.0], [2.0, 3.0]], np.float32)
    tifffile.imwrite(tmp_path / "plain.tif", raster, metadata=None, extratags=[(42113, 2, 0, "-9999", True)])
    with pytest.raises(ValueError, match="1 of 4 cells hold the no-data value -9999"):
        load_map(tmp_path / "plain.tif", (1.0, 1.0))
    assert load_map(tmp_path / "plain.tif", (1.0, 1.0), nodata_fill=0.5).heights.max() == 3.0


@pytest.mark.parametrize(
    "dtype,nodata",
    [
        (np.float32, "-3.40282e+38"),  # rounded to float32, as GDAL takes it
        (np.float32, "-3.4028234663852886e+38"),  # GDAL's -FLT_MAX
        (np.float32, "-9999.9"),  # not exactly a float32
        (np.float16, "-9999"),
        (np.uint64, "18446744073709551615"),  # beyond float64's exact integers
        (np.int64, "-9223372036854775807"),
    ],
)
def test_tiff_nodata_as_a_sample_of_the_rasters_type(tmp_path, dtype, nodata):
    """The GDAL no-data value is matched as a sample of the raster's type (GDAL's rule), not only where the type holds
    the decimal text exactly: else those cells would load as heights of -3.4e38 m."""
    import tifffile

    raster = np.array([[1, 2], [3, 4]], dtype)
    raster[0, 1] = np.float64(nodata) if np.dtype(dtype).kind == "f" else int(nodata)
    tifffile.imwrite(tmp_path / "nd.tif", raster, metadata=None, extratags=[(42113, 2, 0, nodata, True)])
    with pytest.raises(ValueError, match="1 of 4 cells hold the no-data value"):
        load_map(tmp_path / "nd.tif", (1.0, 1.0))
    assert load_map(tmp_path / "nd.tif", (1.0, 1.0), nodata_fill=0.0).heights.max() == 4.0


def test_tiff_masks_orientation_and_malformed_tags(tmp_path):
    import tifffile

    # a GDAL internal mask (NewSubfileType 4): its zero cells hold no data
    raster = np.full((8, 6), 100.0, np.float32)
    valid = np.ones((8, 6), bool)
    valid[:3, :2] = False
    with tifffile.TiffWriter(tmp_path / "masked.tif") as w:
        w.write(raster, metadata=None)
        w.write(valid, photometric=tifffile.PHOTOMETRIC.MASK, subfiletype=4, metadata=None)
    with pytest.raises(ValueError, match="6 of 48 cells hold NaN or are masked out"):
        load_map(tmp_path / "masked.tif", (1.0, 1.0))
    m = load_map(tmp_path / "masked.tif", (1.0, 1.0), nodata_fill=-1.0, layout="xy")
    np.testing.assert_array_equal(m.heights == -1.0, ~valid)
    # a raster stored turned (Orientation 3: bottom-right first) is refused, not read mirrored
    path = tmp_path / "turned.tif"
    tifffile.imwrite(path, np.arange(12, dtype=np.uint16).reshape(3, 4), metadata=None, extratags=[(274, 3, 1, 3, True)])
    with pytest.raises(ValueError, match="Orientation tag is 3"):
        load_map(path, (1.0, 1.0))
    # raw sensor data (CFA) is not heights
    tifffile.imwrite(tmp_path / "cfa.tif", np.zeros((4, 4), np.uint16), photometric=32803, metadata=None)
    with pytest.raises(ValueError, match="photometric CFA"):
        load_map(tmp_path / "cfa.tif", (1.0, 1.0))
    # tags of one value (tifffile gives a scalar) or of text: a clear ValueError, not a TypeError
    for code, kind, value in ((34264, 12, 2.0), (34735, 3, 7), (33550, 2, "0.5 0.5 0")):
        tifffile.imwrite(tmp_path / "bad.tif", np.zeros((3, 3), np.float32), metadata=None,
                         extratags=[(code, kind, 0 if kind == 2 else 1, value, True)])
        with pytest.raises(ValueError, match="bad.tif'.*(malformed|corrupt)"):
            load_map(tmp_path / "bad.tif")


def test_tiff_claiming_a_huge_raster_refused(tmp_path, monkeypatch):
    """A few hundred bytes can declare a raster of terabytes (sparse tiles): refused before anything is allocated."""
    import tifffile

    from vwarp.terrain import io

    tifffile.imwrite(tmp_path / "big.tif", np.zeros((64, 64), np.float32), metadata=None, tile=(16, 16))
    monkeypatch.setattr(io, "MAX_TIFF_CELLS", 64 * 64 - 1)
    with pytest.raises(ValueError, match=r"claims a raster of 64 x 64 samples, more than vwarp.terrain.io.MAX_TIFF_CELLS = 4,095"):
        load_map(tmp_path / "big.tif", (1.0, 1.0))
    monkeypatch.setattr(io, "MAX_TIFF_CELLS", 64 * 64)
    assert load_map(tmp_path / "big.tif", (1.0, 1.0)).shape == (64, 64)


def test_named_terrain_on_another_rock_layout():
    """``named_terrain(..., seed=S)``: the set's recipe (height, rock count, levels) on rock layout S; its own seed gives
    the set itself (before, a ``seed`` override failed with a duplicate keyword)."""
    from vwarp.terrain import NAMED_TERRAINS

    kw = dict(nx=41, ny=41)
    own = named_terrain("train", "v4w", device="cpu", **kw)
    np.testing.assert_array_equal(named_terrain("train", "v4w", device="cpu", seed=NAMED_TERRAINS["train"].seed, **kw).rugged_map.heights, own.rugged_map.heights)
    other = named_terrain("test", "v4w", device="cpu", seed=7, **kw)
    base = ROCK_PRESETS["v4w"]
    want = rock_testbed("v4w", seed=7, max_height=base.max_height * 1.6, num_rocks=int(round(base.num_rocks * 1.3)), **kw)
    np.testing.assert_array_equal(other.rugged_map.heights, want.heights)
    assert other.num_levels == NAMED_TERRAINS["test"].num_levels
    assert not np.array_equal(other.rugged_map.heights, named_terrain("test", "v4w", device="cpu", **kw).rugged_map.heights)


def test_rock_field_tiles():
    """tiles = 1 is the preset's map bit for bit; tiles = 2 doubles extent and grid at the same spacing, holds new rocks,
    and is scaled so that its four tiles' highest points average max_height."""
    kw = dict(nx=61, ny=31, num_rocks=40, max_height=0.4)
    one = rock_testbed("v4w", seed=3, **kw)
    assert np.array_equal(rock_testbed("v4w", seed=3, tiles=1, **kw).heights, one.heights)
    two = rock_testbed("v4w", seed=3, tiles=2, **kw)
    assert two.shape == (121, 61) and (two.size_x, two.size_y) == pytest.approx((2 * one.size_x, 2 * one.size_y))
    h = two.heights
    maxima = [h[i * 60 : i * 60 + 61, j * 30 : j * 30 + 31].max() for i in (0, 1) for j in (0, 1)]
    assert np.mean(maxima) == pytest.approx(0.4, rel=1e-5)
    assert not np.array_equal(h[:61, :31], one.heights)  # new rocks, not the one map repeated
    assert np.mean(h > 0.05 * 0.4) == pytest.approx(np.mean(one.heights > 0.05 * 0.4), abs=0.15)  # the same rock cover
    for bad in (0, 1.5):
        with pytest.raises(ValueError, match="tiles"):
            rock_testbed("v4w", seed=3, tiles=bad, **kw)


def test_new_layout_maps_are_the_training_recipe_on_other_rocks(tmp_path, monkeypatch):
    """benchmarks/new_layouts.py's map of layout seed 0 at level L is the training set's level L (the training map),
    another seed the same recipe (extent, height range within a few %) on other rocks."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from new_layouts import layout_map_file

    from vwarp.terrain import named_terrain

    level = 30
    own = named_terrain("train", "v4w", device="cpu").level_map(level)
    path, extent = layout_map_file("v4w", 0, level, tmp_path)
    np.testing.assert_allclose(np.load(path), own.heights, atol=1e-6)
    assert extent == (own.size_x, own.size_y)
    other = np.load(layout_map_file("v4w", 7, level, tmp_path)[0])
    assert other.shape == own.heights.shape and np.abs(other - own.heights).max() > 0.05


def test_new_layouts_keeps_the_rows_done_when_a_policy_fails(tmp_path, monkeypatch, capsys):
    """benchmarks/new_layouts.py: an evaluation error part way (e.g. a checkpoint that vanished) still prints and saves
    the rows made before it, with the error, and exits 2; without an error the JSON holds the plain list of rows."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import new_layouts as NL
    from vwarp.evaluate import EvaluateError

    done = dict(policy="runA", level=20, terrain="training terrain", trials=50, policy_successes=30, op_successes=25, a_only=8, b_only=3, p_value=0.23)

    def failing(policies, levels, layouts, trials, device, rows):
        rows.append(dict(done))
        raise EvaluateError("cannot read checkpoint runB/model.pt: no such file")

    monkeypatch.setattr(NL, "compare", failing)
    out = tmp_path / "rows.json"
    assert NL.main(["runA", "runB", "--json", str(out)]) == 2
    cap = capsys.readouterr()
    assert "runA" in cap.out and " 30 " in cap.out and "no such file" in cap.err and "1 rows" in cap.err
    saved = json.loads(out.read_text())
    assert saved["rows"] == [done] and "no such file" in saved["error"]

    def fine(policies, levels, layouts, trials, device, rows):
        rows.append(dict(done))

    monkeypatch.setattr(NL, "compare", fine)
    assert NL.main(["runA", "--json", str(out)]) == 0
    assert json.loads(out.read_text()) == [done]
    # refused before any trial: a --json that cannot be written, a negative layout seed
    for bad, says in ((["--json", str(tmp_path)], "is a directory"), (["--layouts=-1"], "non-negative rock-layout seeds")):
        with pytest.raises(SystemExit):
            NL.main(["runA", *bad])
        assert says in capsys.readouterr().err
    # a write that fails after the trials prints the rows' JSON instead of losing it
    monkeypatch.setattr(NL.Path, "write_text", lambda *a, **k: (_ for _ in ()).throw(OSError(28, "No space left on device")))
    assert NL.main(["runA", "--json", str(tmp_path / "full.json")]) == 1
    cap = capsys.readouterr()
    assert json.loads(cap.out[cap.out.index("["):]) == [done] and "No space left on device" in cap.err
