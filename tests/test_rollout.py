"""Rollout recording (vwarp.rollout): the file format, terminal poses, frozen finished episodes, validation."""

import json
import subprocess
import sys

import numpy as np
import pytest

from vwarp.rollout import FORMAT, load_rollout, quat_xyzw_to_wxyz, record_rollout, rollout_from_arrays


@pytest.fixture(scope="module")
def env_and_rollout(tmp_path_factory):
    from vwarp.env.nav_env import TerrainNavEnv
    from vwarp.terrain import TerrainSet, flat_like, rock_testbed
    from vwarp.train import straight_to_goal

    rugged = rock_testbed("v4w", seed=3, nx=96, ny=41, num_rocks=80)
    ts = TerrainSet.from_maps(flat_like(rugged), rugged, num_levels=10, device="cpu")
    env = TerrainNavEnv(4, preset="v4w", terrain=ts, device="cpu", encoder=False, fixed_level=3, seed=5)
    path = tmp_path_factory.mktemp("rollout") / "ro.npz"
    ro = record_rollout(env, straight_to_goal, path=path, terrain_name="test-rocks")
    return env, ro, path


def test_roundtrip_shapes_and_values(env_and_rollout):
    env, ro, path = env_and_rollout
    assert path.is_file()
    back = load_rollout(path)
    F, N = ro.num_frames, ro.num_episodes
    assert N == 4 and F == ro.num_steps + 1 and F >= 2
    assert back.pos.shape == (F, N, 3) and back.quat.shape == (F, N, 4) and back.wheels.shape == (F, N, 4, 7)
    assert back.actions.shape == (F - 1, N, 2) and back.rewards.shape == (F - 1, N) and back.done.shape == (F - 1, N)
    for k in ("pos", "quat", "wheels", "rpy", "speed", "actions", "rewards", "goal", "start", "heights"):
        np.testing.assert_allclose(getattr(back, k), getattr(ro, k), rtol=0, atol=1e-6, err_msg=k)
    np.testing.assert_array_equal(back.done, ro.done)
    np.testing.assert_array_equal(back.outcome, ro.outcome)
    assert back.dt == pytest.approx(env.dt)
    assert back.meta["format"] == FORMAT and back.meta["terrain_name"] == "test-rocks" and back.meta["method"] == "straight_to_goal"
    assert back.preset == "v4w"
    np.testing.assert_allclose(back.body_size, [env.params.body_length, env.params.body_width, env.params.body_height], rtol=1e-6)
    np.testing.assert_allclose(back.wheel_size, [env.params.wheel_radius, env.params.wheel_width], rtol=1e-6)
    np.testing.assert_array_equal(back.level, [3, 3, 3, 3])
    np.testing.assert_allclose(back.level_weight, 3 / 9, rtol=1e-6)
    # unit quaternions, actions in range
    np.testing.assert_allclose(np.linalg.norm(back.quat, axis=-1), 1.0, atol=1e-4)
    assert np.all(np.abs(back.actions) <= 1.0)


def test_terrain_is_self_contained(env_and_rollout):
    env, ro, path = env_and_rollout
    back = load_rollout(path)
    np.testing.assert_array_equal(back.height_levels, [3])
    np.testing.assert_allclose(back.heights[0], env.terrain.level_map(3).heights, atol=1e-6)
    # with the base maps, any level can be rebuilt, and the terrain set is the original one
    np.testing.assert_allclose(back.level_heights(7), env.terrain.level_map(7).heights, atol=1e-5)
    ts = back.terrain_set("cpu")
    assert ts.num_levels == env.terrain.num_levels
    np.testing.assert_allclose(ts.level_map(5).heights, env.terrain.level_map(5).heights, atol=1e-5)
    np.testing.assert_allclose(back.terrain_size, [env.terrain.size_x, env.terrain.size_y], rtol=1e-6)
    # heights at points: the map's vertices exactly, clamped outside it, NaN for a NaN point (was an IndexError)
    h3 = env.terrain.level_map(3).heights
    sx, sy = back.terrain_size
    z = back.height_at(3, np.array([-sx / 2, sx / 2, -10 * sx, np.nan]), np.array([-sy / 2, sy / 2, -sy / 2, 0.0]))
    np.testing.assert_allclose(z[:3], [h3[0, 0], h3[-1, -1], h3[0, 0]], atol=1e-5)
    assert np.isnan(z[3]) and np.isnan(back.height_at(3, 0.0, np.inf))


def test_terminal_pose_is_recorded_before_the_auto_reset(env_and_rollout):
    env, ro, _ = env_and_rollout
    ended = np.nonzero(ro.done.any(axis=0))[0]
    assert ended.size >= 1 and "success" in ro.outcome, f"the fixture should hold a success, got {ro.outcome}"
    start_x = ro.pos[0, :, 0]
    for e in ended:
        L = int(ro.length[e])
        assert ro.done[L - 1, e] and not ro.done[: L - 1, e].any()
        if ro.outcome[e] == "success":
            # the last frame is at the goal, not back at the start of a new episode
            assert np.linalg.norm(ro.pos[L, e, :2] - ro.goal[e]) <= ro.success_radius + 1e-3
            assert ro.pos[L, e, 0] > start_x[e] + 1.0
        # frozen afterwards, and marked invalid
        np.testing.assert_array_equal(ro.pos[L:, e], np.broadcast_to(ro.pos[L, e], ro.pos[L:, e].shape))
        assert ro.valid[: L + 1, e].all() and not ro.valid[L + 1 :, e].any()
        assert np.all(ro.actions[L:, e] == 0) and np.all(ro.rewards[L:, e] == 0)
    assert set(ro.outcome) <= {"success", "timeout", "flipped", "out_of_map", "unfinished"}


def test_wheels_follow_the_chassis(env_and_rollout):
    _, ro, _ = env_and_rollout
    d = np.linalg.norm(ro.wheels[..., :3] - ro.pos[:, :, None, :], axis=-1)
    # wheel centres sit within the vehicle's half-diagonal of the CG
    assert d.max() < 0.5 * np.hypot(ro.body_size[0], ro.body_size[1]) + 0.1
    np.testing.assert_allclose(np.linalg.norm(ro.wheels[..., 3:], axis=-1), 1.0, atol=1e-4)


def test_steps_limit_gives_unfinished_episodes(env_and_rollout):
    env, _, _ = env_and_rollout
    from vwarp.train import straight_to_goal

    ro = record_rollout(env, straight_to_goal, steps=3)
    assert ro.num_steps == 3 and ro.num_frames == 4
    assert list(ro.outcome) == ["unfinished"] * env.num_envs
    assert np.all(ro.length == 3)
    # the env is back to normal (the reset hook is removed)
    assert "_reset_where" not in vars(env)


def test_on_step_can_stop(env_and_rollout):
    env, _, _ = env_and_rollout
    from vwarp.train import straight_to_goal

    seen = []

    def cb(step, frame):
        seen.append((step, frame["pos"].shape, frame["wheels"].shape))
        return step >= 1

    ro = record_rollout(env, straight_to_goal, on_step=cb)
    assert ro.num_steps == 2 and [s for s, _, _ in seen] == [0, 1]
    assert seen[0][1] == (env.num_envs, 3) and seen[0][2] == (env.num_envs, 4, 7)


def _arrays(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_validation_missing_key(env_and_rollout, tmp_path):
    _, _, path = env_and_rollout
    a = _arrays(path)
    del a["wheels"]
    bad = tmp_path / "missing.npz"
    np.savez_compressed(bad, **a)
    with pytest.raises(ValueError, match="missing key.*wheels"):
        load_rollout(bad)


def test_validation_wrong_shapes(env_and_rollout, tmp_path):
    _, _, path = env_and_rollout
    a = _arrays(path)
    a["quat"] = a["quat"][..., :3]
    with pytest.raises(ValueError, match="'quat' must have shape"):
        rollout_from_arrays(a)
    a = _arrays(path)
    a["actions"] = a["actions"][:-1]
    with pytest.raises(ValueError, match="actions"):
        rollout_from_arrays(a)
    a = _arrays(path)
    a["goal"] = a["goal"][:2]
    with pytest.raises(ValueError, match="goal"):
        rollout_from_arrays(a)
    a = _arrays(path)
    a["pos"] = a["pos"].copy()
    a["pos"][1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        rollout_from_arrays(a)
    a = _arrays(path)
    a["meta"] = np.array(json.dumps({"format": "something-else"}))
    with pytest.raises(ValueError, match="format tag"):
        rollout_from_arrays(a)
    a = _arrays(path)
    a["level"] = a["level"] + 1
    a["level_weight"] = a["level"] / float(int(a["num_levels"]) - 1)
    del a["base_flat"], a["base_rugged"]
    with pytest.raises(ValueError, match="not stored"):
        rollout_from_arrays(a)


def _changed(a, **kw):
    a = dict(a)
    for k, v in kw.items():
        if v is None:
            del a[k]
        else:
            a[k] = v(a[k]) if callable(v) else v
    return a


def test_validation_cross_checks(env_and_rollout):
    """What the shapes alone let through: another format version (named as such), a level outside the set, a stored
    level twice, quaternions not of unit length, level weights or valid masks that disagree with the levels and
    lengths, one base map without the other."""
    _, _, path = env_and_rollout
    a = _arrays(path)
    n = int(a["num_levels"])
    cases = [
        (dict(meta=np.array(json.dumps({"format": "vwarp-rollout/2"})), pos=None), "'vwarp-rollout/2' is not supported"),
        (dict(level=lambda v: v + n, level_weight=lambda w: w + n / (n - 1.0)), "must lie in"),
        (dict(height_levels=lambda h: np.repeat(h[:1], h.size + 1), heights=lambda h: np.repeat(h[:1], h.shape[0] + 1, 0)), "repeats a level"),
        (dict(quat=lambda q: np.zeros_like(q)), "unit length"),
        (dict(level_weight=lambda w: w + 0.1), "level_weight"),
        (dict(valid=lambda v: np.ones_like(v)), "'valid'"),
        (dict(base_rugged=None), "come together"),
    ]
    for change, says in cases:
        with pytest.raises(ValueError, match=says):
            rollout_from_arrays(_changed(a, **change))


def test_not_a_rollout(tmp_path):
    p = tmp_path / "other.npz"
    np.savez_compressed(p, x=np.zeros(3))
    with pytest.raises(ValueError, match="not a vwarp rollout"):
        load_rollout(p)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="cannot read"):
        load_rollout(tmp_path / "junk.npz")
    with pytest.raises(FileNotFoundError):
        load_rollout(tmp_path / "absent.npz")


def test_loadable_without_the_viewer_or_warp(env_and_rollout):
    """A rollout file opens with numpy alone, and load_rollout imports neither viser nor warp."""
    _, ro, path = env_and_rollout
    code = (
        "import sys, numpy as np\n"
        f"z = np.load({str(path)!r}, allow_pickle=False); assert z['pos'].shape[1] == 4\n"
        "from vwarp.rollout import load_rollout\n"
        f"r = load_rollout({str(path)!r})\n"
        "assert 'viser' not in sys.modules and 'warp' not in sys.modules, sorted(m for m in sys.modules if m in ('viser', 'warp'))\n"
        "print(r.num_episodes, r.num_frames)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [str(ro.num_episodes), str(ro.num_frames)]


def test_quaternion_reorder():
    q = np.array([[0.1, 0.2, 0.3, 0.9]])
    np.testing.assert_array_equal(quat_xyzw_to_wxyz(q), [[0.9, 0.1, 0.2, 0.3]])


def test_stuck_episodes_are_recorded_as_stuck(tmp_path):
    """A training env with the stuck ending: cars told to stand still end as "stuck", and the file keeps that outcome."""
    import torch

    from vwarp.env import task as T
    from vwarp.env.nav_env import TerrainNavEnv
    from vwarp.terrain import TerrainSet, flat

    fm = flat(40.0, 40.0, 41, 41)
    ts = TerrainSet.from_maps(fm, fm, num_levels=2, device="cpu")
    env = TerrainNavEnv(3, preset="hmmwv", terrain=ts, device="cpu", encoder=False, fixed_level=0,
                        task=T.task_config("hmmwv", reward=T.RewardConfig(stuck_end_time=0.5)))
    ro = record_rollout(env, lambda obs, e: torch.zeros(e.num_envs, 2), path=tmp_path / "stuck.npz")
    assert list(ro.outcome) == ["stuck"] * 3 and list(ro.length) == [5, 5, 5]
    assert list(load_rollout(tmp_path / "stuck.npz").outcome) == ["stuck"] * 3
