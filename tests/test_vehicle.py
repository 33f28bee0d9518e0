"""Vehicle dynamics on the CPU device: the physics validation checks, and the simulator's contracts."""

import math

import numpy as np
import pytest
import warp as wp

from vwarp import validate
from vwarp.terrain import TerrainSet, flat, named_terrain
from vwarp.terrain.device import TerrainData as TerrainDataT
from vwarp.vehicle import GRAVITY, Model, Simulator, VehicleParams, vehicle_preset
from vwarp.vehicle.kernels import ray_cast_terrain, ray_cast_terrain_batched, ray_cast_terrain_culled_first

PRESETS = ["v4w", "hmmwv"]


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("check", list(validate.CHECKS))
def test_validation_check(preset, check, device):
    """Every check of `python -m vwarp.validate` passes on the CPU device (``no_nan`` over 3,000 random
    control steps instead of the command's 10,000: the same check, a third of the suite's time for it)."""
    if check == "no_nan":
        res = validate.check_no_nan(vehicle_preset(preset), device, steps=3000)
    else:
        (res,) = validate.run_checks(preset, device, [check])
    assert res.passed, f"{preset}/{check}: expected {res.expected}, measured {res.measured} ({res.detail})"


def test_validate_cli_refuses_unknown_or_no_checks(capsys):
    """``--checks ""`` used to run every check; an unknown name is refused by name. Both before any check runs."""
    assert validate.main(["--checks", "", "--device", "cpu"]) == 2
    assert "--checks names no check" in capsys.readouterr().err
    assert validate.main(["--checks", "rest_sag,bogus", "--device", "cpu"]) == 2
    assert "bogus" in capsys.readouterr().err


@pytest.mark.parametrize("preset", PRESETS)
def test_rest_sag_expectation_is_closed_form(preset):
    """The sag the check expects is the per-wheel share of m*g (from the CG position) over k."""
    p = vehicle_preset(preset)
    d = p.derived()
    rear_arm = 0.5 * p.wheelbase + p.cg_x
    front = 0.5 * p.mass * GRAVITY * rear_arm / p.wheelbase
    rear = 0.5 * p.mass * GRAVITY - front
    np.testing.assert_allclose(d["wheel_loads"], [front, front, rear, rear], rtol=1e-12)
    assert math.isclose(sum(d["wheel_loads"]), p.mass * GRAVITY, rel_tol=1e-12)


def _scene(preset, n, device, differentiable=False):
    p = vehicle_preset(preset)
    ts = named_terrain("train", preset, device=device)
    model = Model(p, ts, n, device=device, requires_grad=differentiable)
    model.set_levels(np.linspace(30, 90, n).astype(int))
    return p, ts, model, Simulator(model, differentiable=differentiable)


def test_fused_and_per_substep_paths_agree(device):
    """The fast fused kernel and the differentiable per-substep kernels give the same trajectory."""
    p, ts, model, fused = _scene("v4w", 3, device)
    stepped = Simulator(model, differentiable=True)
    poses = np.array([[-1.0, 0.0, 0.0], [-0.5, 0.2, 0.5], [0.0, -0.2, -0.4]])
    a0, a1 = model.state(), model.state()
    fused.reset(a0, np.arange(3), poses)
    b0, b1 = model.state(), model.state()
    stepped.reset(b0, np.arange(3), poses)
    c = model.control()
    rng = np.random.default_rng(1)
    for _ in range(8):
        c.assign_random(rng, p)
        fused.step(a0, a1, c)
        stepped.step(b0, b1, c)
        a0, a1 = a1, a0
        b0, b1 = b1, b0
    sa, sb = a0.numpy(), b0.numpy()
    for k in sa:
        np.testing.assert_allclose(sa[k], sb[k], rtol=1e-4, atol=1e-5, err_msg=k)


def _lockstep(model, p, ts, sim_a, sim_b, rng, steps: int = 4):
    """Random poses and random commands for every env of ``model``; both simulators step the same ``steps``
    control steps from the same start. Returns the start state and the two final states (numpy dicts)."""
    n = model.num_envs
    poses = np.stack([rng.uniform(-0.3, 0.3, n) * ts.size_x, rng.uniform(-0.3, 0.3, n) * ts.size_y, rng.uniform(-3, 3, n)], 1)
    a0, a1, b0, b1 = (model.state() for _ in range(4))
    sim_a.reset(a0, np.arange(n), poses)
    sim_b.reset(b0, np.arange(n), poses)
    start = a0.numpy()
    c = model.control()
    for _ in range(steps):
        c.assign_random(rng, p)
        sim_a.step(a0, a1, c)
        sim_b.step(b0, b1, c)
        a0, a1, b0, b1 = a1, a0, b1, b0
    return start, a0.numpy(), b0.numpy()


def test_bad_batches_are_refused_before_a_kernel_reads_past_them():
    """The kernels do not check bounds on the CPU: env ids outside the batch (heap corruption, a segfault), a mask
    taken for ids, poses of another shape, states or controls of another env count (reads of garbage), short arrays
    for reset_masked or euler are refused with a message; an array assigned to a field rebinds what the kernels read."""
    ts = TerrainSet.from_maps(flat(3.1, 1.3, 32, 14), flat(3.1, 1.3, 32, 14), 2, device="cpu")
    m, small = Model("v4w", ts, 4, device="cpu"), Model("v4w", ts, 1, device="cpu")
    sim = Simulator(m)
    s0, s1, c = m.state(), m.state(), m.control()
    z2 = np.zeros((2, 3))
    for call, error, says in (
        (lambda: sim.reset(s0, [0, 7], z2), ValueError, r"env_ids must lie in \[0, 4\), got values from 0 to 7"),
        (lambda: sim.reset(s0, [-1], np.zeros((1, 3))), ValueError, "must lie in"),
        (lambda: sim.reset(s0, [0.7, 1.9], z2), TypeError, "integer env indices"),
        (lambda: sim.reset(s0, np.array([False, False, True, True]), z2), TypeError, "boolean mask"),
        (lambda: sim.reset(s0, [1, 1], z2), ValueError, "more than once"),
        (lambda: sim.reset(s0, wp.array([0, 4], dtype=int, device="cpu"), z2), ValueError, "must lie in"),
        (lambda: sim.reset(s0, [0, 1], np.zeros((3, 2))), ValueError, r"shape \(k, 3\), got \(3, 2\)"),
        (lambda: sim.reset(s0, [0], [[np.nan, 0.0, 0.0]]), ValueError, "non-finite"),
        (lambda: sim.reset(small.state(), [0], [[0.0, 0.0, 0.0]]), ValueError, "holds 1 envs on cpu, the model 4"),
        (lambda: sim.step(s0, s1, small.control()), ValueError, "the control holds 1 envs"),
        (lambda: sim.step(s0, small.state(), c), ValueError, "state_out holds 1 envs"),
        (lambda: sim.euler(s0, out_rpy=wp.zeros(1, dtype=wp.vec3, device="cpu")), ValueError, "out_rpy must be"),
        (lambda: sim.reset_masked(s0, wp.ones(4, dtype=bool, device="cpu"), wp.zeros(1, dtype=wp.vec3, device="cpu")), ValueError, "poses must be"),
        (lambda: setattr(c, "speed", wp.zeros(2, dtype=float, device="cpu")), ValueError, "Control.speed must be .* with 4 entries"),
        (lambda: setattr(m, "friction_scale", np.ones(4)), ValueError, "Model.friction_scale must be"),
        (lambda: s0.assign(small.state()), ValueError, "of 1 envs to one of 4"),
        (lambda: m.set_levels([0, 1]), ValueError, "one per env"),
    ):
        with pytest.raises(error, match=says):
            call()
    sim.reset(s0, np.arange(4), np.zeros((4, 3)))
    c.speed = wp.full(4, 0.5, dtype=float, device="cpu")  # a new array is what the kernels read from now on
    assert c.arrays.speed is c.speed
    m.friction_scale = wp.zeros(4, dtype=float, device="cpu")
    assert m.arrays.friction_scale is m.friction_scale
    for _ in range(5):
        sim.step(s0, s1, c)
        s0, s1 = s1, s0
    assert np.abs(s0.vel.numpy()[:, 0]).max() < 0.05  # no friction: the wheels spin, the cars stay put (were at 1 m/s)
    # the checked setter of the domain-randomisation scales
    m.set_scales(mass=[1.0, 1.1, 1.2, 1.3], friction=0.5)
    np.testing.assert_allclose(m.mass_scale.numpy(), [1.0, 1.1, 1.2, 1.3], rtol=1e-6)
    assert m.friction_scale.numpy().tolist() == [0.5] * 4 and m.motor_scale.numpy().tolist() == [1.0] * 4
    for kw, says in ((dict(mass=0.0), "mass_scale must be finite and positive"), (dict(friction=[1.0, np.nan, 1.0, 1.0]), "friction_scale must be"),
                     (dict(motor=[1.0, 1.0]), r"one per env \(4\), got shape \(2,\)"), (dict(mass=2.0, friction=-0.1), "non-negative")):
        with pytest.raises(ValueError, match=says):
            m.set_scales(**kw)
    np.testing.assert_allclose(m.mass_scale.numpy(), [1.0, 1.1, 1.2, 1.3], rtol=1e-6)  # a refused call changes nothing


def test_a_rebound_array_reaches_the_cpu_shards():
    """The shard path caches its launch arguments per (states, control); an array assigned to a field after the first
    step must reach it too: 1 and 2 threads give the same states bit for bit (they differed: stale cached arrays)."""
    ts = TerrainSet.from_maps(flat(3.1, 1.3, 32, 14), flat(3.1, 1.3, 32, 14), 2, device="cpu")
    finals = []
    for threads in (1, 2):
        m = Model("v4w", ts, 4, device="cpu")
        sim = Simulator(m, cpu_threads=threads)
        s0, s1, c = m.state(), m.state(), m.control()
        sim.reset(s0, np.arange(4), np.zeros((4, 3)))
        c.speed.fill_(0.5)
        for k in range(6):
            if k == 2:
                c.speed = wp.full(4, -0.5, dtype=float, device="cpu")
                m.friction_scale = wp.full(4, 0.3, dtype=float, device="cpu")
            sim.step(s0, s1, c)
            s0, s1 = s1, s0
        finals.append(s0.numpy())
    for k in finals[0]:
        assert np.array_equal(finals[0][k], finals[1][k]), k


def test_cpu_shards_give_the_same_states():
    """The fused step cut into env shards launched from several threads (``cpu_threads``) gives the
    states of one launch bit for bit; the shards cover every env once; bad counts are refused."""
    from vwarp.cpu_shards import shard_ranges

    assert shard_ranges(7, 3) == [(0, 3), (3, 5), (5, 7)] and shard_ranges(2, 4) == [(0, 1), (1, 2)] and shard_ranges(0, 2) == []
    p, ts, model, one = _scene("hmmwv", 7, "cpu")
    start, sa, sb = _lockstep(model, p, ts, one, Simulator(model, cpu_threads=3), np.random.default_rng(2))
    for k in sa:
        assert np.array_equal(sa[k], sb[k]), k
    assert np.abs(sa["pos"] - start["pos"]).max() > 0.1  # the cars moved
    with pytest.raises(ValueError, match="cpu_threads"):
        Simulator(model, cpu_threads=0)


def _grid_bin(u, half, bins):
    """numpy (float32) twin of ``vwarp.vehicle.kernels.grid_bin``."""
    f = (np.float32(u) + np.float32(half)) / (np.float32(2.0) * np.float32(half)) * np.float32(bins)
    return np.where(~(f > 0), 0, np.where(f >= bins - 1, bins - 1, np.floor(np.nan_to_num(f)).astype(np.int64)))


def _morton12(x, y):
    return sum((((x >> b) & 1) << (2 * b)) | (((y >> b) & 1) << (2 * b + 1)) for b in range(12))


def test_spatial_order_steps_the_same_states(device):
    """``Simulator(spatial_order=True)`` (thread i steps the i-th env in level-then-Morton order) gives the plain
    step's states bit for bit; the order is a permutation that sorts the envs by level bin, then by the Morton code of
    their position (stable in the env id), recomputed here in numpy; it refuses CPU shards."""
    p, ts, model, plain = _scene("hmmwv", 40, device)
    rng = np.random.default_rng(4)
    model.set_levels(rng.integers(0, ts.num_levels, 40))
    ordered = Simulator(model, spatial_order=True)
    start, sa, sb = _lockstep(model, p, ts, plain, ordered, rng)
    for k in sa:
        assert np.array_equal(sa[k], sb[k]), k
    assert np.abs(sa["pos"] - start["pos"]).max() > 0.1
    st = model.state()
    ordered.reset(st, np.arange(40), np.stack([rng.uniform(-0.3, 0.3, 40) * ts.size_x, rng.uniform(-0.3, 0.3, 40) * ts.size_y, np.zeros(40)], 1))
    order = ordered.spatial_order_of(st).numpy()
    pos = st.pos.numpy()
    level = _grid_bin(model.level_weight.numpy() - np.float32(0.5), 0.5, 64)
    keys = (level << 24) | _morton12(_grid_bin(pos[:, 0], ts.data.half_x, 4096), _grid_bin(pos[:, 1], ts.data.half_y, 4096))
    assert np.array_equal(order, np.argsort(keys, kind="stable"))
    assert not np.array_equal(order, np.arange(40))
    with pytest.raises(ValueError, match="spatial_order"):
        Simulator(model, spatial_order=True, differentiable=True)
    if device == "cpu":
        with pytest.raises(ValueError, match="spatial_order"):
            Simulator(model, spatial_order=True, cpu_threads=2)


def test_reset_touches_only_the_given_envs(device):
    p, ts, model, sim = _scene("v4w", 4, device)
    s0, s1, c = model.state(), model.state(), model.control()
    sim.reset(s0, np.arange(4), np.zeros((4, 3)))
    c.speed.fill_(0.5)
    for _ in range(5):
        sim.step(s0, s1, c)
        s0, s1 = s1, s0
    before = s0.numpy()
    sim.reset(s0, [2], [[0.3, 0.1, 1.0]])
    after = s0.numpy()
    for k in before:
        for e in (0, 1, 3):
            np.testing.assert_array_equal(before[k][e], after[k][e], err_msg=k)
    assert not np.allclose(before["pos"][2], after["pos"][2])
    np.testing.assert_allclose(after["pos"][2][:2], [0.3, 0.1], atol=1e-6)
    np.testing.assert_allclose(after["vel"][2], 0.0)


def test_reset_aligns_with_a_slope(device):
    """On a 20 deg plane the car starts pitched by the slope, at its ride height above the plane."""
    from vwarp.terrain import plane

    p = vehicle_preset("v4w")
    L = 8.0
    s = math.tan(math.radians(20.0))
    ts = TerrainSet.from_maps(flat(L, L, 81, 81), plane(L, L, 81, 81, slope_x=s), 2, device=device)
    model = Model(p, ts, 1, device=device)
    model.set_levels([1])
    sim = Simulator(model)
    st = model.state()
    sim.reset(st, [0], [[0.0, 0.0, 0.0]])
    rpy, _ = sim.euler(st)
    assert math.isclose(rpy.numpy()[0, 1], -math.radians(20.0), abs_tol=1e-4)
    z = st.pos.numpy()[0, 2]
    # height above the plane measured along its normal is close to the ride height
    assert abs(z * math.cos(math.radians(20.0)) - p.cg_height) < 0.01


@wp.kernel(enable_backward=False)
def _three_ray_casts(t: TerrainDataT, w: float, origins: wp.array(dtype=wp.vec3), dirs: wp.array(dtype=wp.vec3), length: float, out_a: wp.array(dtype=wp.vec4), out_b: wp.array(dtype=wp.vec4), out_c: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    out_a[i] = ray_cast_terrain(t, w, origins[i], dirs[i], length)
    out_b[i] = ray_cast_terrain_batched(t, w, origins[i], dirs[i], length)
    out_c[i] = ray_cast_terrain_culled_first(t, w, origins[i], dirs[i], length)


def test_batched_ray_casts_are_the_march_bit_for_bit():
    """``ray_cast_terrain_batched`` and ``ray_cast_terrain_culled_first`` (independent lookups) return the marching
    ray cast's depth and hit point bit for bit on rays of every kind: culled, ending above ground, crossing in each of
    the four segments, starting below ground; and the fused kernels built with them step the same states."""
    ts = named_terrain("train", "hmmwv", device="cpu")
    n = 20000
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.4, 0.4, (n, 2)) * [ts.size_x, ts.size_y]
    level = 60
    w = float(ts.level_weight(level))
    m = ts.level_map(level)
    fi, fj = m.world_to_index(xy[:, 0], xy[:, 1])
    z = m.heights[np.rint(fi).astype(int), np.rint(fj).astype(int)] + rng.uniform(-0.3, 1.5, n)  # near the ground
    origins = np.concatenate([xy, z[:, None]], 1).astype(np.float32)
    a = rng.uniform(0, 2 * np.pi, n)
    down = rng.uniform(0.2, 1.0, n)
    dirs = np.stack([np.cos(a) * np.sqrt(1 - down**2), np.sin(a) * np.sqrt(1 - down**2), -down], 1).astype(np.float32)
    arr = lambda x, dt: wp.array(x, dtype=dt, device="cpu")
    out_a, out_b, out_c = (wp.zeros(n, dtype=wp.vec4, device="cpu") for _ in range(3))
    length = 1.0
    wp.launch(_three_ray_casts, n, inputs=[ts.data, w, arr(origins, wp.vec3), arr(dirs, wp.vec3), length, out_a, out_b, out_c], device="cpu")
    ra, rb, rc = out_a.numpy(), out_b.numpy(), out_c.numpy()
    assert np.array_equal(ra, rb) and np.array_equal(ra, rc)
    depth = ra[:, 0]
    # every kind of ray occurred: no contact, a crossing in each quarter of the ray, the origin below ground
    s_hit = 1.0 - depth / length
    kinds = [np.sum(depth == 0.0), np.sum(depth == length)] + [np.sum((depth > 0) & (depth < length) & (s_hit > q) & (s_hit <= q + 0.25)) for q in (0.0, 0.25, 0.5, 0.75)]
    assert min(kinds) > 20, kinds
    # the whole fused step with each ray cast (CUDA's per-ray chassis contact, where the wheels' and the chassis' rays
    # all go through the ray cast)
    p, ts, model, _ = _scene("hmmwv", 6, "cpu")
    march = Simulator(model, chassis_groups=False)
    for name in ("batched", "culled_first"):
        start, sa, sb = _lockstep(model, p, ts, march, Simulator(model, ray_cast=name, chassis_groups=False), np.random.default_rng(5))
        for k in sa:
            assert np.array_equal(sa[k], sb[k]), (name, k)
        assert np.abs(sa["pos"] - start["pos"]).max() > 0.1
    with pytest.raises(ValueError, match="ray_cast"):
        Simulator(model, ray_cast="fast")


@pytest.mark.parametrize("preset", ["hmmwv", "v4w"])
def test_chassis_ray_groups_skipped_only_where_they_cannot_touch(preset):
    """Skipping a group of chassis rays while its box clears the terrain's block bound (the CPU's fused kernel) steps
    the states of testing every ray alone (``chassis_groups=False``, CUDA's kernel), bit for bit; the chassis did meet
    the rocks in these steps (without chassis contact the cars end elsewhere)."""
    p, ts, model, culled = _scene(preset, 48, "cpu")
    assert culled.chassis_groups
    untouched = Model(p, ts, 48, device="cpu")
    untouched.set_levels(np.linspace(30, 90, 48).astype(int))
    lift = np.float32([0.0, 0.0, 100.0])  # the chassis rays' anchors 100 m up (the tyres' sidewall rays stay)
    untouched.const.body_ray_from = wp.array(untouched.const.body_ray_from.numpy() + lift, dtype=wp.vec3, device="cpu")
    rng = np.random.default_rng(11)
    start, sa, sb = _lockstep(model, p, ts, culled, Simulator(model, chassis_groups=False), rng, steps=12)
    for k in sa:
        assert np.array_equal(sa[k], sb[k]), k
    _, sc, _ = _lockstep(untouched, p, ts, Simulator(untouched), Simulator(untouched), np.random.default_rng(11), steps=12)
    assert np.abs(sc["pos"] - sa["pos"]).max() > 1e-3
    assert np.abs(sa["pos"] - start["pos"]).max() > 0.1


def test_chassis_group_boxes_hold_every_ray_and_clear_often():
    """chassis_group_clear says "clear" only where every point of every ray of the group lies above the surface
    (checked on the rays' own end points and 8 points between, against the numpy reference heights), and says it
    for a share of cars at ride height over rough ground (the cull is worth its reads)."""
    from vwarp.terrain import reference
    from vwarp.vehicle.kernels import VehicleConst, chassis_group_clear

    @wp.kernel
    def clear_kernel(vc: VehicleConst, t: TerrainDataT, w: float, pos: wp.array(dtype=wp.vec3), rot: wp.array(dtype=wp.quat), out: wp.array2d(dtype=int)):
        i, g = wp.tid()
        out[i, g] = wp.where(chassis_group_clear(vc, t, w, pos[i], wp.quat_to_matrix(rot[i]), g), 1, 0)

    for preset in ("hmmwv", "v4w"):
        p, ts, model, _ = _scene(preset, 1, "cpu")
        level = 50
        w = float(ts.level_weight(level))
        n = 3000
        rng = np.random.default_rng(5)
        xy = rng.uniform(-0.45, 0.45, (n, 2)) * [ts.size_x, ts.size_y]
        ground = reference.height(ts.flat_map, ts.rugged_map, np.full(n, w), xy[:, 0], xy[:, 1])
        z = ground + p.cg_height + rng.uniform(-0.2, 0.5, n) * p.cg_height  # about the ride height
        axes = rng.normal(size=(n, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        ang = rng.uniform(-0.3, 0.3, n)
        quats = np.concatenate([axes * np.sin(ang / 2)[:, None], np.cos(ang / 2)[:, None]], 1)
        groups = model.const.body_group_range.numpy()
        out = wp.zeros((n, len(groups)), dtype=int, device="cpu")
        pos = np.concatenate([xy, z[:, None]], 1)
        wp.launch(clear_kernel, (n, len(groups)), inputs=[model.const, ts.data, w, wp.array(pos.astype(np.float32), dtype=wp.vec3), wp.array(quats.astype(np.float32), dtype=wp.quat), out], device="cpu")
        clear = out.numpy().astype(bool)
        probes = p.derived()["body_probes"]
        qv, qw = quats[:, :3], quats[:, 3:]

        def rotate(v):  # (n, 3) by each car's quaternion
            t = 2.0 * np.cross(qv, v)
            return v + qw * t + np.cross(qv, t)

        for g, (a, b) in enumerate(groups):
            for k in range(a, b):
                for s in np.linspace(0.0, 1.0, 10):
                    local = (1 - s) * probes[k, 0] + s * probes[k, 1]
                    pt = pos + rotate(np.broadcast_to(local, (n, 3)))
                    h = reference.height(ts.flat_map, ts.rugged_map, np.full(n, w), pt[:, 0], pt[:, 1])
                    assert np.all(pt[clear[:, g], 2] > h[clear[:, g]]), (preset, g, k)
        # the roof and sides clear nearly always, the belly often, and some groups do not (the test sees both)
        # every group is skipped for some of these cars (on level 50, at ride height: hmmwv 18-41 %), not for all
        assert clear.mean(axis=0).min() > 0.1 and not clear.all(), (preset, clear.mean(axis=0))


def test_state_in_and_out_must_differ(device):
    p, ts, model, sim = _scene("v4w", 1, device)
    st = model.state()
    with pytest.raises(ValueError, match="different"):
        sim.step(st, st, model.control())


def test_bad_fused_kernel_options_are_refused(device):
    p, ts, model, sim = _scene("v4w", 1, device)
    with pytest.raises(ValueError, match="register_cap"):
        Simulator(model, register_cap=100)
    with pytest.raises(ValueError, match="block_dim"):
        Simulator(model, block_dim=100)
    # the default register cap: the measured CUDA choice on a GPU, the compiler's (0, no extra module) on the CPU
    from vwarp.vehicle.fused import CUDA_DEFAULT_REGISTER_CAP

    assert Simulator(model).register_cap == (CUDA_DEFAULT_REGISTER_CAP if wp.get_device(device).is_cuda else 0)
    assert CUDA_DEFAULT_REGISTER_CAP in (168, 128, 96)


@pytest.mark.parametrize(
    "change, message",
    [(dict(mass=-1.0), "mass"), (dict(substep=0.003), "multiple"), (dict(cg_x=0.3), "between the axles"), (dict(susp_sag_fraction=1.5), "sag"),
     (dict(mass=True), "mass must be a positive finite number, got True")],
)
def test_bad_vehicle_params_are_refused(change, message):
    with pytest.raises(ValueError, match=message):
        vehicle_preset("v4w", **change)


def test_numpy_scalars_are_taken_as_floats():
    """A numpy scalar (a value read from an array) was refused as "not a positive finite number"; it is kept as a float."""
    p = vehicle_preset("v4w", mass=np.float32(3.0), wheel_radius=np.float64(0.07))
    assert type(p.mass) is float and p.mass == 3.0 and type(p.wheel_radius) is float and p.wheel_radius == 0.07


def test_too_long_substep_is_refused():
    with pytest.raises(ValueError, match="substep"):
        vehicle_preset("v4w", substep=0.01, control_dt=0.1).derived()


def test_unknown_preset_is_refused():
    with pytest.raises(ValueError, match="unknown vehicle preset"):
        vehicle_preset("tank")


def test_mass_scale_changes_the_sag(device):
    """Domain randomisation: a heavier car (mass scale 1.5) sags 1.5x as much spring compression."""
    p = vehicle_preset("v4w")
    fm = flat(6.0, 6.0, 61, 61)
    ts = TerrainSet.from_maps(fm, fm, 2, device=device)
    model = Model(p, ts, 2, device=device)
    model.mass_scale.assign(np.array([1.0, 1.5], dtype=np.float32))
    sim = Simulator(model)
    s0, s1, c = model.state(), model.state(), model.control()
    sim.reset(s0, [0, 1], np.zeros((2, 3)))
    for _ in range(40):
        sim.step(s0, s1, c)
        s0, s1 = s1, s0
    d = p.derived()
    spring = s0.susp.numpy() + d["susp_preload"]
    np.testing.assert_allclose(spring[1] / spring[0], 1.5, rtol=0.02)


@pytest.mark.parametrize("preset", ["v4w", "hmmwv"])
def test_reset_starts_a_heavier_car_in_equilibrium(preset, device):
    """With mass_scale 1.6 the reset compresses the springs for the scaled weight: standing still for
    0.5 s changes the suspension by < 15 % of the nominal static compression (the nominal car itself
    drifts ~4 % from the front/rear load split; before the fix the heavy car drifted ~90 %)."""
    p = vehicle_preset(preset)
    L = 12.0 if preset == "hmmwv" else 3.0
    ts = TerrainSet.from_maps(flat(L, L, 41, 41), flat(L, L, 41, 41), 2, device=device)
    model = Model(p, ts, 2, device=device)
    model.mass_scale.assign(np.array([1.0, 1.6], dtype=np.float32))
    sim = Simulator(model)
    s0, s1 = model.state(), model.state()
    sim.reset(s0, [0, 1], np.zeros((2, 3)))
    start = s0.susp.numpy().copy()
    for _ in range(5):
        sim.step(s0, s1, model.control())
        s0, s1 = s1, s0
    end = s0.susp.numpy()
    static = p.derived()["static_compression"]
    assert np.all(np.abs(end - start) < 0.15 * np.asarray(static)), (start, end, static)
    assert start[1].mean() > start[0].mean() * 1.3  # and it does start lower


@pytest.mark.parametrize("preset", ["v4w", "hmmwv"])
def test_parked_uphill_axle_loads_follow_rigid_statics(preset):
    """Parked facing uphill on 20 deg with the drag brake: the front axle carries m g (cos a * b - sin a * h_cg) / L
    within 3 %. The brake's reaction on the chassis puts the road's holding force at the CG's lever arm; without it
    (the force at hub height, arm h_cg - r) the front axle carried 9.5 % (hmmwv) / 10.7 % (v4w) more."""
    p = vehicle_preset(preset)
    a = math.radians(20.0)
    rig = validate._slope_rig(p, [20.0], "x", "cpu", 0.9)
    rig.reset([[0, 0, 0]])
    rig.command(0.0)
    rig.step(validate._steps(p, 4.0))
    load = rig.get("load")[0]
    expected = p.mass * GRAVITY * (math.cos(a) * (0.5 * p.wheelbase + p.cg_x) - math.sin(a) * p.cg_height) / p.wheelbase
    assert np.linalg.norm(rig.get("vel")[0]) < 1e-3  # parked
    assert abs((load[0] + load[1]) - expected) / expected < 0.03, (load[0] + load[1], expected)


@wp.kernel
def _z_plus_x(pos: wp.array(dtype=wp.vec3), loss: wp.array(dtype=float)):
    e = wp.tid()
    wp.atomic_add(loss, 0, pos[e][2] + pos[e][0])


def _reset_and_drive(mass_scale: float, weight: float, requires_grad: bool, device):
    """v4w reset at x = 1 m on a 20 deg plane at level weight ``weight``, then 0.3 s parked (the drag brake holds
    it); z + x of the CG. (Driving at half speed instead, the loss has a kink near mass scale 1 that a finite
    difference of step 0.01 straddles.)"""
    from vwarp.terrain import plane

    p = vehicle_preset("v4w")
    ts = TerrainSet.from_maps(flat(6.0, 6.0, 61, 61), plane(6.0, 6.0, 61, 61, slope_x=math.tan(math.radians(20.0))), 2, device=device)
    model = Model(p, ts, 1, device=device, requires_grad=requires_grad)
    model.level_weight.assign(np.array([weight], np.float32))
    model.mass_scale.assign(np.array([mass_scale], np.float32))
    sim = Simulator(model, differentiable=True)
    c = model.control()
    loss = wp.zeros(1, dtype=float, device=device, requires_grad=requires_grad)
    tape = wp.Tape()
    with tape:
        s = model.state()
        sim.reset(s, [0], [[1.0, 0.0, 0.0]])
        for _ in range(3):
            nxt = model.state()
            sim.step(s, nxt, c)
            s = nxt
        wp.launch(_z_plus_x, 1, inputs=[s.pos, loss], device=device)
    if not requires_grad:
        return float(loss.numpy()[0])
    tape.backward(loss)
    return float(model.mass_scale.grad.numpy()[0]), float(model.level_weight.grad.numpy()[0])


@wp.kernel
def _pose_loss(pos: wp.array(dtype=wp.vec3), omega: wp.array(dtype=wp.vec3), loss: wp.array(dtype=float)):
    e = wp.tid()
    wp.atomic_add(loss, 0, pos[e][2] + 0.3 * pos[e][0] + 0.1 * omega[e][1])


def test_chassis_groups_keep_the_tape_gradients():
    """The differentiable step's gradients (state, level weight, mass and friction scales) are the same bit for bit
    whether groups of chassis rays are skipped or every group is cast (boxes inflated past any bound), for cars pressed
    into rocks so that the belly and the tyres' sidewalls both touch. (The chassis loop once reused the sidewalls'
    variable names; in the differentiable module, where that loop is not unrolled, the adjoint of the last sidewall
    then read the force of whichever chassis ray ran first: 2 of these 32 cars' gradients off by up to 4.5 %.)"""
    p = vehicle_preset("v4w")
    ts = named_terrain("train", "v4w", device="cpu")
    n = 32
    rng = np.random.default_rng(4)
    poses = np.stack([rng.uniform(-0.3, 0.3, n) * ts.size_x, rng.uniform(-0.3, 0.3, n) * ts.size_y, rng.uniform(-3, 3, n)], 1)
    grads, touched = [], []
    for inflate in (False, True):
        model = Model(p, ts, n, device="cpu", requires_grad=True)
        model.set_levels(np.linspace(60, 99, n).astype(int))
        if inflate:
            half = model.const.body_group_half.numpy()
            model.const.body_group_half = wp.array(np.full_like(half, 1.0e3), dtype=wp.vec3, device="cpu")
        s = model.state()
        Simulator(model).reset(s, np.arange(n), poses)
        st = s.numpy()
        for k, v in st.items():
            getattr(s, k).assign(v)
        s.pos.assign((st["pos"] - np.float32([0.0, 0.0, 0.3 * p.cg_height])).astype(np.float32))  # pressed down
        c = model.control()
        c.speed.fill_(0.5 * p.max_speed)
        loss = wp.zeros(1, dtype=float, requires_grad=True)
        tape = wp.Tape()
        with tape:
            nxt = model.state()
            Simulator(model, differentiable=True).step(s, nxt, c)
            wp.launch(_pose_loss, n, inputs=[nxt.pos, nxt.omega, loss], device="cpu")
        tape.backward(loss)
        grads.append({k: a.grad.numpy().copy() for k, a in (("pos", s.pos), ("rot", s.rot), ("vel", s.vel), ("omega", s.omega), ("w", model.level_weight), ("m", model.mass_scale), ("f", model.friction_scale))})
        touched.append(nxt.pos.numpy().copy())
    assert np.array_equal(touched[0], touched[1])
    for k in grads[0]:
        assert np.all(np.isfinite(grads[0][k])) and np.array_equal(grads[0][k], grads[1][k]), k
    assert np.abs(grads[0]["f"]).max() > 0.0


def test_tape_differentiates_through_the_reset(device):
    """A reset recorded on the tape passes on how the start pose depends on the mass scale (static sag) and
    the level weight (the height and tilt of the ground under the car): both agree with central differences
    of the whole reset-and-park (without the reset's adjoint the tape's d/d mass is 16 % off)."""
    g_mass, g_weight = _reset_and_drive(1.0, 0.5, True, device)
    h = 1e-2
    fd_mass = (_reset_and_drive(1.0 + h, 0.5, False, device) - _reset_and_drive(1.0 - h, 0.5, False, device)) / (2 * h)
    fd_weight = (_reset_and_drive(1.0, 0.5 + h, False, device) - _reset_and_drive(1.0, 0.5 - h, False, device)) / (2 * h)
    assert g_mass == pytest.approx(fd_mass, rel=0.02) and fd_mass < -0.01
    assert g_weight == pytest.approx(fd_weight, rel=0.02) and fd_weight > 0.3


@pytest.mark.parametrize("share", [0.05, 0.5, 1.5])
def test_tyre_contact_force_is_continuous_at_first_touch(share, device):
    """One substep from a car lowered onto flat ground at 0.5 m/s with its tyres penetrating ``share`` x the
    damping depth: each wheel's normal load is k d + c v min(d / d_c, 1) (closed form), so it starts from zero
    at first touch instead of jumping to c v (the damper at full strength on contact: 19 N on the v4w, 2.4 times
    its static wheel load)."""
    from vwarp.vehicle.differentiable import substep_kernel

    p = vehicle_preset("v4w")
    d = p.derived()
    ts = TerrainSet.from_maps(flat(4.0, 4.0, 41, 41), flat(4.0, 4.0, 41, 41), 2, device=device)
    model = Model(p, ts, 1, device=device)
    sim = Simulator(model)
    s_in, s_out = model.state(), model.state()
    sim.reset(s_in, [0], [[0.0, 0.0, 0.0]])
    pos = s_in.pos.numpy()
    centre_z = pos[0, 2] + d["mounts"][:, 2] + s_in.susp.numpy()[0]  # the car is level on flat ground
    depth_c = d["contact_c_depth"]
    pos[0, 2] += (p.wheel_radius - centre_z).max() - share * depth_c  # the deepest tyre penetrates share * depth_c
    s_in.pos.assign(pos)
    v = 0.5
    s_in.vel.assign(np.array([[0.0, 0.0, -v]], np.float32))
    wp.launch(substep_kernel, 1, inputs=[model.const, ts.data, model.arrays, model.control().arrays, s_in.arrays, s_out.arrays], device=device)
    depth = p.wheel_radius - (pos[0, 2] + d["mounts"][:, 2] + s_in.susp.numpy()[0])
    assert depth.max() == pytest.approx(share * depth_c, rel=1e-3)
    expected = d["contact_k"] * depth + d["contact_c"] * v * np.minimum(depth / depth_c, 1.0)
    np.testing.assert_allclose(s_out.load.numpy()[0], expected, rtol=2e-3)
    if share < 0.1:
        assert expected.max() < 0.1 * d["contact_c"] * v


@pytest.mark.parametrize("preset", PRESETS)
def test_inertia_is_about_the_centroid_of_the_mass_model(preset):
    """The principal inertia is that of the body box (a 24^3 grid of point masses) and the four wheels (points at
    their rest positions) about the centroid of those masses, the point the dynamics treat as the CG (about the
    stated CG instead, the v4w's roll inertia came out 13 % high)."""
    p = vehicle_preset(preset)
    d = p.derived()
    n = 24
    u = (np.arange(n) + 0.5) / n - 0.5
    gx, gy, gz = np.meshgrid(u * p.body_length, u * p.body_width, u * p.body_height, indexing="ij")
    box = np.stack([gx.ravel(), gy.ravel(), gz.ravel() + p.ground_clearance + 0.5 * p.body_height - p.cg_height], 1)
    wheels = np.array([[x, y, d["z_wheel_rest"]] for x, y, _ in d["mounts"]])
    pts = np.vstack([box, wheels])
    w = np.concatenate([np.full(len(box), (p.mass - 4 * p.wheel_mass) / len(box)), np.full(4, p.wheel_mass)])
    r = pts - (w[:, None] * pts).sum(0) / w.sum()
    tensor = (w[:, None, None] * ((r * r).sum(1)[:, None, None] * np.eye(3) - r[:, :, None] * r[:, None, :])).sum(0)
    # the full tensor, products of inertia too: the hmmwv's CG ahead of the wheelbase centre leaves I_xz at 1.8 % of I_xx
    scale = np.diag(tensor)
    np.testing.assert_allclose(d["inertia"] / np.sqrt(np.outer(scale, scale)), tensor / np.sqrt(np.outer(scale, scale)), atol=0.01)
    if preset == "hmmwv":
        assert abs(d["inertia"][0, 2]) > 0.01 * scale[0]


def test_a_spinning_car_in_the_air_keeps_its_angular_momentum(device):
    """The hmmwv, high above the ground, its suspension settled, spun about its roll axis at 3 rad/s: no torque acts
    about the CG, so its angular momentum R I w (the full tensor) stays put (2 s: within 0.03 % here, the explicit
    gyroscopic term's error). With the products of inertia dropped from the kernels (a diagonal tensor, as before) it
    wandered by 3.6 %: the car's axes are not quite principal. (A torque-free spin does not depend on a mass scale.)"""
    mass_scale = 1.0
    from vwarp.vehicle.hostmath import quat_rotate

    p = vehicle_preset("hmmwv")
    ts = TerrainSet.from_maps(flat(40.0, 40.0, 9, 9), flat(40.0, 40.0, 9, 9), 2, device=device)
    model = Model(p, ts, 1, device=device)
    model.set_levels([0])
    model.mass_scale.assign(np.array([mass_scale], np.float32))
    sim = Simulator(model)
    s0, s1, c = model.state(), model.state(), model.control()
    sim.reset(s0, [0], [[0.0, 0.0, 0.0]])
    pos = s0.pos.numpy()
    pos[0, 2] += 50.0
    s0.pos.assign(pos)
    for _ in range(10):  # the wheels drop to their rebound stops and settle
        sim.step(s0, s1, c)
        s0, s1 = s1, s0
    inertia = mass_scale * p.derived()["inertia"]

    def momentum(s):
        q = s.rot.numpy()[0].astype(np.float64)
        w_body = quat_rotate(q * np.array([-1.0, -1.0, -1.0, 1.0]), s.omega.numpy()[0].astype(np.float64))
        return quat_rotate(q, inertia @ w_body)

    s0.omega.assign(np.array([quat_rotate(s0.rot.numpy()[0], np.array([3.0, 0.0, 0.0]))], np.float32))
    start = momentum(s0)
    drift = 0.0
    for _ in range(20):
        sim.step(s0, s1, c)
        s0, s1 = s1, s0
        drift = max(drift, np.linalg.norm(momentum(s0) - start) / np.linalg.norm(start))
    assert drift < 2e-3, drift


def test_a_rock_wall_beside_the_wheels_stops_them(device):
    """A car sliding sideways at 0.6 m/s towards a wall 2 mm beside its left tyres' faces (a narrow-bodied v4w,
    so that only the wheels can touch it): the sidewall rays stop the tyres within a few mm of the wall's face
    (closest approach of the wheel centres, sampled every 10 ms: 20 mm, half-width 22.5 mm). Without them the
    centres reached the face (0.15 mm; at 1 m/s 25 mm through it): the rim rays lie in the wheel plane."""
    import dataclasses

    p = dataclasses.replace(vehicle_preset("v4w"), body_width=0.12, control_dt=0.01)  # 10 ms control steps: samples
    n = 401  # 1 cm cells over 4 m: grid y = -2 + 0.01 j
    y = np.linspace(-2.0, 2.0, n)
    wall = np.where(y >= 0.13 - 1e-6, 0.15, 0.0).astype(np.float32)[None, :].repeat(n, 0)
    from vwarp.terrain import ElevationMap

    ts = TerrainSet.from_maps(flat(4.0, 4.0, n, n), ElevationMap(wall, 4.0, 4.0), 2, device=device)
    model = Model(p, ts, 1, device=device)
    model.set_levels([1])
    sim = Simulator(model)
    s0, s1, c = model.state(), model.state(), model.control()
    sim.reset(s0, [0], [[0.0, 0.0, 0.0]])
    s0.vel.assign(np.array([[0.0, 0.6, 0.0]], np.float32))
    d = p.derived()
    centre_z = float(s0.pos.numpy()[0, 2] + d["mounts"][0, 2] + s0.susp.numpy()[0, 0])
    face = 0.12 + 0.01 * centre_z / 0.15  # where the wall's one-cell ramp reaches the wheel centres' height
    gap0 = face - (0.5 * p.track + 0.5 * p.wheel_width)
    assert 0.0 < gap0 < 0.003
    closest = np.inf
    for _ in range(100):
        sim.step(s0, s1, c)
        s0, s1 = s1, s0
        closest = min(closest, face - (s0.pos.numpy()[0, 1] + 0.5 * p.track))  # the car stays level: left wheel centres
    assert closest > 0.6 * 0.5 * p.wheel_width, (closest, 0.5 * p.wheel_width)
    assert np.abs(s0.vel.numpy()[0]).max() < 0.05


@pytest.mark.parametrize("preset", PRESETS)
def test_reset_on_a_slope_is_the_same_facing_up_or_down(preset, device):
    """On a 25 deg plane the car starts at its ride height above the plane facing uphill and downhill alike: the
    CG's height above the plane along its normal is the same both ways. (The plane's height was taken under the
    wheels' centroid, which lies cg_x behind the CG: the hmmwv, cg_x 0.25 m, started 143 mm above the ground
    facing downhill and 26 mm into it facing uphill.)"""
    from vwarp.terrain import plane

    p = vehicle_preset(preset)
    L = 12 * p.wheelbase
    slope = math.radians(25.0)
    ts = TerrainSet.from_maps(flat(L, L, 121, 121), plane(L, L, 121, 121, slope_x=math.tan(slope)), 2, device=device)
    model = Model(p, ts, 2, device=device)
    model.set_levels([1, 1])
    sim = Simulator(model)
    st = model.state()
    sim.reset(st, [0, 1], [[0.0, 0.0, 0.0], [0.0, 0.0, math.pi]])
    z = st.pos.numpy()[:, 2].astype(np.float64)  # the plane passes through z = 0 at x = 0
    above = z * math.cos(slope)
    assert abs(above[0] - above[1]) < 1e-3, above


def test_pulling_away_from_rest_is_differentiable_in_the_mass(device):
    """From rest on flat ground, d(x after 0.5 s)/d(mass scale) of the tape agrees with central differences down
    to a step of 1e-3. (The forward speed at rest is round-off of either sign, and a negative one engaged the brake
    against the throttle for a substep: x jumped between mass scales 0.9999 and 1, and the differences grew as
    1/h, -0.36 at h = 1e-3 against the tape's -0.013.)"""
    p = vehicle_preset("v4w")

    def run(mass_scale: float, requires_grad: bool):
        m = flat(15.0, 15.0, 601, 9)
        ts = TerrainSet.from_maps(m, m, 2, device=device)
        model = Model(p, ts, 1, device=device, requires_grad=requires_grad)
        sim = Simulator(model, differentiable=requires_grad)
        s = model.state()
        sim.reset(s, [0], [[-0.33, 0.0, 0.0]])
        model.mass_scale.assign(np.array([mass_scale], np.float32))  # after the reset: the car settles as it pulls away
        c = model.control()
        c.speed.assign(np.array([0.4], np.float32))
        tape = wp.Tape()
        with tape:
            states = [s]
            for _ in range(5):
                states.append(model.state())
                sim.step(states[-2], states[-1], c)
        if not requires_grad:
            return float(states[-1].pos.numpy()[0, 0])
        seed = np.zeros((1, 3), np.float32)
        seed[0, 0] = 1.0
        tape.backward(grads={states[-1].pos: wp.array(seed, dtype=wp.vec3, device=device)})
        return float(model.mass_scale.grad.numpy()[0])

    g = run(1.0, True)
    for h in (1e-2, 1e-3):
        fd = (run(1.0 + h, False) - run(1.0 - h, False)) / (2 * h)
        assert fd == pytest.approx(g, rel=0.05), (h, fd, g)
    assert g < -0.005


def test_a_wheel_at_a_step_corner_gets_the_resultant_of_its_rays(device):
    """A front wheel pressed at rest into the corner of a 2 r step (the vertical rim ray on the floor, a forward ray
    on the face): one substep's horizontal push on the chassis and axial force on the wheel are the resultant of the
    two ray springs, k d1 n_floor + fn2 n_face (fn2 = the load less the floor ray's). (The sum of the springs along
    their mean normal was applied instead: up to 26 % too much, the face's push and lift over-counted.)"""
    p0 = vehicle_preset("v4w")
    p = p0.replace(control_dt=p0.substep, body_length=p0.wheelbase + 0.8 * p0.wheel_radius)
    r, dt = p.wheel_radius, p.substep
    H, L, n = 2 * r, 2.0, 2001  # 1 mm cells, the step's face between x = -1 mm and 0
    xs = np.linspace(-L / 2, L / 2, n)
    from vwarp.terrain import ElevationMap

    h = (np.where(xs >= 0.0, H, 0.0)[:, None] * np.ones((1, 9))).astype(np.float32)
    ts = TerrainSet.from_maps(flat(L, L, n, 9), ElevationMap(h, L, L), 2, device=device)
    d = p.derived()
    d1 = 0.003
    zc = r - d1  # the vertical ray's penetration of the floor
    face_x = -0.001 + 0.001 * zc / H
    overlap = np.linspace(0.0005, 0.009, 35)  # below 0.134 r only the forward ray reaches the face
    N = len(overlap)
    model = Model(p, ts, N, device=device)
    model.set_levels([1] * N)
    sim = Simulator(model)
    s0, s1, c = model.state(), model.state(), model.control()
    sim.reset(s0, np.arange(N), np.zeros((N, 3), np.float32))
    comp = d["static_compression"][0]
    pos = np.zeros((N, 3), np.float32)
    pos[:, 0] = face_x - r + overlap - d["mounts"][0, 0]
    pos[:, 2] = zc - d["z_wheel_rest"]
    s0.pos.assign(pos)
    s0.rot.assign(np.tile([0.0, 0.0, 0.0, 1.0], (N, 1)).astype(np.float32))
    s0.vel.zero_()
    s0.omega.zero_()
    s0.susp.assign(np.full((N, 4), comp, np.float32))
    s0.susp_rate.zero_()
    sim.step(s0, s1, c)
    load = s1.load.numpy()[:, 0].astype(np.float64)
    fx = s1.vel.numpy()[:, 0] * p.mass / dt / 2  # per front wheel
    f_axial = p.unsprung_mass * s1.susp_rate.numpy()[:, 0] / dt + d["susp_k"][0] * (comp + d["susp_preload"][0])
    n_face = np.array([-H / 0.001, 1.0]) / np.hypot(H / 0.001, 1.0)
    fn1 = d["contact_k"] * d1
    fn2 = load - fn1
    both = fn2 > 1.0  # where both rays press (the face's ray meets it at some overlaps only: RESULTS.md, session 18)
    assert both.sum() >= 2, fn2
    np.testing.assert_allclose(fx[both], fn2[both] * n_face[0], rtol=0.02)
    np.testing.assert_allclose(f_axial[both], fn1 + fn2[both] * n_face[1], rtol=0.02)


@pytest.mark.parametrize("preset, x_over_length", [("v4w", 0.15), ("v4w", -0.35), ("hmmwv", 0.15), ("hmmwv", -0.15)])
def test_a_rock_under_the_belly_holds_the_body(preset, x_over_length, device):
    """A square rock (side 0.15 x body length, as high as clearance + travel) between the wheels, off the car's middle:
    lowered onto it, the car rests on its belly over the rock (within 0.1 x clearance of the rock's top) instead of
    the rock passing into the body between the chassis probes (the 4 x 2 grid let it sink 40 mm into the v4w, 250 mm
    into the hmmwv, the wheels carrying the car). Rocks narrower than the probes' spacing still pass between them."""
    from vwarp.terrain import ElevationMap
    from vwarp.vehicle.hostmath import quat_rotate

    p = vehicle_preset(preset)
    L = 16 * p.wheelbase
    n = min(int(L / (0.1 * p.wheel_radius)) + 1, 1201)
    g = np.linspace(-L / 2, L / 2, n)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    xr, side = x_over_length * p.body_length, 0.15 * p.body_length
    height = p.ground_clearance + p.susp_travel
    rock = np.where((np.abs(gx - xr) <= side / 2) & (np.abs(gy) <= side / 2), height, 0.0).astype(np.float32)
    model = Model(p, TerrainSet.from_maps(flat(L, L, n, n), ElevationMap(rock, L, L), 2, device=device), 1, device=device)
    model.set_levels([1])
    sim = Simulator(model)
    a, b = model.state(), model.state()
    sim.reset(a, [0], [[0.0, 0.0, 0.0]])
    pos = a.pos.numpy()
    pos[0, 2] = height + (p.cg_height - p.ground_clearance) + 0.01 * p.wheel_radius  # belly just above the rock's top
    a.pos.assign(pos)
    for _ in range(30):
        sim.step(a, b, model.control())
        a, b = b, a
    belly = a.pos.numpy()[0] + quat_rotate(a.rot.numpy()[0], np.array([xr, 0.0, p.ground_clearance - p.cg_height]))
    assert height - belly[2] < 0.1 * p.ground_clearance, (height - belly[2], 0.1 * p.ground_clearance)


@pytest.mark.parametrize("yaw_deg", [0.0, 45.0, 120.0])
def test_reset_on_ground_tilted_both_ways_lies_in_the_plane(yaw_deg, device):
    """On a plane sloping 20 deg along x and 15 deg along y the reset's body z axis is the plane's normal (within 0.05
    deg) at any heading: the roll is the cross slope in the pitched frame (atan of the cross slope itself left it
    0.3-0.9 deg off, the tyres unevenly loaded)."""
    from vwarp.terrain import plane
    from vwarp.vehicle.hostmath import quat_rotate

    p = vehicle_preset("hmmwv")
    L = 12 * p.wheelbase
    sx, sy = math.tan(math.radians(20.0)), math.tan(math.radians(15.0))
    ts = TerrainSet.from_maps(flat(L, L, 121, 121), plane(L, L, 121, 121, slope_x=sx, slope_y=sy), 2, device=device)
    model = Model(p, ts, 1, device=device)
    model.set_levels([1])
    st = model.state()
    Simulator(model).reset(st, [0], [[0.0, 0.0, math.radians(yaw_deg)]])
    ez = quat_rotate(st.rot.numpy()[0].astype(np.float64), [0.0, 0.0, 1.0])
    normal = np.array([-sx, -sy, 1.0]) / math.sqrt(1.0 + sx * sx + sy * sy)
    assert math.degrees(math.acos(min(1.0, float(ez @ normal)))) < 0.05


def test_differentiable_simulator_refreshes_stale_lookup_shortcuts(device):
    """A map whose ``requires_grad`` is turned on after the terrain was built would keep its lookup shortcut (the rugged
    heights' per-cell copy, the uniform friction's value) and so get no gradient: a differentiable Simulator recomputes
    the flags first; the fused one leaves them."""
    ts = named_terrain("train", "v4w", device=device)
    assert ts.data.quad_ready == 1 and ts.data.friction_uniform == 1
    model = Model(vehicle_preset("v4w"), ts, 2, device=device, requires_grad=True)
    ts.rugged.requires_grad = True
    ts.friction.requires_grad = True
    Simulator(model)
    assert ts.lookup_flags_stale() and ts.data.quad_ready == 1
    Simulator(model, differentiable=True)
    assert not ts.lookup_flags_stale()
    assert ts.data.quad_ready == 0 and ts.data.friction_uniform == 0 and ts.data.flat_zero == 1
