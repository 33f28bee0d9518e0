"""The navigation env on the CPU device: observations, reward terms, termination, resets, the rsl-rl contract."""

import math

import numpy as np
import pytest
import torch
import warp as wp

from vwarp.env import task as T
from vwarp.env.nav_env import TerrainNavEnv
from vwarp.terrain import TerrainSet, flat, named_terrain

N = 8


@pytest.fixture(scope="module")
def flat_env():
    fm = flat(40.0, 40.0, 41, 41)
    ts = TerrainSet.from_maps(fm, fm, num_levels=10, device="cpu")
    return TerrainNavEnv(N, preset="hmmwv", terrain=ts, device="cpu", encoder=False, seed=3)


def _quat_yaw(yaw):
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], dtype=np.float32)


def _quat_rpy(roll, pitch, yaw):
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], dtype=np.float32)


def _place(env, pos, rot, vel=None, goals=None):
    env.state.pos.assign(np.asarray(pos, dtype=np.float32))
    env.state.rot.assign(np.asarray(rot, dtype=np.float32))
    env.state.vel.assign(np.zeros((env.num_envs, 3), np.float32) if vel is None else np.asarray(vel, dtype=np.float32))
    if goals is not None:
        env.goals.copy_(torch.as_tensor(np.asarray(goals, dtype=np.float32)))


def test_heading_error_sign_and_wrap(flat_env):
    env = flat_env
    yaws = np.array([0.0, 0.0, math.pi / 2, 3.0, -3.0, 0.0, 0.0, 0.0])
    goals = np.array([[10, 0], [0, 10], [10, 0], [-10, 0.5], [-10, -0.5], [0, -10], [-10, 0.001], [-10, -0.001]], dtype=np.float32)
    _place(env, np.zeros((N, 3)), np.stack([_quat_yaw(y) for y in yaws]), goals=goals)
    env._evaluate_step()
    he = env.heading_error.numpy() * math.pi
    bearing = np.arctan2(goals[:, 1], goals[:, 0])
    expected = (bearing - yaws + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(he, expected, atol=1e-5)
    assert he[1] > 0  # goal to the left: positive error (steer left)
    assert he[5] < 0
    assert abs(he[3]) < 0.2 and abs(he[4]) < 0.2  # wrap-around near +-pi
    assert np.all(np.abs(env.heading_error.numpy()) <= 1.0)


def test_speed_normalisation(flat_env):
    env = flat_env
    vmax = env.params.max_speed
    vx = np.array([0.0, 1.0, -1.0, vmax, -vmax, 2 * vmax, -3 * vmax, 0.5 * vmax])
    vel = np.stack([vx, np.zeros(N), np.zeros(N)], 1)
    _place(env, np.zeros((N, 3)), np.stack([_quat_yaw(0.0)] * N), vel=vel, goals=np.ones((N, 2)) * 10)
    env._evaluate_step()
    np.testing.assert_allclose(env.speed_obs.numpy(), np.clip(vx / vmax, -1, 1), atol=1e-6)


def test_reward_terms_against_hand_computation(flat_env):
    env = flat_env
    r = env.task.reward
    goals = np.tile([[10.0, 0.0]], (N, 1))
    pos = np.zeros((N, 3), np.float32)
    pos[:, 0] = [0.0, 0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0]
    rot = np.stack([_quat_yaw(0.0)] * N)
    rot[2] = _quat_rpy(math.radians(40.0), 0.0, 0.0)  # 10 deg of roll beyond the threshold
    rot[3] = _quat_rpy(0.0, math.radians(-35.0), 0.0)
    _place(env, pos, rot, goals=goals)
    prev = np.full(N, 10.0, np.float32)
    prev[0] = 10.5  # moved 0.5 m toward the goal
    prev[1] = 10.005  # moved 5 mm: stuck
    prev[5] = 3.2  # arrived within 4 m (success)
    env.prev_dist.copy_(torch.as_tensor(prev))
    steps = np.full(N, 5, np.int64)
    steps[4] = env.max_episode_length  # time-out at this step
    buf = env.episode_length_buf
    env.episode_length_buf = torch.as_tensor(steps)  # assigned, as rsl-rl's init_at_random_ep_len does
    assert env.episode_length_buf is buf  # copied into the buffer the kernels read
    env._evaluate_step()
    rew = env.reward_buf.numpy()
    d = np.array([10.0] * 5 + [3.0] + [10.0] * 2)
    dd = prev - d
    expected = r.progress_weight * dd - r.stuck_penalty * (dd < r.stuck_distance)
    expected[2] -= r.rollover_weight * math.radians(10.0)
    expected[3] -= r.rollover_weight * math.radians(5.0)
    expected[4] -= r.timeout_distance_weight * 10.0 + r.timeout_penalty
    np.testing.assert_allclose(rew, expected, rtol=1e-4, atol=1e-3)
    assert rew[0] == pytest.approx(25.0, abs=1e-3)  # 50 * 0.5 m
    assert rew[1] == pytest.approx(50 * 0.005 - 10.0, abs=1e-3)
    np.testing.assert_array_equal(env.success_buf.numpy(), [0, 0, 0, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(env.timeout_buf.numpy(), [0, 0, 0, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(env.done_buf.numpy(), [0, 0, 0, 0, 1, 1, 0, 0])


def test_original_rollover_form():
    tc = T.task_const(T.task_config("hmmwv", reward=T.RewardConfig(rollover="original")), 4.0, 0.5, 0.1, 30.0, 30.0)
    out = wp.zeros(1, dtype=float, device="cpu")

    @wp.kernel
    def k(tc: T.TaskConst, a: float, out: wp.array(dtype=float)):
        out[0] = T.rollover_penalty(tc, a)

    a = math.radians(45.0)
    wp.launch(k, 1, inputs=[tc, a, out], device="cpu")
    assert out.numpy()[0] == pytest.approx(20.0 * (a / math.radians(30.0)) * (a - math.radians(30.0)), rel=1e-5)


def test_flip_and_out_of_map_terminate():
    fm = flat(40.0, 40.0, 41, 41)
    ts = TerrainSet.from_maps(fm, fm, num_levels=10, device="cpu")
    env = TerrainNavEnv(N, preset="hmmwv", terrain=ts, device="cpu", encoder=False, seed=3, task=T.task_config("hmmwv", reward=T.RewardConfig(early_end="rest_of_episode")))
    pos = np.zeros((N, 3), np.float32)
    pos[1, 0] = 25.0  # outside the 40 m map
    rot = np.stack([_quat_yaw(0.0)] * N)
    rot[0] = _quat_rpy(math.radians(120.0), 0.0, 0.0)  # over
    rot[2] = _quat_rpy(math.radians(80.0), 0.0, 0.3)  # on its side: past the 75 deg flip tilt
    rot[3] = _quat_rpy(0.0, math.radians(-70.0), 0.0)  # steep, still on its wheels
    _place(env, pos, rot, goals=np.tile([[10.0, 0.0]], (N, 1)))
    env.prev_dist.fill_(10.0)
    env.episode_length_buf.fill_(3)
    env._evaluate_step()
    np.testing.assert_array_equal(env.flipped_buf.numpy()[:4], [1, 0, 1, 0])
    np.testing.assert_array_equal(env.out_buf.numpy()[:2], [0, 1])
    np.testing.assert_array_equal(env.done_buf.numpy(), [1, 1, 1, 0, 0, 0, 0, 0])
    # an early end is charged the rest of the episode: stuck and tilted until the timeout, then the
    # timeout penalty (the original has no flip / out-of-map termination)
    r, rew = env.task.reward, env.reward_buf.numpy()
    remaining = env.max_episode_length - 3
    d = np.array([10.0, 15.0, 10.0, 10.0])
    step = r.progress_weight * (10.0 - d) - r.stuck_penalty  # this step: no progress (stuck), moved away for env 1
    def tilt(a):
        return r.rollover_weight * max(abs(a) - r.rollover_threshold, 0.0)
    rpy = [(math.radians(120.0), 0.0), (0.0, 0.0), (math.radians(80.0), 0.0), (0.0, math.radians(-70.0))]
    exp = step - np.array([tilt(ro) + tilt(pi) for ro, pi in rpy])
    for i in (0, 1, 2):
        exp[i] -= remaining * (r.stuck_penalty + tilt(rpy[i][0]) + tilt(rpy[i][1])) + r.timeout_distance_weight * d[i] + r.timeout_penalty
    np.testing.assert_allclose(rew[:4], exp, rtol=1e-4)
    assert rew[0] < -1000 and rew[3] > -100  # flipped vs still on its wheels


def test_early_end_default_charges_the_timeout_penalty(flat_env):
    env = flat_env
    r = env.task.reward
    assert r.early_end == "timeout"
    rot = np.stack([_quat_yaw(0.0)] * N)
    rot[0] = _quat_rpy(math.radians(120.0), 0.0, 0.0)
    _place(env, np.zeros((N, 3)), rot, goals=np.tile([[10.0, 0.0]], (N, 1)))
    env.prev_dist.fill_(10.0)
    env.episode_length_buf.fill_(3)
    env._evaluate_step()
    tilt = r.rollover_weight * (math.radians(120.0) - r.rollover_threshold)
    expected = -r.stuck_penalty - tilt - (r.timeout_distance_weight * 10.0 + r.timeout_penalty)
    assert env.reward_buf.numpy()[0] == pytest.approx(expected, rel=1e-5)
    assert env.reward_buf.numpy()[1] == pytest.approx(-r.stuck_penalty, rel=1e-5)


def test_early_end_none_charges_nothing_extra():
    fm = flat(40.0, 40.0, 41, 41)
    ts = TerrainSet.from_maps(fm, fm, num_levels=4, device="cpu")
    task = T.task_config("hmmwv", reward=T.RewardConfig(early_end="none", flip_penalty=7.0))
    env = TerrainNavEnv(2, preset="hmmwv", terrain=ts, device="cpu", encoder=False, task=task)
    rot = np.stack([_quat_rpy(math.radians(120.0), 0.0, 0.0), _quat_yaw(0.0)])
    _place(env, np.zeros((2, 3)), rot, goals=np.tile([[10.0, 0.0]], (2, 1)))
    env.prev_dist.fill_(10.0)
    env.episode_length_buf.fill_(3)
    env._evaluate_step()
    r = task.reward
    tilt = r.rollover_weight * (math.radians(120.0) - r.rollover_threshold)
    np.testing.assert_allclose(env.reward_buf.numpy(), [-r.stuck_penalty - tilt - 7.0, -r.stuck_penalty], rtol=1e-5)
    with pytest.raises(ValueError, match="early_end"):
        T.RewardConfig(early_end="sometimes")


def test_fixed_level_and_seed_are_checked():
    """A fractional or boolean fixed level was played as its integer part; a seed beyond int32 wrapped onto another
    seed's episodes (2**32 gave seed 0's): both are refused (every int32 seed keeps its episodes)."""
    fm = flat(40.0, 40.0, 41, 41)
    ts = TerrainSet.from_maps(fm, fm, num_levels=4, device="cpu")
    for bad in (2.5, True):
        with pytest.raises(TypeError, match="fixed_level must be an integer"):
            TerrainNavEnv(2, preset="hmmwv", terrain=ts, device="cpu", encoder=False, fixed_level=bad)
    with pytest.raises(TypeError, match="seed must be an integer"):
        TerrainNavEnv(2, preset="hmmwv", terrain=ts, device="cpu", encoder=False, seed=1.5)
    with pytest.raises(ValueError, match="seed must fit in 32 bits"):
        TerrainNavEnv(2, preset="hmmwv", terrain=ts, device="cpu", encoder=False, seed=2**32)
    goals = {sd: TerrainNavEnv(2, preset="hmmwv", terrain=ts, device="cpu", encoder=False, fixed_level=np.int64(1), seed=sd).goals.clone() for sd in (0, -1, 2**31 - 1)}
    assert not torch.equal(goals[-1], goals[0]) and not torch.equal(goals[2**31 - 1], goals[0])


def test_timeouts_reported_only_when_not_terminal():
    fm = flat(40.0, 40.0, 41, 41)
    ts = TerrainSet.from_maps(fm, fm, num_levels=4, device="cpu")
    env = TerrainNavEnv(2, preset="hmmwv", terrain=ts, device="cpu", encoder=False, task=T.task_config("hmmwv", episode_time=0.3))
    zero = torch.zeros(2, 2)
    outs = [env.step(zero) for _ in range(3)]
    _, _, dones, extras = outs[-1]
    assert dones.tolist() == [1, 1]
    assert extras["time_outs"].tolist() == [False, False]  # the paper's timeout is terminal
    env.set_timeout_is_terminal(False)
    outs = [env.step(zero) for _ in range(3)]
    assert outs[-1][3]["time_outs"].tolist() == [True, True]


def test_stuck_end_charges_the_discounted_rest_of_a_stuck_episode():
    """Training's stuck ending: a car standing still ends as stuck after stuck_end_time, charged what staying there to
    the timeout would cost, discounted (closed form); a car that keeps gaining does not; it is terminal, never a
    time-out; with the default task (off) the same standing car runs on."""
    fm = flat(40.0, 40.0, 41, 41)
    ts = TerrainSet.from_maps(fm, fm, num_levels=4, device="cpu")
    gamma, window = 0.99, 1.0
    task = T.task_config("hmmwv", reward=T.RewardConfig(stuck_end_time=window, stuck_end_discount=gamma))
    env = TerrainNavEnv(2, preset="hmmwv", terrain=ts, device="cpu", encoder=False, task=task, fixed_level=0)
    off = TerrainNavEnv(2, preset="hmmwv", terrain=ts, device="cpu", encoder=False, fixed_level=0)
    r, steps = task.reward, int(round(window / env.dt))
    act = torch.tensor([[0.0, 0.0], [0.0, 0.0]])
    for k in range(1, steps + 1):
        speed = torch.zeros(2)
        speed[1] = 1.0  # env 1 drives at the goal (its start faces it)
        act[:, 1] = speed
        dist_before = env.dist.clone()
        _, rew, done, extras = env.step(act)
        _, _, done_off, _ = off.step(torch.zeros(2, 2))
        if k < steps:
            assert done.tolist() == [0, 0] and not env.stuck_buf.any()
    assert done.tolist() == [1, 0] and env.stuck_buf.tolist() == [True, False]
    assert extras["time_outs"].tolist() == [False, False]
    assert done_off.tolist() == [0, 0]
    d = float(dist_before[0])  # the car stood still: the distance of the step before is the one charged
    remaining = env.max_episode_length - steps
    rest = r.stuck_penalty * gamma * (1 - gamma**remaining) / (1 - gamma) + gamma**remaining * (r.timeout_distance_weight * d + r.timeout_penalty)
    assert float(rew[0]) == pytest.approx(-r.stuck_penalty - rest, rel=1e-3, abs=0.05)
    env.episode_length_buf = torch.full((2,), 150, dtype=torch.int64)  # rsl-rl's random initial lengths
    _, _, done, _ = env.step(torch.zeros(2, 2))
    assert done.tolist() == [0, 0]  # the stuck window starts at the assigned length, not at step 0
    with pytest.raises(ValueError, match="stuck_end_time"):
        T.RewardConfig(stuck_end_time=-1.0)


def test_reset_touches_only_resetting_envs(flat_env):
    env = flat_env
    env.reset()
    for _ in range(3):
        env.step(torch.tensor([[0.2, 0.5]] * N))
    before = {k: v.copy() for k, v in env.state.numpy().items()}
    goals_before = env.goals.clone()
    mask = torch.zeros(N, dtype=torch.bool)
    mask[[1, 4]] = True
    env._reset_where(mask)
    after = env.state.numpy()
    for k in before:
        for e in range(N):
            if e in (1, 4):
                continue
            np.testing.assert_array_equal(before[k][e], after[k][e], err_msg=f"{k} env {e}")
    assert torch.equal(env.goals[~mask], goals_before[~mask])
    assert env.episode_length_buf[mask].tolist() == [0, 0]
    assert not np.allclose(before["pos"][1], after["pos"][1])


def test_start_and_goal_geometry_hmmwv(flat_env):
    env = flat_env
    env.reset()
    start = env._poses[:, :2].numpy()
    goal = env.goals.numpy()
    np.testing.assert_allclose(np.linalg.norm(start, axis=1), 10.5, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(goal, axis=1), 10.5, rtol=1e-5)
    assert np.all(np.linalg.norm(goal - start, axis=1) >= 20.0 - 1e-3)
    # facing the centre
    yaw = env._poses[:, 2].numpy()
    facing = np.stack([np.cos(yaw), np.sin(yaw)], 1)
    np.testing.assert_allclose((facing * -start).sum(1) / 10.5, 1.0, atol=1e-5)


def test_non_finite_actions_raise_naming_the_envs(flat_env):
    a = torch.zeros(N, 2)
    a[3, 1] = float("nan")
    a[6, 0] = float("inf")
    with pytest.raises(ValueError, match=r"env\(s\) \[3, 6\]"):
        flat_env.step(a)


def test_out_of_range_actions_are_clipped(flat_env):
    env = flat_env
    env.step(torch.tensor([[5.0, -7.0]] * N))
    np.testing.assert_allclose(env.control.steer.numpy(), env.params.max_steer, rtol=1e-6)
    np.testing.assert_allclose(env.control.speed.numpy(), -env.params.max_speed, rtol=1e-6)


def test_random_actions_stay_finite():
    env = TerrainNavEnv(64, preset="v4w", device="cpu", encoder=False, seed=1)
    g = torch.Generator().manual_seed(0)
    for _ in range(400):
        obs, rew, done, extras = env.step(torch.rand(64, 2, generator=g) * 2 - 1)
        assert torch.isfinite(rew).all()
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["patch"]).all()
    assert int(env.level_episodes.sum()) > 64  # episodes ended and were counted per level


@pytest.mark.parametrize("threads", [1, 2])
def test_encoder_layout_follows_the_thread_count(threads):
    """fp32 on the CPU: channels-last weights with more than one torch thread, NCHW with one; the latents
    match the original encoder's either way (float rounding only)."""
    from vwarp.encoders.swae import encode

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        env = TerrainNavEnv(4, preset="hmmwv", device="cpu", encoder_precision="fp32", seed=2)
    finally:
        torch.set_num_threads(before)
    w = env._inference_encoder.conv[1][0].weight
    assert w.is_contiguous(memory_format=torch.channels_last) == (threads > 1) == env.encoder_channels_last
    assert not (threads > 1 and w.is_contiguous())  # NHWC is not NCHW for 32 input channels
    assert torch.allclose(env.latent, encode(env.encoder, env.patches.out_torch), atol=1e-5)


def test_cpu_threads_give_the_same_episodes():
    """An env whose simulator and patch cutter run in two CPU threads (``cpu_threads=2``) steps through the
    same states, patches, rewards and resets as one on a single thread; a bad count is refused."""
    def run(threads):
        env = TerrainNavEnv(num_envs=9, preset="v4w", device="cpu", seed=5, encoder=False, cpu_threads=threads)
        assert env.cpu_threads == threads and env.sim.cpu_threads == threads and env.patches.cpu_threads == threads
        env.reset()
        g = torch.Generator().manual_seed(1)
        out = []
        for _ in range(30):
            obs, rew, done, _ = env.step(torch.rand(9, 2, generator=g) * 2 - 1)
            out.append((obs["policy"].clone(), env.patches.out_torch.clone(), rew.clone(), done.clone()))
        return out, env.state.numpy()

    (a, sa), (b, sb) = run(1), run(2)
    for x, y in zip(a, b):
        assert all(torch.equal(u, v) for u, v in zip(x, y))
    assert all(np.array_equal(sa[k], sb[k]) for k in sa)
    assert float(a[-1][1].abs().max()) > 0.1  # real patches, not zeros
    with pytest.raises(ValueError, match="cpu_threads"):
        TerrainNavEnv(num_envs=2, preset="v4w", device="cpu", encoder=False, cpu_threads=0)


@pytest.mark.parametrize("preset, size, says", [("hmmwv", 2.88, "circle_radius"), ("v4w", 2.0, "course_half_length")])
def test_starts_and_goals_beyond_the_map_are_refused(preset, size, says):
    """The hmmwv's start/goal circle (radius 10.5 m) on a 2.88 m map, the v4w's course (x = +-1.2 m) on a 2 m map:
    refused with what to change (before, every episode ended after its first step as "out of map")."""
    fm = flat(size, size, 16, 16)
    ts = TerrainSet.from_maps(fm, fm, 2, device="cpu")
    with pytest.raises(ValueError, match=says):
        TerrainNavEnv(2, preset=preset, terrain=ts, device="cpu", encoder=False)


def test_centre_spread_shifts_each_episode_by_one_offset():
    """The layout offset is drawn after the episode's other draws: with the same seed, every start and its goal move by
    the same offset, within +-spread, headings unchanged; a layout that cannot fit the map is refused."""
    fm = flat(12.0, 6.0, 61, 31)
    ts = TerrainSet.from_maps(fm, fm, num_levels=2, device="cpu")
    n, sx, sy = 64, 3.0, 1.5
    base = TerrainNavEnv(n, preset="v4w", terrain=ts, device="cpu", encoder=False, seed=5, fixed_level=0)
    moved = TerrainNavEnv(n, preset="v4w", terrain=ts, device="cpu", encoder=False, seed=5, fixed_level=0,
                          task=T.task_config("v4w", centre_spread_x=sx, centre_spread_y=sy))
    off_start = (moved._poses[:, :2] - base._poses[:, :2]).numpy()
    off_goal = (moved.goals - base.goals).numpy()
    np.testing.assert_allclose(off_start, off_goal, atol=1e-5)
    np.testing.assert_array_equal(moved._poses[:, 2].numpy(), base._poses[:, 2].numpy())
    assert np.all(np.abs(off_start[:, 0]) <= sx) and np.all(np.abs(off_start[:, 1]) <= sy)
    assert np.abs(off_start[:, 0]).max() > 0.5 * sx and np.abs(off_start[:, 1]).max() > 0.5 * sy
    with pytest.raises(ValueError, match="centre spread"):
        TerrainNavEnv(2, preset="v4w", terrain=ts, device="cpu", encoder=False, task=T.task_config("v4w", centre_spread_x=5.0))


@pytest.mark.parametrize("normalisation", ["minmax", "relative"])
def test_height_scan_of_a_plane_is_its_closed_form(normalisation):
    """On a plane h = a x + b y the 8 x 8 height scan (``height_scan_obs``) is, per cell, the plane's rise from the
    robot to the cell's mean offset: a (cos(yaw) u - sin(yaw) v) + b (sin(yaw) u + cos(yaw) v), with u (forward) and
    v (left) the means of the cell's pixel offsets; the same from min-max and relative patches. Without the flag the
    group is absent, and switching it on later computes the current scan."""
    from vwarp.env.height_scan import SCAN_CELLS
    from vwarp.env.patch import PATCH_SIZE, patch_offsets
    from vwarp.terrain import ElevationMap

    a, b, half = 0.12, -0.07, 20.0
    xs = np.linspace(-half, half, 81)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    ts = TerrainSet.from_maps(flat(2 * half, 2 * half, 81, 81), ElevationMap((a * gx + b * gy).astype(np.float32), 2 * half, 2 * half), num_levels=2, device="cpu")
    kw = dict(preset="hmmwv", terrain=ts, device="cpu", encoder=False, fixed_level=1, normalisation=normalisation, relative_scale=0.5)
    env = TerrainNavEnv(4, **kw)
    assert "height_scan" not in env.get_observations().keys()
    env = TerrainNavEnv(4, **kw, height_scan_obs=True)
    yaws = np.array([0.0, 0.6, -2.2, 3.0])
    pos = np.array([[0.0, 0.0, 1.0], [2.0, -3.0, 1.0], [-4.0, 1.5, 1.0], [3.0, 3.0, 1.0]])
    _place(env, pos, np.stack([_quat_yaw(y) for y in yaws]))
    env._observe()
    off = patch_offsets(PATCH_SIZE["hmmwv"]).reshape(SCAN_CELLS, -1).mean(axis=1)  # cell-mean offsets (m)
    u, v = off[:, None], off[None, :]
    for k, yaw in enumerate(yaws):
        c, s = math.cos(yaw), math.sin(yaw)
        expected = a * (c * u - s * v) + b * (s * u + c * v)
        np.testing.assert_allclose(env.get_observations()["height_scan"][k].numpy().reshape(SCAN_CELLS, SCAN_CELLS), expected, atol=2e-4)
    assert abs(float(env.height_scan[0].reshape(8, 8)[-1, 0])) > 0.5  # the plane rises ~0.8 m across the patch
    later = TerrainNavEnv(4, **kw)
    _place(later, pos, np.stack([_quat_yaw(y) for y in yaws]))
    later._observe()
    later.height_scan_obs = True
    torch.testing.assert_close(later.get_observations()["height_scan"], env.height_scan, atol=1e-5, rtol=0)


def _steer_to_goal(obs, env):
    """A deterministic controller of the observation alone: steer on the heading error, half speed."""
    he = obs["policy"][:, -2]
    return torch.stack([(2.0 * he).clamp(-1.0, 1.0), torch.full_like(he, 0.5)], dim=1)


def test_action_repeat_equals_held_actions_one_control_step_at_a_time():
    """``action_repeat=3``: one step is three control steps with the action held. An env stepping one control step at a
    time under :func:`held_actor` (decisions at control steps 0, 3, 6, ...) passes through the same states and
    observations, and its three rewards sum to the repeated step's; a bad count is refused."""
    from vwarp.eval.trials import held_actor

    env3 = TerrainNavEnv(num_envs=9, preset="v4w", device="cpu", seed=5, encoder=False, action_repeat=3)
    env1 = TerrainNavEnv(num_envs=9, preset="v4w", device="cpu", seed=5, encoder=False)
    act1 = held_actor(_steer_to_goal, 3)
    obs3, obs1 = env3.get_observations(), env1.get_observations()
    for _ in range(8):
        obs3, r3, d3, _ = env3.step(_steer_to_goal(obs3, env3))
        total = torch.zeros(9)
        for _ in range(3):
            obs1, r1, d1, _ = env1.step(act1(obs1, env1))
            total = total + r1
        assert not bool(d3.any()) and not bool(d1.any())  # compared before any episode ends
        assert torch.equal(obs3["policy"], obs1["policy"])
        assert torch.equal(r3, total)
    s3, s1 = env3.state.numpy(), env1.state.numpy()
    assert all(np.array_equal(s3[k], s1[k]) for k in s3)
    assert int(env3.episode_length_buf[0]) == 24
    assert float(torch.linalg.norm(env3.goals - wp.to_torch(env3.state.pos)[:, :2], dim=1).min()) < float(env3.start_dist.min()) - 0.05  # it moved
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="action_repeat"):
            TerrainNavEnv(num_envs=2, preset="v4w", device="cpu", encoder=False, action_repeat=bad)
        if not isinstance(bad, bool):
            with pytest.raises(ValueError, match="action_repeat"):
                held_actor(_steer_to_goal, bad)


def test_an_episode_ending_within_a_repeated_step_stops_there():
    """Every episode times out at the second of three held control steps: the step's reward is that of the first two
    control steps, its flags, end angles and episode statistics those of the end (the same as an env stepping one control
    step at a time), and new episodes start (at control step 0)."""
    fm = flat(40.0, 40.0, 41, 41)
    ts = TerrainSet.from_maps(fm, fm, num_levels=10, device="cpu")
    env3 = TerrainNavEnv(N, preset="hmmwv", terrain=ts, device="cpu", encoder=False, seed=3, action_repeat=3)
    env1 = TerrainNavEnv(N, preset="hmmwv", terrain=ts, device="cpu", encoder=False, seed=3)
    for env in (env3, env1):
        env.episode_length_buf = torch.full((N,), env.max_episode_length - 2, dtype=torch.int64)
    a = torch.tensor([[0.3, 0.8]]).repeat(N, 1)
    obs3, r3, d3, x3 = env3.step(a)
    _, ra, da, _ = env1.step(a)
    obs1, rb, db, x1 = env1.step(a)
    assert not bool(da.any()) and bool(db.all()) and bool(d3.all())
    assert torch.equal(r3, ra + rb)
    assert bool(env3.timeout_buf.all()) and not bool(env3.success_buf.any() | env3.flipped_buf.any())
    assert torch.equal(env3.last_rpy, env1.last_rpy)
    for k in ("length_s", "return", "progress", "abs_roll_deg"):
        assert torch.equal(x3["log"][f"Episode/{k}"], x1["log"][f"Episode/{k}"]), k
    assert float(x3["log"]["Episode/length_s"]) == pytest.approx(env1.max_episode_length * env1.dt)
    assert int(env3.episode_length_buf.max()) == 0  # new episodes (their draws follow the env's step count, not shown here)


def test_a_flag_raised_within_a_repeated_step_is_kept():
    """Cars that cross into the goal circle at the first of three held control steps and out of it at the second (a
    tangent 3.95 m from the goal at 4 m/s: 3.97 m, then 4.03 m, the radius 4 m) end as successes, as one control step
    at a time says, though the control steps after the end no longer see them in the circle."""
    fm = flat(40.0, 40.0, 41, 41)
    ts = TerrainSet.from_maps(fm, fm, num_levels=10, device="cpu")
    envs = [TerrainNavEnv(4, preset="hmmwv", terrain=ts, device="cpu", encoder=False, seed=3, action_repeat=k) for k in (3, 1)]
    for env in envs:
        pos = env.state.pos.numpy().copy()
        _place(env, pos, np.tile(_quat_yaw(0.0), (4, 1)), vel=np.tile(np.array([4.0, 0.0, 0.0], np.float32), (4, 1)), goals=pos[:, :2] + np.array([0.0, 3.95], np.float32))
    a = torch.tensor([[0.0, 1.0]]).repeat(4, 1)
    _, r3, d3, x3 = envs[0].step(a)
    _, r1, d1, x1 = envs[1].step(a)
    assert bool(d1.all()) and bool(x1["success"].all())
    assert bool(d3.all()) and bool(x3["success"].all()) and torch.equal(r3, r1)  # the goal bonus once, nothing after
    assert torch.equal(envs[0].reward_buf * envs[0].reward_scale, r3)  # the step's reward, as the env reports it
